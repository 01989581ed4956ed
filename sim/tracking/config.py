"""Settings of the tracker: the synthetic perception's noise, dropouts and range, the UKF's
process noise and priors, and the track life cycle (`TrackerConfig`), with two presets.

A scenario's `[tracker]` table (docs/scenarios.md) fills a TrackerConfig; every shard's meta.json
records the one it was tracked with.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.common.checked import Checked, spec
from sim.types import ActorType
from sim.tracking.ukf import STATE_DIM

__all__ = ["TrackerConfig", "TRACKER_DEFAULT", "TRACKER_NOISELESS"]

_TYPES = (ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE)
_PREFIX = {ActorType.PEDESTRIAN: "ped", ActorType.BICYCLE: "bike", ActorType.VEHICLE: "veh"}


# Upper bounds of the settings: far above any real sensor or filter tuning, low enough that a
# typo (1e12 m of noise) is refused instead of producing a shard of garbage. docs/scenarios.md.
MAX_POS_NOISE_M = 10.0           # detection position noise per axis
MAX_HEADING_NOISE_RAD = math.pi  # detection heading noise
MAX_SENSOR_RANGE_M = 10_000.0
MAX_JERK_STD_MPS3 = 100.0
MAX_YAW_ACCEL_STD_RPS2 = 100.0
MAX_POS_STD_MPS = 10.0           # position random walk, m/sqrt(s)
MAX_INIT_SPEED_STD_MPS = 100.0
MAX_INIT_ACCEL_STD_MPS2 = 100.0
MAX_INIT_YAW_RATE_STD_RPS = 10.0
MAX_RESET_NIS = 10_000.0
MAX_TICKS = 600                  # 60 s at 10 Hz: max_missed_ticks, min_updates_valid
MAX_UKF_BETA = 10.0
MAX_UKF_KAPPA = 100.0


def _nonneg(default: float, le: float):
    """A finite float field in [0, le]."""
    return spec(default, ge=0, le=le, finite=True)


@dataclasses.dataclass(frozen=True)
class TrackerConfig(Checked):
    """Perception noise and filter settings (stds in the named units; 1-sigma).

    Perception: `*_pos_noise_m` per-axis position noise, `*_heading_noise_rad` heading noise,
    `dropout_prob` chance that a detection is missed, `sensor_range_m` detection radius around the
    ego (0 = unlimited; applied only when an ego position is given).
    Process noise (continuous white noise, per type): `*_jerk_std_mps3` drives speed/accel,
    `*_yaw_accel_std_rps2` drives heading/yaw rate, `*_pos_std_mps` is a position random walk
    (m/sqrt(s)) for lateral motion CTRA cannot express (side steps, lane changes). The process
    noise defaults are tuned so that every type's NEES and NIS means lie in their chi-square
    bands on SUMO tracks (`python -m metrics.tracker_consistency`, docs/tracker.md); the
    measurement noise equals the synthetic sensor's (the same fields drive sim.tracking.perception).
    Birth: the state starts at the detection with speed 0 (std `*_init_speed_std_mps`), accel 0
    (std `init_accel_std_mps2`) and yaw rate 0 (std `init_yaw_rate_std_rps`).
    Jumps: when a detection's normalised innovation squared exceeds `reset_nis` (chi-square, 3
    dof; SUMO lane changes without the sublane model teleport a vehicle sideways by a lane width),
    the track's position is reset to the detection with the detection's variance (0 = never).
    Life cycle: a track dies at its `max_missed_ticks`-th consecutive missed detection or when its
    actor leaves; it is reported valid once it has `min_updates_valid` detections (birth counts).
    `ukf_alpha`, `ukf_beta`, `ukf_kappa`: Merwe sigma-point parameters.
    Construction coerces ints to floats and checks every field against its bounds (finite, >= 0
    and at most the module's MAX_* constant: position noise <= 10 m, heading noise <= pi rad,
    sensor range <= 10 km, ...; dropout_prob < 1; counts in 1..600; 0 < ukf_alpha <= 1;
    -6 < ukf_kappa <= 100; docs/scenarios.md lists them all); raises
    sim.common.checked.CheckedError (a ValueError) whose one-line message names the field and
    the bound.
    """

    ped_pos_noise_m: float = _nonneg(0.15, MAX_POS_NOISE_M)
    bike_pos_noise_m: float = _nonneg(0.2, MAX_POS_NOISE_M)
    veh_pos_noise_m: float = _nonneg(0.3, MAX_POS_NOISE_M)
    ped_heading_noise_rad: float = _nonneg(0.35, MAX_HEADING_NOISE_RAD)
    bike_heading_noise_rad: float = _nonneg(0.15, MAX_HEADING_NOISE_RAD)
    veh_heading_noise_rad: float = _nonneg(0.05, MAX_HEADING_NOISE_RAD)
    dropout_prob: float = spec(0.05, ge=0, lt=1)
    sensor_range_m: float = _nonneg(0.0, MAX_SENSOR_RANGE_M)
    ped_jerk_std_mps3: float = _nonneg(0.2, MAX_JERK_STD_MPS3)
    bike_jerk_std_mps3: float = _nonneg(0.5, MAX_JERK_STD_MPS3)
    veh_jerk_std_mps3: float = _nonneg(2.0, MAX_JERK_STD_MPS3)
    ped_yaw_accel_std_rps2: float = _nonneg(0.12, MAX_YAW_ACCEL_STD_RPS2)
    bike_yaw_accel_std_rps2: float = _nonneg(0.25, MAX_YAW_ACCEL_STD_RPS2)
    veh_yaw_accel_std_rps2: float = _nonneg(0.6, MAX_YAW_ACCEL_STD_RPS2)
    ped_pos_std_mps: float = _nonneg(0.08, MAX_POS_STD_MPS)
    bike_pos_std_mps: float = _nonneg(0.06, MAX_POS_STD_MPS)
    veh_pos_std_mps: float = _nonneg(0.1, MAX_POS_STD_MPS)
    ped_init_speed_std_mps: float = _nonneg(1.5, MAX_INIT_SPEED_STD_MPS)
    bike_init_speed_std_mps: float = _nonneg(4.0, MAX_INIT_SPEED_STD_MPS)
    veh_init_speed_std_mps: float = _nonneg(8.0, MAX_INIT_SPEED_STD_MPS)
    init_accel_std_mps2: float = _nonneg(1.0, MAX_INIT_ACCEL_STD_MPS2)
    init_yaw_rate_std_rps: float = _nonneg(0.5, MAX_INIT_YAW_RATE_STD_RPS)
    reset_nis: float = _nonneg(30.0, MAX_RESET_NIS)
    max_missed_ticks: int = spec(5, ge=1, le=MAX_TICKS)
    min_updates_valid: int = spec(2, ge=1, le=MAX_TICKS)
    ukf_alpha: float = spec(1.0, gt=0, le=1, finite=True)
    ukf_beta: float = _nonneg(2.0, MAX_UKF_BETA)
    ukf_kappa: float = spec(0.0, gt=-STATE_DIM, le=MAX_UKF_KAPPA, finite=True)  # n + kappa > 0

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
