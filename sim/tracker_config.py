"""Settings of the tracker: the synthetic perception's noise, dropouts and range, the UKF's
process noise and priors, and the track life cycle (`TrackerConfig`), with two presets.

A scenario's `[tracker]` table (docs/scenarios.md) fills a TrackerConfig; every shard's meta.json
records the one it was tracked with.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.types import ActorType
from sim.ukf import STATE_DIM

__all__ = ["TrackerConfig", "TRACKER_DEFAULT", "TRACKER_NOISELESS"]

_TYPES = (ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE)
_PREFIX = {ActorType.PEDESTRIAN: "ped", ActorType.BICYCLE: "bike", ActorType.VEHICLE: "veh"}


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Perception noise and filter settings (stds in the named units; 1-sigma).

    Perception: `*_pos_noise_m` per-axis position noise, `*_heading_noise_rad` heading noise,
    `dropout_prob` chance that a detection is missed, `sensor_range_m` detection radius around the
    ego (0 = unlimited; applied only when an ego position is given).
    Process noise (continuous white noise, per type): `*_jerk_std_mps3` drives speed/accel,
    `*_yaw_accel_std_rps2` drives heading/yaw rate, `*_pos_std_mps` is a position random walk
    (m/sqrt(s)) for lateral motion CTRA cannot express (side steps, lane changes).
    Birth: the state starts at the detection with speed 0 (std `*_init_speed_std_mps`), accel 0
    (std `init_accel_std_mps2`) and yaw rate 0 (std `init_yaw_rate_std_rps`).
    Jumps: when a detection's normalised innovation squared exceeds `reset_nis` (chi-square, 3
    dof; SUMO lane changes without the sublane model teleport a vehicle sideways by a lane width),
    the track's position is reset to the detection with the detection's variance (0 = never).
    Life cycle: a track dies at its `max_missed_ticks`-th consecutive missed detection or when its
    actor leaves; it is reported valid once it has `min_updates_valid` detections (birth counts).
    `ukf_alpha`, `ukf_beta`, `ukf_kappa`: Merwe sigma-point parameters.
    """

    ped_pos_noise_m: float = 0.15
    bike_pos_noise_m: float = 0.2
    veh_pos_noise_m: float = 0.3
    ped_heading_noise_rad: float = 0.35
    bike_heading_noise_rad: float = 0.15
    veh_heading_noise_rad: float = 0.05
    dropout_prob: float = 0.05
    sensor_range_m: float = 0.0
    ped_jerk_std_mps3: float = 1.0
    bike_jerk_std_mps3: float = 1.5
    veh_jerk_std_mps3: float = 2.0
    ped_yaw_accel_std_rps2: float = 2.0
    bike_yaw_accel_std_rps2: float = 1.0
    veh_yaw_accel_std_rps2: float = 0.6
    ped_pos_std_mps: float = 0.1
    bike_pos_std_mps: float = 0.1
    veh_pos_std_mps: float = 0.1
    ped_init_speed_std_mps: float = 1.5
    bike_init_speed_std_mps: float = 4.0
    veh_init_speed_std_mps: float = 8.0
    init_accel_std_mps2: float = 1.0
    init_yaw_rate_std_rps: float = 0.5
    reset_nis: float = 30.0
    max_missed_ticks: int = 5
    min_updates_valid: int = 2
    ukf_alpha: float = 1.0
    ukf_beta: float = 2.0
    ukf_kappa: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if f.type == "int":
                if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                    raise ValueError(f"TrackerConfig.{f.name}: expected an integer >= 1, got {v!r}")
            elif not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise ValueError(f"TrackerConfig.{f.name}: expected a finite number, got {v!r}")
            elif v < 0 and f.name != "ukf_kappa":
                raise ValueError(f"TrackerConfig.{f.name}: must be >= 0, got {v!r}")
        if not self.dropout_prob < 1.0:
            raise ValueError(f"TrackerConfig.dropout_prob: must be < 1, got {self.dropout_prob}")
        if self.ukf_alpha <= 0 or STATE_DIM + self.ukf_kappa <= 0:
            raise ValueError("TrackerConfig.ukf_alpha must be > 0 and ukf_kappa > -6")

    def per_type(self, field: str) -> np.ndarray:
        """(4,) float64 of `{ped,bike,veh}_{field}` indexed by ActorType; 0 for EGO.

        Raises AttributeError for an unknown field suffix."""
        out = np.zeros(len(ActorType))
        for t in _TYPES:
            out[t] = getattr(self, f"{_PREFIX[t]}_{field}")
        return out


TRACKER_DEFAULT = TrackerConfig()
TRACKER_NOISELESS = TrackerConfig(
    ped_pos_noise_m=0.0, bike_pos_noise_m=0.0, veh_pos_noise_m=0.0, ped_heading_noise_rad=0.0,
    bike_heading_noise_rad=0.0, veh_heading_noise_rad=0.0, dropout_prob=0.0)
