"""UKF-rollout baseline: roll the tracker's CTRA motion model forward from the current track.

The state follows `sim.tracking.tracker`: [x_m, y_m, heading_rad, speed_mps, accel_mps2, yaw_rate_rps].
It is built from the tracked values at the current tick (index -1):
  speed = vel . (cos h, sin h)    (signed projection on the heading; equals |vel| when the tracker
                                   reports vel = speed * (cos h, sin h) with speed >= 0)
  accel = acc . (cos h, sin h)    (tangential part; the centripetal part is the turn itself)
  yaw_rate = heading_rate_rps
and advanced HORIZON times by `sim.tracking.tracker.motion_model(state, dt_s)`, the very model the UKF uses.

Physical limits (the DEFAULT preset; each is a property of the actor, none replaces the model):
- `stop_at_zero_speed`: a decelerating actor stops instead of reversing: once a step brakes the
  speed through zero (or would start a standing actor reversing) the speed and acceleration are
  set to zero for the rest of the rollout (within that one 0.1 s step the model's motion is kept).
- `limits`: per actor type (`LIMITS`) the initial |accel| and |yaw rate| are clipped to what
  the type can do; the speed stops growing at the type's top speed (or the current speed if that
  is higher): accel is set to zero there; and the turn ends once the heading has turned
  `max_turn_rad` (90 deg) from the start: the yaw rate is set to zero (no VRU walks circles).
- `decay`: per actor type (`DECAY`) the acceleration and the yaw rate fade with time constants
  fitted on validation data (`python -m predictor.baselines.ukf_fit`, docs/results/ukf_fit.md):
  step h (0-based) of the rollout uses a0 * exp(-(h + 1) dt / tau_a) and w0 * exp(-(h + 1) dt /
  tau_w). tau = 0 drops the term at once (tau_a = tau_w = 0 is constant velocity along the filtered
  heading), tau = inf keeps it (the plain CTRA rollout).
`PURE_MODEL` rolls the model unmodified; `NO_DECAY` keeps the limits but not the decay.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from predictor.baselines.cv import current_columns
from predictor.predictors import reject_arg
from sim.types import DT_S, HORIZON, ActorType, PredictionContext, Tracks, wrap_angle

__all__ = ["UKFRolloutConfig", "TypeLimits", "LIMITS", "TypeDecay", "DECAY", "DEFAULT",
           "PURE_MODEL", "NO_DECAY", "UKFRolloutPredictor", "ctra_state", "rollout",
           "decay_record"]


@dataclasses.dataclass(frozen=True)
class TypeLimits:
    """What one actor type can physically do: top speed (m/s), |accel| (m/s^2), |yaw rate|
    (rad/s). Values are generous bounds, above SUMO's own (pedestrians walk <= ~1.6 m/s and
    bicycles ride <= ~6.2 m/s in the shipped scenarios; docs/tracker.md)."""

    max_speed_mps: float
    max_accel_mps2: float
    max_yaw_rate_rps: float


LIMITS = {ActorType.PEDESTRIAN: TypeLimits(2.5, 1.5, 1.5),
          ActorType.BICYCLE: TypeLimits(9.0, 2.5, 1.0),
          ActorType.VEHICLE: TypeLimits(25.0, 5.0, 0.8),
          ActorType.EGO: TypeLimits(25.0, 5.0, 0.8)}


@dataclasses.dataclass(frozen=True)
class TypeDecay:
    """Time constants (s, >= 0; inf: no decay) with which one actor type's tracked acceleration
    and yaw rate fade over the rollout."""

    accel_tau_s: float
    yaw_rate_tau_s: float

    def __post_init__(self):
        if not (self.accel_tau_s >= 0 and self.yaw_rate_tau_s >= 0):  # NaN fails too
            raise ValueError(f"TypeDecay: time constants must be >= 0 (got {self.accel_tau_s}, "
                             f"{self.yaw_rate_tau_s})")


# Fitted on validation shards by `python -m predictor.baselines.ukf_fit` (the data, the grid and
# the ADE of every candidate: docs/results/ukf_fit.md; tests/test_baselines.py checks these equal
# docs/results/ukf_fit.json). Vehicles and the ego keep the plain model (not fitted).
DECAY = {ActorType.PEDESTRIAN: TypeDecay(0.0, 0.0),
         ActorType.BICYCLE: TypeDecay(0.0, 0.0),
         ActorType.VEHICLE: TypeDecay(np.inf, np.inf),
         ActorType.EGO: TypeDecay(np.inf, np.inf)}



def decay_record() -> dict[str, list[float | None]]:
    """`DECAY` of the VRU types as JSON: {type label: [accel tau s, yaw-rate tau s]}, None for
    no decay (inf). What a result file records of the rollout it scored."""
    return {t.label: [None if math.isinf(v) else v
                      for v in (DECAY[t].accel_tau_s, DECAY[t].yaw_rate_tau_s)]
            for t in (ActorType.PEDESTRIAN, ActorType.BICYCLE)}

@dataclasses.dataclass(frozen=True)
class UKFRolloutConfig:
    """horizon: predicted steps; dt_s: step in seconds; stop_at_zero_speed, limits,
    max_turn_rad (total heading change before the turn ends) and decay (`DECAY` per type, or an
    explicit `TypeDecay` for every row): see the module doc."""

    horizon: int = HORIZON
    dt_s: float = DT_S
    stop_at_zero_speed: bool = True
    limits: bool = True
    max_turn_rad: float = np.pi / 2
    decay: bool | TypeDecay = True

    def __post_init__(self):
        if self.horizon < 1 or self.dt_s <= 0 or not self.max_turn_rad > 0:
            raise ValueError(f"UKFRolloutConfig: horizon >= 1, dt_s > 0 and max_turn_rad > 0 "
                             f"required (got {self.horizon}, {self.dt_s}, {self.max_turn_rad})")


DEFAULT = UKFRolloutConfig()
PURE_MODEL = UKFRolloutConfig(stop_at_zero_speed=False, limits=False, decay=False)
NO_DECAY = UKFRolloutConfig(decay=False)


def ctra_state(tracks: Tracks, cols: np.ndarray) -> np.ndarray:
    """(K, 6) float64 CTRA state [x, y, heading, speed, accel, yaw_rate] at the current tick."""
    heading = tracks.heading_rad[-1, cols]  # (K,)
    unit = np.stack([np.cos(heading), np.sin(heading)], axis=-1)  # (K, 2)
    speed = np.sum(tracks.vel_mps[-1, cols] * unit, axis=-1)
    accel = np.sum(tracks.acc_mps2[-1, cols] * unit, axis=-1)
    xy = tracks.xy_m[-1, cols]
    return np.column_stack([xy[:, 0], xy[:, 1], heading, speed, accel,
                            tracks.heading_rate_rps[-1, cols]]).astype(np.float64)


def _limit_table(actor_type: np.ndarray) -> np.ndarray:
    """(K, 3) [top speed, |accel|, |yaw rate|] of (K,) ActorType values."""
    table = np.array([dataclasses.astuple(LIMITS[t]) for t in ActorType])
    return table[np.asarray(actor_type, dtype=np.intp)]


def _decay_factors(config: UKFRolloutConfig, actor_type: np.ndarray | None,
                   k: int) -> np.ndarray | None:
    """(K, 2) per-step factors exp(-dt / tau) for [accel, yaw rate], or None without decay."""
    if config.decay is False:
        return None
    if isinstance(config.decay, TypeDecay):
        taus = np.tile([[config.decay.accel_tau_s, config.decay.yaw_rate_tau_s]], (k, 1))
    elif actor_type is None:
        raise ValueError("UKF rollout: per-type decay needs the actor types")
    else:
        table = np.array([[DECAY[t].accel_tau_s, DECAY[t].yaw_rate_tau_s] for t in ActorType])
        taus = table[np.asarray(actor_type, dtype=np.intp)]
    with np.errstate(divide="ignore"):
        return np.exp(-config.dt_s / taus)  # tau 0 -> 0, tau inf -> 1


def rollout(state: np.ndarray, config: UKFRolloutConfig = DEFAULT,
            actor_type: np.ndarray | None = None) -> np.ndarray:
    """(K, H, 2) positions from rolling `sim.tracking.tracker.motion_model` H steps from state (K, 6).

    actor_type: (K,) ActorType values for the per-type `LIMITS` and `DECAY`; None applies the
    largest bound of any type to every row (and raises ValueError if the decay is per type)."""
    from sim.tracking.tracker import motion_model  # the tracker's own model, imported where used

    x = np.array(state, dtype=np.float64)  # (K, 6)
    out = np.empty((x.shape[0], config.horizon, 2))
    fade = _decay_factors(config, actor_type, x.shape[0])  # (K, 2) or None
    if config.limits:
        lim = (_limit_table(actor_type) if actor_type is not None else
               np.array([dataclasses.astuple(v) for v in LIMITS.values()]).max(axis=0)[None])
        lim = np.broadcast_to(lim, (x.shape[0], 3))
        x[:, 4] = np.clip(x[:, 4], -lim[:, 1], lim[:, 1])
        x[:, 5] = np.clip(x[:, 5], -lim[:, 2], lim[:, 2])
        top = np.maximum(lim[:, 0], np.abs(x[:, 3]))
        heading0 = x[:, 2].copy()
    for h in range(config.horizon):
        if fade is not None:
            x[:, 4:6] *= fade
        prev_speed = x[:, 3].copy()
        x = np.asarray(motion_model(x, config.dt_s), dtype=np.float64)
        if config.stop_at_zero_speed:
            v = x[:, 3]
            stop = (((prev_speed > 0) & (v <= 0)) | ((prev_speed < 0) & (v >= 0))
                    | ((prev_speed == 0) & (v < 0)))  # braked through zero / reversing from rest
            x[stop, 3] = 0.0
            x[stop, 4] = 0.0
        if config.limits:
            fast = np.abs(x[:, 3]) >= top
            x[fast, 3] = np.sign(x[fast, 3]) * top[fast]
            x[fast, 4] = 0.0
            turned = np.abs(wrap_angle(x[:, 2] - heading0)) >= config.max_turn_rad
            x[turned, 5] = 0.0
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
        out = rollout(ctra_state(context.tracks, cols), self.config,
                      context.tracks.actor_type[cols])
        self.last_latency_s = time.perf_counter() - start
        return out


def make_ukf(arg: str | None) -> UKFRolloutPredictor:
    """The "ukf" factory of `predictor.predictors` (it takes no ARG)."""
    reject_arg("ukf", arg)
    return UKFRolloutPredictor()
