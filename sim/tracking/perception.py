"""Synthetic perception: ground-truth actor states -> noisy detections.

Per actor type Gaussian position / heading noise, Bernoulli dropouts and an optional sensor range
around the ego (`TrackerConfig` holds the numbers); the ego itself is never detected.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.tracking.config import TRACKER_DEFAULT, TrackerConfig
from sim.types import ActorStates, ActorType, wrap_angle

__all__ = ["Detections", "Perception", "actor_types"]


@dataclasses.dataclass(frozen=True)
class Detections:
    """Noisy detections of N actors at one tick, rows aligned with the input `ActorStates`.

    actor_ids: (N,) str (object array). valid: (N,) bool, False for dropouts, out-of-range actors
    and the ego. xy_m: (N, 2) float64 world frame. heading_rad: (N,) float64 wrapped.
    Invalid rows hold 0.
    """

    actor_ids: np.ndarray
    valid: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray

    def validate(self) -> None:
        """Raise ValueError if shapes disagree."""
        n = self.actor_ids.shape[0]
        for name, want in (("valid", (n,)), ("xy_m", (n, 2)), ("heading_rad", (n,))):
            if getattr(self, name).shape != want:
                raise ValueError(f"Detections.{name}: shape {getattr(self, name).shape}, expected {want}")


def actor_types(states: ActorStates) -> np.ndarray:
    """(N,) intp actor types; raises ValueError on values outside ActorType."""
    types = states.actor_type.astype(np.intp)
    if types.size and (types.min() < 0 or types.max() >= len(ActorType)):
        raise ValueError(f"ActorStates.actor_type: values must be in 0..{len(ActorType) - 1}")
    return types


class Perception:
    """Synthetic detector: ground truth + per-type Gaussian noise, dropouts, sensor range.

    All randomness comes from one `np.random.Generator(PCG64(seed))`; each `detect` call draws
    (N, 3) normals and (N,) uniforms whatever the actor types, so one seed gives the same bytes.
    """

    def __init__(self, config: TrackerConfig = TRACKER_DEFAULT, *, seed: int | None = None):
        self.config = config
        self._rng = np.random.default_rng(seed)
        self._pos_std_m = config.per_type("pos_noise_m")
        self._heading_std_rad = config.per_type("heading_noise_rad")

    def detect(self, states: ActorStates, ego_xy_m: np.ndarray | None = None, *,
               types: np.ndarray | None = None) -> Detections:
        """Detect every non-ego actor in `states` (world frame, m / rad).

        ego_xy_m: optional (2,) ego position; with `sensor_range_m > 0` only actors within that
        distance of it are detected. types: `actor_types(states)` when the caller has it already.
        Raises ValueError on bad shapes or actor types.
        """
        states.validate()
        if types is None:
            types = actor_types(states)
        n = states.num
        noise = self._rng.standard_normal((n, 3))  # (N, 3)
        kept = self._rng.random(n) >= self.config.dropout_prob  # (N,)
        valid = kept & (types != ActorType.EGO)
        if ego_xy_m is not None and self.config.sensor_range_m > 0:
            ego = np.asarray(ego_xy_m, dtype=np.float64).reshape(2)
            d2 = np.sum((states.xy_m - ego) ** 2, axis=1)
            valid &= d2 <= self.config.sensor_range_m ** 2
        xy = states.xy_m + noise[:, :2] * self._pos_std_m[types, None]
        heading = wrap_angle(states.heading_rad + noise[:, 2] * self._heading_std_rad[types])
        xy[~valid] = 0.0
        heading[~valid] = 0.0
        return Detections(states.actor_ids, valid, xy, heading)
