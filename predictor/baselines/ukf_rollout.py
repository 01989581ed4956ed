"""UKF-rollout baseline: roll the tracker's CTRA motion model forward from the current track.

The state follows `sim.tracker`: [x_m, y_m, heading_rad, speed_mps, accel_mps2, yaw_rate_rps].
It is built from the tracked values at the current tick (index -1):
  speed = vel . (cos h, sin h)    (signed projection on the heading; equals |vel| when the tracker
                                   reports vel = speed * (cos h, sin h) with speed >= 0)
  accel = acc . (cos h, sin h)    (tangential part; the centripetal part is the turn itself)
  yaw_rate = heading_rate_rps
and advanced HORIZON times by `sim.tracker.motion_model(state, dt_s)`, the very model the UKF uses.

With `stop_at_zero_speed` (the DEFAULT preset) a decelerating actor stops instead of reversing:
once a step brakes the speed through zero (or would start a standing actor reversing) the speed
and acceleration are set to zero for the rest of the rollout (within that one 0.1 s step the
model's own motion is kept). `PURE_MODEL` rolls the model unmodified.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from predictor.baselines.cv import current_columns
from predictor.registry import register_predictor, reject_arg
from sim.types import DT_S, HORIZON, PredictionContext, Tracks

__all__ = ["UKFRolloutConfig", "DEFAULT", "PURE_MODEL", "UKFRolloutPredictor", "ctra_state",
           "rollout"]


@dataclasses.dataclass(frozen=True)
class UKFRolloutConfig:
    """horizon: predicted steps; dt_s: step in seconds; stop_at_zero_speed: see module doc."""

    horizon: int = HORIZON
    dt_s: float = DT_S
    stop_at_zero_speed: bool = True

    def __post_init__(self):
        if self.horizon < 1 or self.dt_s <= 0:
            raise ValueError(f"UKFRolloutConfig: horizon >= 1 and dt_s > 0 required "
                             f"(got {self.horizon}, {self.dt_s})")


DEFAULT = UKFRolloutConfig()
PURE_MODEL = UKFRolloutConfig(stop_at_zero_speed=False)


def ctra_state(tracks: Tracks, cols: np.ndarray) -> np.ndarray:
    """(K, 6) float64 CTRA state [x, y, heading, speed, accel, yaw_rate] at the current tick."""
    heading = tracks.heading_rad[-1, cols]  # (K,)
    unit = np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # (K, 2)
    speed = np.sum(tracks.vel_mps[-1, cols] * unit, axis=-1)
    accel = np.sum(tracks.acc_mps2[-1, cols] * unit, axis=-1)
    xy = tracks.xy_m[-1, cols]
    return np.column_stack([xy[:, 0], xy[:, 1], heading, speed, accel,
                            tracks.heading_rate_rps[-1, cols]]).astype(np.float64)


def rollout(state: np.ndarray, config: UKFRolloutConfig = DEFAULT) -> np.ndarray:
    """(K, H, 2) positions from rolling `sim.tracker.motion_model` H steps from state (K, 6)."""
    from sim.tracker import motion_model  # the tracker's own model, imported where used

    x = np.array(state, dtype=np.float64)  # (K, 6)
    out = np.empty((x.shape[0], config.horizon, 2))
    for h in range(config.horizon):
        prev_speed = x[:, 3].copy()
        x = np.asarray(motion_model(x, config.dt_s), dtype=np.float64)
        if config.stop_at_zero_speed:
            v = x[:, 3]
            stop = (((prev_speed > 0) & (v <= 0)) | ((prev_speed < 0) & (v >= 0))
                    | ((prev_speed == 0) & (v < 0)))  # braked through zero / reversing from rest
            x[stop, 3] = 0.0
            x[stop, 4] = 0.0
        out[:, h] = x[:, :2]
    return out


class UKFRolloutPredictor:
    """CTRA rollout from the current tracked state; `last_latency_s` times each `predict`;
    `predict_hz` (10): called every tick, it is cheap."""

    name = "ukf"
    predict_hz = 10.0

    def __init__(self, config: UKFRolloutConfig = DEFAULT):
        self.config = config
        self.last_latency_s = float("nan")

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, H, 2) float64 world-frame centroids; raises as `current_columns`."""
        start = time.perf_counter()
        cols = current_columns(context.tracks, actor_ids)
        out = rollout(ctra_state(context.tracks, cols), self.config)
        self.last_latency_s = time.perf_counter() - start
        return out


@register_predictor("ukf")
def _make_ukf(arg: str | None) -> UKFRolloutPredictor:
    reject_arg("ukf", arg)
    return UKFRolloutPredictor()
