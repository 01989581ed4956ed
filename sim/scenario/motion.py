"""The `[vru_motion]` table of a scenario: the settings of the VRU motion layer
(off by default in code; every built-in scenario turns it on).

The layer itself (what it does with these settings, tick by tick) is `sim.world.vru_motion`;
the scenario room holds only the checked settings, so `sim.scenario` never imports the world.
"""

from __future__ import annotations

import dataclasses

from sim.common.checked import Checked, spec

__all__ = ["VRU_MOTION_OFF", "VruMotionSpec"]


@dataclasses.dataclass(frozen=True)
class VruMotionSpec(Checked):
    """The `[vru_motion]` table. Speeds in m/s, times in s, angles in rad; `*_dev` and
    `*_speed_noise` are relative (0.1 = 10 % of the speed)."""

    enabled: bool = False
    pedestrians: bool = True
    bicycles: bool = True
    ped_speed_dev: float = spec(0.15, ge=0, le=0.5)
    ped_speed_noise: float = spec(0.12, ge=0, le=0.5)
    speed_tau_s: float = spec(2.0, gt=0, le=60)
    ped_accel_tau_s: float = spec(0.6, ge=0, le=10)
    ped_heading_noise_rad: float = spec(0.32, ge=0, le=1.5)
    bike_heading_noise_rad: float = spec(0.06, ge=0, le=1.5)
    heading_tau_s: float = spec(1.5, gt=0, le=60)
    offset_tau_s: float = spec(4.0, gt=0, le=60)
    ped_max_lat_speed_mps: float = spec(0.4, gt=0, le=5)
    bike_max_lat_speed_mps: float = spec(0.8, gt=0, le=5)
    ped_stop_rate_per_min: float = spec(0.0, ge=0, le=60)
    ped_stop_mean_s: float = spec(3.0, gt=0, le=600)


VRU_MOTION_OFF = VruMotionSpec()
