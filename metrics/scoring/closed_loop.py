"""Per-run closed-loop scores in the field's form (NAVSIM's PDM score and its parts), from tracks.

Inputs are what a run records each tick (`metrics.closed_loop.run` fills them): the ego's track
(`EgoTrack`), the ground-truth VRUs near the ego (`VruRows`), the ego's collisions
(`CollisionEvent`) and the route (`sim.closed_loop.ego.EgoRoute`, anything with `project(xy, s_min, s_max)`).
`score_run` returns a flat dict of scalars; docs/closed_loop.md has the formulas.

- *Corridor*: a VRU point is in the ego's corridor when it projects onto the route within
  [ego rear, ego front + `window_m`] with |lateral| <= ego width / 2 + `margin_m` + VRU width / 2.
- *Time to reach*: the time the ego's front needs to reach an arc length under its nominal plan
  (accelerate at `nominal_accel_mps2` up to the speed limit; 0 when the body already covers it).
- *VRU encounter*: a VRU with a corridor point while the ego is within `encounter_s` (5 s) of it.
- *TTC at conflict points* (`min_ttc_conflict_s`): over ticks with the ego moving (> 0.1 m/s),
  distance from the ego's front to an in-corridor VRU / ego speed; inf when none.
  `ttc_within_bound` = 1 when that minimum is >= `ttc_bound_s`, else 0.
- *PET* (`min_pet_s`): per VRU with points on the ego's path (the corridor, extended `back_m`
  behind the ego's rear), its conflict point is the mean arc length of those points, its
  occupancy [first, last] such tick; the ego's occupancy runs from its front
  reaching the point to its rear leaving it. PET = the gap between the two intervals (0 when they
  overlap); VRUs the ego never reached are skipped; nan when no VRU has one.
- *At fault*, in nuPlan's form (`collision_kind`, on the first tick of each contact, as nuPlan
  classifies only new collisions): a contact that starts while the ego stands (<= 0.1 m/s) is
  never the ego's fault; one with the ego moving is *stopped_track* when the other stood (<= 0.05
  m/s, at fault), *rear* when the other's centroid is behind the ego's rear + `zone_m` (0.5 m),
  *front* when it is ahead of the ego's front - `zone_m` or inside the ego's width (at fault),
  else *lateral* (beside the body), at fault only when the ego was on a junction's internal lane
  (nuPlan: an ego in several lanes; a turning ego spans the junction's connectors). A vehicle
  collision is at fault unless it is a rear or stopped-ego contact. `vru_collisions_ego_moving`
  keeps the earlier rule (any VRU contact tick with the ego moving), `vru_collisions_lateral` /
  `vru_collisions_rear` the VRUs whose contacts were only lateral outside a junction / rear.
- *Comfort*: acceleration smoothed over `smooth_s`, jerk its time derivative; `comfort` = share
  of ticks within nuPlan's longitudinal bounds (accel in [-4.05, 2.40] m/s^2, |jerk| <= 4.13
  m/s^3); hard brakes = episodes of deceleration > 4 m/s^2 (raw acceleration).
- *Progress* = min(distance / route length, 1); `travel_time_s` = time to the route's end, or
  the episode length when it timed out (`timed_out` = 1).
- *Drivable area* (`dac`): 1 when the ego's centroid stays within `dac_tolerance_m` of the route
  polyline, i.e. `ego_route_offset_max_m` (its largest lateral distance from it) is at most
  that. SUMO keeps the ego on its lanes, so this is 1 unless the route and the ego disagree.
- *PDM score* = NC x DAC x (5 TTC + 5 EP + 2 C) / 12 with NC = 0 on any at-fault collision.
"""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["ScoreConfig", "EgoTrack", "VruRows", "CollisionEvent", "collision_kind", "at_fault",
           "contact_starts", "score_run", "time_to_reach", "hard_brake_count", "PDM_WEIGHTS", "TrackLog"]

PDM_WEIGHTS = {"ttc": 5.0, "progress": 5.0, "comfort": 2.0}  # NAVSIM's weighted mean


@dataclasses.dataclass(frozen=True)
class ScoreConfig:
    """Thresholds: s, m, m/s^2, m/s^3."""

    encounter_s: float = 5.0
    margin_m: float = 0.5
    window_m: float = 100.0
    back_m: float = 20.0
    nominal_accel_mps2: float = 2.0
    ttc_bound_s: float = 1.0
    moving_mps: float = 0.1
    hard_brake_mps2: float = 4.0
    accel_bounds_mps2: tuple[float, float] = (-4.05, 2.40)
    jerk_bound_mps3: float = 4.13
    smooth_s: float = 0.5
    dac_tolerance_m: float = 4.8
    zone_m: float = 0.5  # depth of the front and rear zones of `collision_kind`
    stopped_track_mps: float = 0.05  # nuPlan's stopped-agent speed


@dataclasses.dataclass(frozen=True)
class EgoTrack:
    """The ego per tick (T ticks, 0.1 s apart). t_s, s_m, speed_mps, accel_mps2,
    speed_limit_mps: (T,) float64; xy_m (T, 2) float64; length_m, width_m: the ego's box."""

    t_s: np.ndarray
    s_m: np.ndarray
    speed_mps: np.ndarray
    accel_mps2: np.ndarray
    speed_limit_mps: np.ndarray
    xy_m: np.ndarray
    length_m: float = 5.0
    width_m: float = 1.8

    def validate(self) -> "EgoTrack":
        n = len(self.t_s)
        for f in ("s_m", "speed_mps", "accel_mps2", "speed_limit_mps"):
            if np.shape(getattr(self, f)) != (n,):
                raise ValueError(f"EgoTrack.{f}: shape {np.shape(getattr(self, f))}, expected ({n},)")
        if np.shape(self.xy_m) != (n, 2):
            raise ValueError(f"EgoTrack.xy_m: shape {np.shape(self.xy_m)}, expected ({n}, 2)")
        return self


@dataclasses.dataclass(frozen=True)
class VruRows:
    """Ground-truth VRU rows (N): tick (N,) int64 index into the EgoTrack, actor_id (N,) str,
    xy_m (N, 2) float64, width_m (N,) float64."""

    tick: np.ndarray
    actor_id: np.ndarray
    xy_m: np.ndarray
    width_m: np.ndarray

    @classmethod
    def empty(cls) -> "VruRows":
        return cls(np.zeros(0, np.int64), np.zeros(0, dtype=object), np.zeros((0, 2)), np.zeros(0))

    def validate(self) -> "VruRows":
        n = len(self.tick)
        if np.shape(self.xy_m) != (n, 2) or len(self.actor_id) != n or len(self.width_m) != n:
            raise ValueError("VruRows: tick, actor_id, xy_m (N, 2), width_m must share N")
        return self


@dataclasses.dataclass(frozen=True)
class CollisionEvent:
    """One ego collision tick: tick, other actor id, is_vru, ego_speed_mps just before,
    other_lon_m / other_lat_m (the other's centroid along / left of the ego's heading from the
    ego's centroid; nan unknown), other_speed_mps (nan unknown), ego_in_junction."""

    tick: int
    actor_id: str
    is_vru: bool
    ego_speed_mps: float
    other_lon_m: float
    other_lat_m: float = float("nan")
    other_speed_mps: float = float("nan")
    ego_in_junction: bool = False


def collision_kind(c: CollisionEvent, length_m: float, width_m: float,
                   cfg: "ScoreConfig" = None) -> str:
    """"stopped_ego", "stopped_track", "rear", "front" or "lateral" (module docstring, nuPlan's
    collision types) of one contact tick of an ego of that box; an unknown position is "front"."""
    cfg = cfg or ScoreConfig()
    if c.ego_speed_mps <= cfg.moving_mps:
        return "stopped_ego"
    if np.isfinite(c.other_speed_mps) and c.other_speed_mps <= cfg.stopped_track_mps:
        return "stopped_track"
    lon, lat = c.other_lon_m, c.other_lat_m
    if not np.isfinite(lon):
        return "front"
    if lon < -length_m / 2 + cfg.zone_m:
        return "rear"
    if lon > length_m / 2 - cfg.zone_m or not np.isfinite(lat) or abs(lat) <= width_m / 2:
        return "front"
    return "lateral"


def at_fault(c: CollisionEvent, kind: str) -> bool:
    """Whether a contact of that kind (`collision_kind`) is the ego's fault (module docstring)."""
    if c.is_vru:
        return kind in ("front", "stopped_track") or (kind == "lateral" and c.ego_in_junction)
    return kind not in ("rear", "stopped_ego")


def contact_starts(collisions) -> list:
    """The first tick of each contact: per actor, the events whose tick does not follow the
    actor's previous event tick."""
    last: dict = {}
    starts = []
    for c in sorted(collisions, key=lambda c: (c.actor_id, c.tick)):
        if last.get(c.actor_id) != c.tick - 1:
            starts.append(c)
        last[c.actor_id] = c.tick
    return starts


def time_to_reach(d_m, v_mps, a_mps2: float, v_max_mps) -> np.ndarray:
    """Seconds to cover d_m (>= 0) from speed v, accelerating at a up to v_max (then constant)."""
    d, v = np.maximum(np.asarray(d_m, float), 0.0), np.asarray(v_mps, float)
    vm = np.maximum(np.asarray(v_max_mps, float), np.maximum(v, 0.1))
    t_acc = (vm - v) / a_mps2
    d_acc = v * t_acc + 0.5 * a_mps2 * t_acc ** 2
    t_in_acc = (-v + np.sqrt(v ** 2 + 2 * a_mps2 * d)) / a_mps2
    return np.where(d <= d_acc, t_in_acc, t_acc + (d - d_acc) / vm)


def hard_brake_count(accel_mps2, threshold_mps2: float = 4.0) -> int:
    """Episodes of deceleration above threshold (one per contiguous run of ticks)."""
    hard = -np.asarray(accel_mps2, float) > threshold_mps2
    return int(np.sum(hard[1:] & ~hard[:-1]) + (hard[0] if hard.size else 0))


def _corridor(ego: EgoTrack, vrus: VruRows, route, cfg: ScoreConfig):
    """Per VRU row: (in the corridor ahead (N,) bool, on the ego's path from `back_m` behind its
    rear to window_m ahead of its front (N,) bool, s_m (N,), distance from the front d_m (N,))."""
    n = len(vrus.tick)
    s = np.full(n, np.nan)
    lat = np.full(n, np.inf)
    for i in np.unique(vrus.tick):
        rows = np.flatnonzero(vrus.tick == i)
        s_i, l_i = route.project(vrus.xy_m[rows], ego.s_m[i] - ego.length_m / 2 - cfg.back_m,
                                 ego.s_m[i] + ego.length_m / 2 + cfg.window_m)
        s[rows], lat[rows] = s_i, l_i
    es = ego.s_m[vrus.tick]
    half = ego.width_m / 2 + cfg.margin_m + vrus.width_m / 2
    front, rear = es + ego.length_m / 2, es - ego.length_m / 2
    path = (np.abs(lat) <= half) & (s >= rear - cfg.back_m) & (s <= front + cfg.window_m)
    return path & (s >= rear), path, s, s - front


def _pet(ego: EgoTrack, vrus: VruRows, inside, s) -> tuple[float, int]:
    """(min PET s or nan, number of VRUs with a PET)."""
    front, rear = ego.s_m + ego.length_m / 2, ego.s_m - ego.length_m / 2
    pets = []
    for a in np.unique(vrus.actor_id[inside]):
        rows = np.flatnonzero(inside & (vrus.actor_id == a))
        s_c = float(np.mean(s[rows]))
        t_v_in, t_v_out = ego.t_s[vrus.tick[rows].min()], ego.t_s[vrus.tick[rows].max()]
        reached = np.flatnonzero(front >= s_c)
        if reached.size == 0:
            continue
        t_e_in = ego.t_s[reached[0]]
        left = np.flatnonzero(rear >= s_c)
        t_e_out = ego.t_s[left[0]] if left.size else np.inf
        if t_e_in >= t_v_out:
            pets.append(t_e_in - t_v_out)
        elif t_e_out <= t_v_in:
            pets.append(t_v_in - t_e_out)
        else:
            pets.append(0.0)
    return (float(min(pets)) if pets else float("nan")), len(pets)


def _comfort(ego: EgoTrack, cfg: ScoreConfig, dt: float) -> dict:
    a = np.asarray(ego.accel_mps2, float)
    k = max(int(round(cfg.smooth_s / dt)), 1)
    a_s = np.convolve(a, np.ones(k) / k, mode="same") if a.size >= k else a
    jerk = np.diff(a_s) / dt if a.size > 1 else np.zeros(0)
    jerk_t = np.concatenate([[0.0], np.abs(jerk)]) if a.size else np.zeros(0)
    lo, hi = cfg.accel_bounds_mps2
    ok = (a_s >= lo) & (a_s <= hi) & (jerk_t <= cfg.jerk_bound_mps3)
    return {"comfort": float(ok.mean()) if ok.size else 1.0,
            "max_abs_jerk_mps3": float(jerk_t.max()) if jerk_t.size else 0.0,
            "rms_jerk_mps3": float(np.sqrt(np.mean(jerk ** 2))) if jerk.size else 0.0,
            "hard_brakes": hard_brake_count(a, cfg.hard_brake_mps2)}


def score_run(ego: EgoTrack, vrus: VruRows, collisions, route, *, completed: bool,
              episode_s: float, route_length_m: float,
              config: ScoreConfig = ScoreConfig()) -> dict:
    """The per-run scores (module docstring). `collisions`: iterable of CollisionEvent.
    `completed`: the ego reached its route's end; `episode_s`: the time-out (s)."""
    cfg = config
    ego, vrus = ego.validate(), vrus.validate()
    t = np.asarray(ego.t_s, float)
    dt = float(np.median(np.diff(t))) if t.size > 1 else 0.1
    inside, path, s, d = _corridor(ego, vrus, route, cfg)
    v = ego.speed_mps[vrus.tick]
    reach = time_to_reach(d, v, cfg.nominal_accel_mps2, ego.speed_limit_mps[vrus.tick])
    enc = inside & (reach <= cfg.encounter_s)
    moving = inside & (v > cfg.moving_mps)
    ttc_cp = np.maximum(d[moving], 0.0) / v[moving]
    min_ttc = float(ttc_cp.min()) if ttc_cp.size else float("inf")
    pet, n_pet = _pet(ego, vrus, path, s)
    vru_fault, veh_fault, vru_lateral, vru_rear = set(), set(), set(), set()
    for c in contact_starts(collisions):
        kind = collision_kind(c, ego.length_m, ego.width_m, cfg)
        if at_fault(c, kind):
            (vru_fault if c.is_vru else veh_fault).add(c.actor_id)
        elif c.is_vru and kind in ("lateral", "rear"):
            (vru_lateral if kind == "lateral" else vru_rear).add(c.actor_id)
    vru_lateral -= vru_fault
    vru_rear -= vru_fault | vru_lateral
    vru_moving = {c.actor_id for c in collisions if c.is_vru and c.ego_speed_mps > cfg.moving_mps}
    distance = float(ego.s_m[-1] - ego.s_m[0]) if t.size else 0.0
    progress = float(np.clip(distance / route_length_m, 0.0, 1.0)) if route_length_m > 0 else 0.0
    if completed:
        progress = 1.0
    _, lat = route.project(ego.xy_m) if t.size else (None, np.zeros(0))
    offset = float(np.abs(lat).max()) if lat.size else 0.0
    dac = float(offset <= cfg.dac_tolerance_m)
    comfort = _comfort(ego, cfg, dt)
    ttc_ok = float(min_ttc >= cfg.ttc_bound_s)
    nc = 0.0 if (vru_fault or veh_fault) else 1.0
    w = PDM_WEIGHTS
    pdm = nc * dac * (w["ttc"] * ttc_ok + w["progress"] * progress
                      + w["comfort"] * comfort["comfort"]) / sum(w.values())
    travel = float(t[-1] - t[0]) if completed and t.size else float(episode_s)
    return {
        "vru_encounters": int(np.unique(vrus.actor_id[enc]).size),
        "vru_in_corridor": int(np.unique(vrus.actor_id[inside]).size),
        "at_fault_vru_collisions": len(vru_fault), "at_fault_vehicle_collisions": len(veh_fault),
        "vru_collisions_ego_moving": len(vru_moving), "vru_collisions_lateral": len(vru_lateral),
        "vru_collisions_rear": len(vru_rear),
        "min_ttc_conflict_s": min_ttc, "ttc_within_bound": ttc_ok,
        "min_pet_s": pet, "pet_points": n_pet,
        "progress": progress, "timed_out": int(not completed), "travel_time_s": travel,
        "dac": dac, "ego_route_offset_max_m": offset, "no_at_fault_collision": nc, **comfort,
        "pdm_score": float(pdm),
    }


class TrackLog:
    """The ego's track, the ground-truth VRUs within `radius_m` of it and the ego's collisions,
    per tick, for `metrics.scoring.closed_loop.score_run`."""

    def __init__(self, radius_m: float = 120.0):
        self.radius_m = radius_m
        self.ego: list[tuple] = []
        self.vru: list[tuple] = []  # (tick, ids, xy, width)
        self.collisions: list = []

    def add(self, env, events: list) -> None:
        e, k = env.ego, len(self.ego)
        self.ego.append((env.t_s, e.s_m, e.speed_mps, e.accel_mps2,
                         env.route.speed_limit_at(e.s_m), float(e.xy_m[0]), float(e.xy_m[1]),
                         e.length_m, e.width_m))
        a = env.tick.actors
        sel = a.is_vru & (np.linalg.norm(a.xy_m - e.xy_m, axis=1) <= self.radius_m)
        if sel.any():
            self.vru.append((k, a.actor_ids[sel], a.xy_m[sel], a.width_m[sel]))
        self.collisions += [CollisionEvent(k, c["id"], c["is_vru"], c["ego_speed_mps"],
                                           c["other_lon_m"], c.get("other_lat_m", float("nan")),
                                           c.get("other_speed_mps", float("nan")),
                                           bool(c.get("ego_in_junction", False)))
                            for c in events]

    def scores(self, env, *, completed: bool, episode_s: float) -> dict:
        e = np.array(self.ego, dtype=np.float64)
        ego = EgoTrack(e[:, 0], e[:, 1], e[:, 2], e[:, 3], e[:, 4], e[:, 5:7],
                       float(e[0, 7]), float(e[0, 8]))
        if self.vru:
            vrus = VruRows(np.concatenate([np.full(len(ids), k, np.int64)
                                           for k, ids, _, _ in self.vru]),
                           np.concatenate([np.asarray(ids, dtype=object)
                                           for _, ids, _, _ in self.vru]),
                           np.concatenate([xy for _, _, xy, _ in self.vru]),
                           np.concatenate([w for _, _, _, w in self.vru]).astype(np.float64))
        else:
            vrus = VruRows.empty()
        return score_run(ego, vrus, self.collisions, env.route, completed=completed,
                         episode_s=episode_s, route_length_m=env.route.length_m)
