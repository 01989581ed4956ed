"""Constant-velocity baseline: extrapolate the tracked velocity at the current tick.

Also holds `current_columns`, the id -> column lookup (with validity check) shared by the baselines.
"""

from __future__ import annotations

import time

import numpy as np

from predictor.predictors import reject_arg
from sim.types import DT_S, HORIZON, PredictionContext, Tracks

__all__ = ["ConstantVelocityPredictor", "current_columns", "horizon_times_s"]


def horizon_times_s(horizon: int = HORIZON, dt_s: float = DT_S) -> np.ndarray:
    """(H,) float64 offsets of the predicted steps from now: (h + 1) * dt_s seconds."""
    return (np.arange(horizon, dtype=np.float64) + 1.0) * dt_s


def current_columns(tracks: Tracks, actor_ids) -> np.ndarray:
    """(K,) int64 columns of `actor_ids` in `tracks`.

    Raises KeyError for an id not in the tracks and ValueError for one not valid at the current
    tick (index -1), as the Predictor protocol requires every requested id to be tracked now.
    """
    cols = tracks.index_of(list(actor_ids))
    bad = [tracks.actor_ids[c] for c in cols if not tracks.valid[-1, c]]
    if bad:
        raise ValueError(f"actors not tracked at the current tick: {bad[:5]}")
    return cols


class ConstantVelocityPredictor:
    """xy(t_now + (h+1) dt) = xy_now + vel_now * (h+1) dt, from the tracked state at index -1.

    `last_latency_s` holds the wall time of the latest `predict` call in seconds; `predict_hz`
    (10) is the rate it is meant to be called at: every tick, it is cheap.
    """

    name = "cv"
    predict_hz = 10.0

    def __init__(self, *, horizon: int = HORIZON, dt_s: float = DT_S):
        if horizon < 1 or dt_s <= 0:
            raise ValueError(f"horizon must be >= 1 and dt_s > 0 (got {horizon}, {dt_s})")
        self.horizon = horizon
        self.dt_s = dt_s
        self.last_latency_s = float("nan")

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, H, 2) float64 world-frame centroids; raises as `current_columns`."""
        start = time.perf_counter()
        tracks = context.tracks
        cols = current_columns(tracks, actor_ids)
        xy_m = tracks.xy_m[-1, cols]  # (K, 2)
        vel_mps = tracks.vel_mps[-1, cols]  # (K, 2)
        t_s = horizon_times_s(self.horizon, self.dt_s)  # (H,)
        out = xy_m[:, None, :] + vel_mps[:, None, :] * t_s[None, :, None]  # (K, H, 2)
        self.last_latency_s = time.perf_counter() - start
        return out.astype(np.float64)


def make_cv(arg: str | None) -> ConstantVelocityPredictor:
    """The "cv" factory of `predictor.predictors` (it takes no ARG)."""
    reject_arg("cv", arg)
    return ConstantVelocityPredictor()
