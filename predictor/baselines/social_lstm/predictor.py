"""The harness predictor "social_lstm=RUN_DIR": target-centred windows from `context.tracks`,
deterministic rollout of a checkpoint trained on the harness's rate and horizon."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from predictor.baselines.cv import current_columns
from predictor.baselines.social_lstm.checkpoint import load_checkpoint
from predictor.baselines.social_lstm.model import SocialLSTM
from predictor.baselines.social_lstm.train import rollout_windows
from predictor.baselines.social_lstm.windows import context_scene, crop_windows
from predictor.predictors import PredictorSpecError, require_path
from sim.types import DT_S, HORIZON, PredictionContext

__all__ = ["SocialLSTMPredictor", "predictor_from_spec"]


class SocialLSTMPredictor:
    """Harness predictor: target-centred windows from `context.tracks` (world xy history of all
    tracked actors), deterministic rollout. `last_latency_s` times each `predict`.

    Raises ValueError when the model's dt_s / pred_len differ from the harness's.
    """

    name = "social_lstm"

    def __init__(self, model: SocialLSTM):
        cfg = model.config
        if abs(cfg.dt_s - DT_S) > 1e-9 or cfg.pred_len != HORIZON:
            raise ValueError(f"Social-LSTM config (dt_s={cfg.dt_s}, pred_len={cfg.pred_len}) "
                             f"does not match the harness (dt_s={DT_S}, pred_len={HORIZON})")
        self.model = model.eval()
        self.last_latency_s = float("nan")

    @classmethod
    def from_run_dir(cls, path: str | Path) -> "SocialLSTMPredictor":
        """Load RUN_DIR/model.pt (or a checkpoint file); raises as `load_checkpoint`."""
        return cls(load_checkpoint(path))

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, 60, 2) float64 world-frame centroids; raises as `current_columns`."""
        start = time.perf_counter()
        cfg = self.model.config
        cols = current_columns(context.tracks, actor_ids)
        xy, valid = context_scene(context, cfg.obs_len)
        out = rollout_windows(self.model, crop_windows(xy, valid, cols, cfg.obs_len - 1, cfg))
        self.last_latency_s = time.perf_counter() - start
        return out


def predictor_from_spec(arg: str | None) -> SocialLSTMPredictor:
    """The registry's "social_lstm=PATH" factory (registered lazily in predictor.baselines).

    Raises PredictorSpecError for a missing PATH or one that holds no Social-LSTM checkpoint.
    """
    path = require_path("social_lstm", arg)
    try:
        return SocialLSTMPredictor.from_run_dir(path)
    except (FileNotFoundError, ValueError) as e:
        raise PredictorSpecError(f"predictor 'social_lstm': {e}") from None
