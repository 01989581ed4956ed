"""Settings of the closed-loop env (`sim.closed_loop.env.VRUHarnessEnv`) and their presets.

`EnvConfig` is frozen and checks its fields in `__post_init__` (ValueError naming the field and
its bound); `DEFAULT_ENV` is the documented default, `QUICK_ENV` a short episode for tests and
smoke runs.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["DEFAULT_ENV", "EnvConfig", "MAX_K_NEAREST", "QUICK_ENV"]

# Observed actors: the observation holds (K, 8) float32 rows; a busy town has a few hundred
# tracked actors within 50 m, and a K of 10**9 would need 30 GiB at reset.
MAX_K_NEAREST = 1024


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Env settings. Times in s, distances in m, accelerations in m/s^2.

    warmup_s: SUMO runs this long before the ego is inserted (VRUs populate the network).
    episode_s: ego driving time before truncation. conflict_dist_m / conflict_ttc_s: a VRU
    within this distance of the ego's box, or with a time to collision under this, is a
    (proximity) conflict; one with a time to collision under conflict_ttc_s while the ego moves
    faster than moving_mps is a TTC conflict.
    k_nearest: actors in the observation, 1..MAX_K_NEAREST. Raises ValueError for values out of
    range.
    """

    scenario: str = "urban_grid"
    episode_s: float = 120.0
    warmup_s: float = 30.0
    k_nearest: int = 16
    obs_radius_m: float = 50.0
    accel_min_mps2: float = -6.0
    accel_max_mps2: float = 3.0
    max_speed_mps: float = 25.0
    conflict_dist_m: float = 1.5
    conflict_ttc_s: float = 1.0
    moving_mps: float = 0.1
    insert_timeout_s: float = 30.0

    def __post_init__(self):
        if not (self.episode_s > 0 and self.warmup_s >= 1.0):
            raise ValueError("EnvConfig: episode_s > 0 and warmup_s >= 1 required")
        k = self.k_nearest
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= MAX_K_NEAREST:
            raise ValueError(f"EnvConfig: k_nearest must be in 1..{MAX_K_NEAREST}, got "
                             f"{self.k_nearest!r}")
        if not self.accel_min_mps2 < 0 < self.accel_max_mps2:
            raise ValueError("EnvConfig: accel_min_mps2 < 0 < accel_max_mps2 required")
        if not self.moving_mps >= 0:
            raise ValueError(f"EnvConfig: moving_mps must be >= 0, got {self.moving_mps}")


DEFAULT_ENV = EnvConfig()
QUICK_ENV = EnvConfig(episode_s=20.0, warmup_s=5.0, k_nearest=8)  # tests and smoke runs
