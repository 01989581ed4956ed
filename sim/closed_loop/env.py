"""Closed-loop gymnasium environment: an ego car on a SUMO scenario among pedestrians and bicycles.

`VRUHarnessEnv` (id "VRUHarness-v0") runs the world (`sim.world.sumo.SumoWorld`) and the tracker
(`sim.tracking.tracker.Tracker`) itself. The ego drives the scenario's `[ego] edges` when set
(`sim.closed_loop.ego.route_from_edges`), else the route `sim.closed_loop.ego.pick_ego_route` picks for the network; its speed is commanded through libsumo every tick with all of SUMO's safety checks off
(speed mode 0), so it really can hit a pedestrian. SUMO runs with --collision.check-junctions and
--collision.action warn; collisions come from `simulation.getCollisions()` (over every SUMO step of
the tick: `SumoWorld.tick_collisions`).

Action: Box([accel_min], [accel_max]) float32, the ego's longitudinal acceleration in m/s^2.
Observation (Dict): "ego" (4,) float32 [speed_mps, accel_mps2, remaining_route_m, speed_limit_mps];
"actors" (K, 8) float32 of the K nearest tracked actors within obs_radius_m in the ego frame
[x_m, y_m, vx_mps, vy_mps, heading_rad, actor_type, length_m, width_m]; "mask" (K,) int8.
Reward: metres progressed / 10, minus 10 per VRU collision. Terminated when the ego reaches the
end of its route; truncated after `episode_s` seconds of ego driving. `info` holds the per-tick
metrics: t_s, frame, ego_s_m, ego_speed_mps, ego_accel_mps2, min_vru_gap_m and min_vru_ttc_s
(`vru_safety` over ground truth; inf without VRUs), conflict_ids (proximity), ttc_conflict_ids (TTC < 1 s while the ego moves:
`sim.closed_loop.safety.conflict_masks`), vru_collisions,
other_collisions, collision_events (ego speed and the other's position along the ego's heading at
each ego collision: what at-fault scoring needs), route_length_m. Planners read `prediction_context()` (map, last HISTORY+1
tracked ticks, signals), `ego` and `route`. `reset(seed=None)` follows
Gymnasium (see `reset`; a seed outside SUMO's 0..2**31-1 is refused). `step` refuses NaN,
complex, boolean and wrong-shape actions (ValueError) and a step before reset, after the episode
ended or after close (RuntimeError), as Gymnasium's envs do. The scenario is resolved once
(`sim.plan.plan_world`), as `sim.generate` does.
"""

from __future__ import annotations

import collections
import dataclasses
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import gymnasium as gym
import numpy as np

from sim.closed_loop.ego import EgoRoute, pick_ego_route, route_from_edges
from sim.closed_loop.env_config import DEFAULT_ENV, MAX_K_NEAREST, QUICK_ENV, EnvConfig
from sim.geometry import rotate_to_actor, to_actor_frame
from sim.closed_loop.safety import conflict_masks, vru_safety
from sim.plan import SumoPlan, plan_world
from sim.tracking.track_window import TrackRows, tracks_window
from sim.types import DT_S, HISTORY, ActorType, PredictionContext, SignalStates, VRU_TYPES

if TYPE_CHECKING:  # pragma: no cover
    from sim.tracking.tracker import Tracker, TrackedFrame
    from sim.world.sumo import SumoWorld, WorldTick

__all__ = ["ENV_ID", "EnvConfig", "DEFAULT_ENV", "QUICK_ENV", "EgoState", "MAX_K_NEAREST",
           "MAX_SIM_SEED", "VRUHarnessEnv"]

ENV_ID = "VRUHarness-v0"
MAX_SIM_SEED = 2**31 - 1  # SUMO's --seed is a C int
EGO_ID = "ego"
# SUMO's lane-change mode bits (TraCI "lane change mode", 0xb6): strategic changes only where
# the route needs them and TraCI does not object (bits 0-1 = 1); no cooperative, speed-gain,
# keep-right or sublane manoeuvres (bits 2-7, 10-11 = 0); TraCI changes respect gaps (bits 8-9 = 2).
# SUMO's default (1621) let the ego drift a lane sideways while it waited at a red light, off
# the route the planner checks its corridor on (measured: red_runners seed 10).
EGO_LANE_CHANGE_MODE = 0b0010_0000_0001
_EGO_TYPE = "DEFAULT_VEHTYPE"  # SUMO's passenger car: 5 m x 1.8 m
_FEATURES = 8


@dataclasses.dataclass(frozen=True)
class EgoState:
    """The ego at the current tick: centroid xy_m (2,), heading_rad, speed_mps, accel_mps2,
    s_m (arc length along the route), length_m, width_m, route_offset_m (signed lateral distance
    of the centroid from the route polyline, left positive: the planner checks its corridor on
    the route; 0 while the ego keeps the route's lanes, `sim.closed_loop.ego`)."""

    xy_m: np.ndarray
    heading_rad: float
    speed_mps: float
    accel_mps2: float
    s_m: float
    length_m: float
    width_m: float
    route_offset_m: float = 0.0


def _check_seed(seed) -> None:
    """ValueError unless `seed` is None or an integer in 0..MAX_SIM_SEED (SUMO's --seed)."""
    if seed is None:
        return
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise ValueError(f"VRUHarnessEnv.reset: seed must be an integer, got {seed!r}")
    if not 0 <= int(seed) <= MAX_SIM_SEED:
        raise ValueError(f"VRUHarnessEnv.reset: seed must be in 0..{MAX_SIM_SEED} (SUMO's seed "
                         f"range), got {seed}")


class VRUHarnessEnv(gym.Env):
    """See the module docstring. `plan` (optional): the SUMO world plan (`sim.plan.SumoPlan`)
    to drive, instead of `config.scenario` resolved by `sim.plan.plan_world`. Raises
    ScenarioError, NetBuildError, ValueError (a plan that is not a SUMO world)."""

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, config: EnvConfig = DEFAULT_ENV, *, plan: SumoPlan | None = None):
        self.config = config
        self.plan = plan if plan is not None else plan_world(config.scenario)
        if not isinstance(self.plan, SumoPlan):
            raise ValueError(f"VRUHarnessEnv needs a SUMO world, got {type(self.plan).__name__}")
        self.net_file = self.plan.build_net()
        self.hdmap = self.plan.load_map(self.net_file)
        edges = self.plan.ego_edges
        self.route: EgoRoute = (route_from_edges(self.net_file, edges) if edges
                                else pick_ego_route(self.net_file))
        k = config.k_nearest
        self.action_space = gym.spaces.Box(config.accel_min_mps2, config.accel_max_mps2, (1,),
                                           np.float32)
        big = np.float32(1e4)
        self.observation_space = gym.spaces.Dict({
            "ego": gym.spaces.Box(np.array([0, -20, 0, 0], np.float32),
                                  np.array([config.max_speed_mps, 20, big, 50], np.float32)),
            "actors": gym.spaces.Box(-big, big, (k, _FEATURES), np.float32),
            "mask": gym.spaces.MultiBinary(k)})
        self._tmp = tempfile.TemporaryDirectory(prefix="vru-env-")
        self._inputs: dict[int, object] = {}  # simulation seed -> SUMO inputs (built once)
        self._seed: int | None = None  # simulation seed of the current episode
        self.world: SumoWorld | None = None
        self.tracker: Tracker | None = None
        self.ego: EgoState | None = None
        self._last_ego: EgoState | None = None  # kept when the ego arrives and leaves SUMO
        self.tick: WorldTick | None = None  # latest ground truth
        self._frames: collections.deque = collections.deque(maxlen=HISTORY + 1)  # (t_s, trk, sig)
        self.vru_collided: set[str] = set()
        self._t0_s = 0.0  # time the ego entered
        self._state = "new"  # "running" after reset, "ended" after terminated/truncated, "closed"
        self.last_step_wall_s = 0.0  # wall time of the last step, kept out of info
        self.collision_events: list[dict] = []  # ego collisions of the last tick (_collision_event)

    # ------------------------------------------------------------------ lifecycle
    def reset(self, *, seed: int | None = None, options=None):
        """Restart SUMO, warm up, insert the ego and return (obs, info).

        seed: the simulation seed (SUMO and the tracker); it also seeds `np_random`, as in
        Gymnasium. None draws the simulation seed from `np_random`: a fresh random one on the
        first reset, the continuation of the stream on later ones (never the same seed again by
        construction). Raises ValueError for a seed that is not an integer in 0..MAX_SIM_SEED
        (SUMO's range), WorldError on SUMO failures."""
        if self._state == "closed":
            raise RuntimeError("VRUHarnessEnv.reset: the env is closed")
        _check_seed(seed)
        self._state = "new"  # until this reset succeeds
        super().reset(seed=seed)
        from sim.tracking.tracker import Tracker
        from sim.world.sumo import SumoWorld, WorldError

        self._seed = int(seed) if seed is not None else int(self.np_random.integers(MAX_SIM_SEED))
        self.close_world()
        if self._seed not in self._inputs:
            self._inputs[self._seed] = self.plan.demand(
                self.net_file, seed=self._seed, workdir=Path(self._tmp.name) / f"seed{self._seed}",
                end_s=self.config.warmup_s + self.config.episode_s + 10.0, ego_collisions=True)
        self.world = SumoWorld(self._inputs[self._seed], seed=self._seed, ego_id=EGO_ID)
        self.tracker = Tracker(self.plan.tracker, seed=self._seed)
        self._frames.clear()
        self.vru_collided = set()
        self._last_ego = None
        warm = int(round(self.config.warmup_s / DT_S))
        for k in range(warm):
            self._advance(track=True)  # the tracker converges during the whole warm-up
        traci = self.world.traci
        traci.route.add("ego_route", list(self.route.edges))
        traci.vehicle.add(EGO_ID, "ego_route", typeID=_EGO_TYPE, depart="now",
                          departLane=str(self.route.depart_lane), departPos="0", departSpeed="0")
        for _ in range(int(round(self.config.insert_timeout_s / DT_S))):
            self._advance(track=True)
            if self.ego is not None:
                break
        else:
            raise WorldError(f"ego could not be inserted on {self.route.edges[0]} within "
                             f"{self.config.insert_timeout_s} s")
        traci.vehicle.setSpeedMode(EGO_ID, 0)
        traci.vehicle.setLaneChangeMode(EGO_ID, EGO_LANE_CHANGE_MODE)
        self._t0_s = float(self.tick.t_s)
        self._state = "running"
        return self._obs(), self._info([], [])

    def close_world(self) -> None:
        if self.world is not None:
            self.world.close()
            self.world = None
        self.ego = None

    def close(self) -> None:
        """Stop SUMO and remove the temporary inputs; idempotent. step/reset afterwards raise."""
        self.close_world()
        self._tmp.cleanup()
        self._state = "closed"

    # ------------------------------------------------------------------ stepping
    def step(self, action):
        """Apply the acceleration (m/s^2, clipped to the action space), advance 0.1 s.

        Raises ValueError for an action that is not one finite number (shape (1,) or a scalar),
        RuntimeError for a step before reset, after the episode ended (terminated or truncated:
        call reset) or after close."""
        a = float(np.clip(self._check_action(action), self.config.accel_min_mps2,
                          self.config.accel_max_mps2))
        v_cmd = float(np.clip(self.ego.speed_mps + a * DT_S, 0.0, self.config.max_speed_mps))
        s_before = self.ego.s_m
        self.world.traci.vehicle.setSpeed(EGO_ID, v_cmd)
        start = time.perf_counter()
        arrived, vru_hits, other_hits = self._advance(track=True)
        self.last_step_wall_s = time.perf_counter() - start  # wall time, kept out of info
        terminated = arrived or (self.ego is not None and
                                 self.ego.s_m >= self.route.length_m - 1.0)
        if self.ego is None:  # arrived and removed: keep the last state
            self.ego = dataclasses.replace(self._last_ego, s_m=self.route.length_m)
        truncated = (not terminated) and self.tick.t_s - self._t0_s >= self.config.episode_s - 1e-9
        progress = max(self.ego.s_m - s_before, 0.0)
        reward = progress / 10.0 - 10.0 * len(vru_hits)
        info = self._info(vru_hits, other_hits)
        if terminated or truncated:
            self._state = "ended"
        return self._obs(), float(reward), bool(terminated), bool(truncated), info

    def _check_action(self, action) -> float:
        if self._state != "running":
            why = {"new": "before reset()", "ended": "after the episode ended (terminated or "
                   "truncated); call reset()", "closed": "after close()"}[self._state]
            raise RuntimeError(f"VRUHarnessEnv.step: called {why}")
        arr = np.asarray(action)
        if arr.dtype.kind not in "iuf":
            raise ValueError(f"VRUHarnessEnv.step: action must be a real number or shape (1,) "
                             f"array of m/s^2 (not {arr.dtype.name}), got {action!r}")
        if arr.shape not in ((), (1,)):
            raise ValueError(f"VRUHarnessEnv.step: action must have shape (1,) (acceleration "
                             f"m/s^2), got shape {arr.shape}")
        a = float(arr.reshape(-1)[0])
        if not np.isfinite(a):
            raise ValueError(f"VRUHarnessEnv.step: action must be finite, got {a}")
        return a

    def _advance(self, *, track: bool) -> tuple[bool, list, list]:
        """One SUMO tick; updates ground truth, tracks, the ego state and collisions."""
        tick = self.world.step()
        self.tick = tick
        traci = self.world.traci
        arrived = EGO_ID in self.world.tick_arrived_ids  # over the tick's SUMO steps
        vru_hits, other_hits = [], []
        self.collision_events = []
        prev = self.ego
        for c in self.world.tick_collisions:
            if EGO_ID not in (c.collider, c.victim):
                continue
            other = c.victim if c.collider == EGO_ID else c.collider
            is_vru = other in traci.person.getIDList() or self._type_of(other) in VRU_TYPES
            (vru_hits if is_vru else other_hits).append(other)
            self.collision_events.append(self._collision_event(other, is_vru, prev))
        self.vru_collided.update(vru_hits)
        self._update_ego(tick)
        if track:
            ego_xy = None if self.ego is None else self.ego.xy_m
            self._frames.append((tick.t_s, self.tracker.step(tick.t_s, tick.actors, ego_xy),
                                 tick.signals))
        return arrived, vru_hits, other_hits

    def _collision_event(self, other: str, is_vru: bool, prev) -> dict:
        """{id, is_vru, ego_speed_mps (just before), other_lon_m / other_lat_m (the other's
        centroid along / left of the ego's heading from the ego's centroid, both after the tick;
        nan when unknown), other_speed_mps (nan when unknown), ego_in_junction (the ego on a
        junction's internal lane), ego_length_m, ego_width_m} of one ego collision."""
        a = self.tick.actors
        hit = np.flatnonzero(a.actor_ids == other)
        me = np.flatnonzero(a.actor_type == ActorType.EGO)
        lon = lat = v_other = float("nan")
        if hit.size and (me.size or prev is not None):
            xy, th = (a.xy_m[me[0]], a.heading_rad[me[0]]) if me.size else (prev.xy_m, prev.heading_rad)
            rel = a.xy_m[hit[0]] - xy
            c, s = np.cos(th), np.sin(th)
            lon, lat = float(rel[0] * c + rel[1] * s), float(-rel[0] * s + rel[1] * c)
            v_other = float(a.speed_mps[hit[0]])
        veh = self.world.traci.vehicle
        in_junction = EGO_ID in veh.getIDList() and veh.getLaneID(EGO_ID).startswith(":")
        return {"id": str(other), "is_vru": bool(is_vru),
                "ego_speed_mps": float(prev.speed_mps) if prev is not None else 0.0,
                "other_lon_m": lon, "other_lat_m": lat, "other_speed_mps": v_other,
                "ego_in_junction": bool(in_junction),
                "ego_length_m": float(prev.length_m) if prev is not None else 5.0,
                "ego_width_m": float(prev.width_m) if prev is not None else 1.8}

    def _type_of(self, actor_id: str):
        ids = self.tick.actors.actor_ids
        hit = np.flatnonzero(ids == actor_id)
        return ActorType(int(self.tick.actors.actor_type[hit[0]])) if hit.size else None

    def _update_ego(self, tick) -> None:
        rows = np.flatnonzero(tick.actors.actor_type == ActorType.EGO)
        if rows.size == 0:
            if self.ego is not None:
                self._last_ego = self.ego
            self.ego = None
            return
        i = int(rows[0])
        a = tick.actors
        prev = self.ego
        lo = -np.inf if prev is None else prev.s_m - 5.0
        hi = 30.0 if prev is None else prev.s_m + 30.0
        s_arr, lat = self.route.project(a.xy_m[i], lo, hi)
        s_m = float(s_arr[0])
        if prev is not None:
            s_m = max(s_m, prev.s_m)
        accel = 0.0 if prev is None else (a.speed_mps[i] - prev.speed_mps) / DT_S
        self.ego = EgoState(a.xy_m[i].copy(), float(a.heading_rad[i]), float(a.speed_mps[i]),
                            float(accel), s_m, float(a.length_m[i]), float(a.width_m[i]),
                            float(lat[0]))
        self._last_ego = self.ego

    # ------------------------------------------------------------------ views
    def prediction_context(self) -> PredictionContext:
        """Map + tracks of the last HISTORY+1 ticks (actors tracked now; `sim.tracking.track_window`) +
        current signals."""
        frames = list(self._frames)
        tracks = tracks_window(np.array([f[0] for f in frames]),
                               TrackRows.from_frames([f[1] for f in frames]))
        return PredictionContext(self.hdmap, tracks,
                                 frames[-1][2] if frames else SignalStates.empty())

    @property
    def tracked(self) -> "TrackedFrame | None":
        """The tracker's output at the current tick (None before the first reset)."""
        return self._frames[-1][1] if self._frames else None

    @property
    def sim_seed(self) -> int | None:
        """Simulation seed (SUMO and tracker) of the current episode; None before the first
        reset."""
        return self._seed

    @property
    def t_s(self) -> float:
        return float(self.tick.t_s)

    @property
    def frame(self) -> int:
        return int(self.tick.frame)

    def _obs(self) -> dict:
        cfg, ego = self.config, self.ego
        obs_ego = np.array([min(ego.speed_mps, cfg.max_speed_mps), np.clip(ego.accel_mps2, -20, 20),
                            max(self.route.length_m - ego.s_m, 0.0),
                            min(self.route.speed_limit_at(ego.s_m), 50.0)], np.float32)
        feats = np.zeros((cfg.k_nearest, _FEATURES), np.float32)
        mask = np.zeros(cfg.k_nearest, np.int8)
        trk = self._frames[-1][1]
        sel = np.flatnonzero(trk.trk_valid & (trk.actor_type != ActorType.EGO))
        rel = trk.xy_m[sel] - ego.xy_m
        dist = np.linalg.norm(rel, axis=1)
        keep = np.argsort(dist, kind="stable")[:cfg.k_nearest]
        keep = keep[dist[keep] <= cfg.obs_radius_m]
        rows = sel[keep]
        n = rows.size
        if n:
            heading = [ego.heading_rad]
            feats[:n, 0:2] = to_actor_frame(trk.xy_m[rows][None], ego.xy_m[None], heading)[0]
            feats[:n, 2:4] = rotate_to_actor(trk.vel_mps[rows][None], heading)[0]
            feats[:n, 4] = np.angle(np.exp(1j * (trk.heading_rad[rows] - ego.heading_rad)))
            feats[:n, 5] = trk.actor_type[rows]
            feats[:n, 6], feats[:n, 7] = trk.length_m[rows], trk.width_m[rows]
            mask[:n] = 1
        return {"ego": obs_ego, "actors": np.clip(feats, -1e4, 1e4), "mask": mask}

    def _info(self, vru_hits: list, other_hits: list) -> dict:
        actors, ego = self.tick.actors, self.ego
        vru = actors.is_vru
        vru_states = actors.select(vru)
        gap, ttc = vru_safety(ego, vru_states)
        conflict, ttc_conflict = conflict_masks(
            gap, ttc, ego.speed_mps, dist_m=self.config.conflict_dist_m,
            ttc_bound_s=self.config.conflict_ttc_s, moving_mps=self.config.moving_mps)
        return {"t_s": self.t_s, "frame": self.frame, "ego_s_m": ego.s_m,
                "ego_speed_mps": ego.speed_mps, "ego_accel_mps2": ego.accel_mps2,
                "min_vru_gap_m": float(gap.min()) if gap.size else float("inf"),
                "min_vru_ttc_s": float(ttc.min()) if ttc.size else float("inf"),
                "conflict_ids": list(vru_states.actor_ids[conflict]),
                "ttc_conflict_ids": list(vru_states.actor_ids[ttc_conflict]),
                "vru_collisions": list(vru_hits), "other_collisions": list(other_hits),
                "collision_events": list(self.collision_events),
                "route_length_m": self.route.length_m}


if ENV_ID not in gym.envs.registry:
    gym.register(id=ENV_ID, entry_point="sim.closed_loop.env:VRUHarnessEnv")
