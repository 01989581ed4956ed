"""Predictors: the rasterizer (`raster`), the raster models (FMNet and the compared backbones,
`models`), training (`train` with `train_config`, `train_run`, `train_speed`, `plateau`,
`train_curves`, `distributed`, `data`, `raster_cache`), the baselines (UKF rollout, constant
velocity, Social-LSTM, oracles: `baselines`), the raster-CNN predictor (`fmnet_predictor`), one
model per actor type (`by_type`) and the factory table that builds any of them from a spec such
as "cv" or "fmnet=RUN_DIR" (`predictors`).

Submodules load on use (torch is heavy): `from predictor.predictors import make_predictor`.
"""

__all__ = [
    "baselines",
    "by_type",
    "data",
    "distributed",
    "fmnet_predictor",
    "models",
    "plateau",
    "predictors",
    "raster",
    "raster_cache",
    "train",
    "train_config",
    "train_curves",
    "train_run",
    "train_speed",
]
