"""Safety of the ego against VRUs from ground truth: the gap between boxes and the
constant-velocity time to collision, as the closed-loop env reports them (docs/closed_loop.md)."""

from __future__ import annotations

import numpy as np

from sim.geometry import rotate_to_actor

__all__ = ["vru_safety", "conflict_masks"]


def vru_safety(ego, actors, *, horizon_s: float = 10.0) -> tuple[np.ndarray, np.ndarray]:
    """Gap (m) between each actor's disc and the ego's box, and constant-velocity time to
    collision (s, inf if none within horizon_s), from ground truth `actors` (ActorStates).
    `ego` has xy_m (2,), heading_rad, speed_mps, length_m, width_m (`sim.closed_loop.env.EgoState`).

    The ego is three discs of radius width/2 along its length; an actor a disc of radius width/2.
    """
    if actors.num == 0:
        return np.zeros(0), np.zeros(0)
    c, s = np.cos(ego.heading_rad), np.sin(ego.heading_rad)
    rel = actors.xy_m - ego.xy_m  # (N, 2)
    lon, lat = rotate_to_actor(rel[None], [ego.heading_rad])[0].T  # ego frame
    dx = np.maximum(np.abs(lon) - ego.length_m / 2, 0.0)
    dy = np.maximum(np.abs(lat) - ego.width_m / 2, 0.0)
    gap = np.maximum(np.hypot(dx, dy) - actors.width_m / 2, 0.0)
    offs = np.linspace(-0.5, 0.5, 3)[:, None] * (ego.length_m - ego.width_m) * np.array([c, s])
    r = ego.width_m / 2 + actors.width_m / 2  # (N,)
    v_rel = (actors.speed_mps[:, None] * np.stack([np.cos(actors.heading_rad),
                                                   np.sin(actors.heading_rad)], 1)
             - ego.speed_mps * np.array([c, s]))  # (N, 2)
    ttc = np.full(actors.num, np.inf)
    for off in offs:  # three ego discs
        p = rel - off
        a = (v_rel ** 2).sum(1)
        b = 2 * (p * v_rel).sum(1)
        cc = (p ** 2).sum(1) - r ** 2
        disc = b ** 2 - 4 * a * cc
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where((a > 1e-9) & (disc >= 0), (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a),
                         np.inf)
        t = np.where(cc <= 0, 0.0, t)
        ttc = np.minimum(ttc, np.where((t >= 0) & (t <= horizon_s), t, np.inf))
    return gap, ttc


def conflict_masks(gap_m: np.ndarray, ttc_s: np.ndarray, ego_speed_mps: float, *,
                   dist_m: float, ttc_bound_s: float, moving_mps: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """(proximity, ttc) conflict masks over the VRUs of `vru_safety`: proximity = within dist_m
    of the ego's box or a TTC under ttc_bound_s, whatever the ego does; ttc = a TTC under
    ttc_bound_s while the ego moves faster than moving_mps (a VRU that walks up to a standing
    ego, or passes close beside its path, is not one)."""
    gap_m, ttc_s = np.asarray(gap_m, float), np.asarray(ttc_s, float)
    soon = ttc_s < ttc_bound_s
    return (gap_m <= dist_m) | soon, soon & (float(ego_speed_mps) > moving_mps)
