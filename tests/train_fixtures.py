"""The tiny training run the predictor.train tests share: a TrainConfig on 32 px rasters over the
toy shards of the `toy_data_dir` fixture (tests/conftest.py): seed 0 trains, 1 validates, 2 tests."""

from __future__ import annotations

from predictor.train import TrainConfig
from tests.test_data import TINY

# A few iterations of batch 4 on 32 px rasters: seconds on one CPU thread.
TOY_RUN = dict(raster_size=TINY, iterations=6, batch=4, val_every=3, log_every=1, workers=0,
               val_seeds=(1,), test_seeds=(2,), val_max_samples=16, lr=1e-3)


def toy_train_config(data_dir, out, **kw) -> TrainConfig:
    """TOY_RUN reading `data_dir` and writing `out`, with any field overridden by `kw`."""
    return TrainConfig(data_dir=str(data_dir), out_dir=str(out), **(TOY_RUN | kw))
