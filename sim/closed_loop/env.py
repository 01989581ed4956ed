"""Closed-loop gymnasium environment: an ego car on a SUMO scenario among pedestrians and bicycles.

`VRUHarnessEnv` (id "VRUHarness-v0") runs the world (`sim.world.sumo.SumoWorld`) and the tracker
(`sim.tracking.tracker.Tracker`) itself. The ego drives the scenario's `[ego] edges` when set
(`sim.closed_loop.ego.route_from_edges`), else the route `sim.closed_loop.ego.pick_ego_route` picks for the network; its speed is commanded through libsumo every tick with all of SUMO's safety checks off
(speed mode 0), so it really can hit a pedestrian. SUMO runs with --collision.check-junctions and
--collision.action warn; collisions come from `simulation.getCollisions()`.

Action: Box([accel_min], [accel_max]) float32, the ego's longitudinal acceleration in m/s^2.
Observation (Dict): "ego" (4,) float32 [speed_mps, accel_mps2, remaining_route_m, speed_limit_mps];
"actors" (K, 8) float32 of the K nearest tracked actors within obs_radius_m in the ego frame
[x_m, y_m, vx_mps, vy_mps, heading_rad, actor_type, length_m, width_m]; "mask" (K,) int8.
Reward: metres progressed / 10, minus 10 per VRU collision. Terminated when the ego reaches the
end of its route; truncated after `episode_s` seconds of ego driving. `info` holds the per-tick
metrics: t_s, frame, ego_s_m, ego_speed_mps, ego_accel_mps2, min_vru_gap_m and min_vru_ttc_s
(`vru_safety` over ground truth; inf without VRUs), conflict_ids, vru_collisions,
other_collisions, collision_events (ego speed and the other's position along the ego's heading at
each ego collision: what at-fault scoring needs), route_length_m. Planners read `prediction_context()` (map, last HISTORY+1
tracked ticks, signals), `ego` and `route`. `reset(seed=None)` follows
Gymnasium (see `reset`). `step` refuses NaN / wrong-shape actions (ValueError) and a step
before reset, after the episode ended or after close (RuntimeError), as Gymnasium's envs do.

Length: a little over 400 lines: lifecycle, stepping with its input checks, collision events and
the observation views are one gymnasium class.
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
from sim.geometry import rotate_to_actor, to_actor_frame
from sim.closed_loop.safety import vru_safety
from sim.tracking.track_window import TrackRows, tracks_window
from sim.types import DT_S, HISTORY, ActorType, PredictionContext, SignalStates, VRU_TYPES

if TYPE_CHECKING:  # pragma: no cover
    from sim.tracking.tracker import Tracker, TrackedFrame
    from sim.world.sumo import SumoWorld, WorldTick

__all__ = ["ENV_ID", "EnvConfig", "DEFAULT_ENV", "QUICK_ENV", "EgoState", "VRUHarnessEnv",
           "ScenarioSource", "check_env_determinism"]

ENV_ID = "VRUHarness-v0"
EGO_ID = "ego"
_EGO_TYPE = "DEFAULT_VEHTYPE"  # SUMO's passenger car: 5 m x 1.8 m
_FEATURES = 8


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Env settings. Times in s, distances in m, accelerations in m/s^2.

    warmup_s: SUMO runs this long before the ego is inserted (VRUs populate the network).
    episode_s: ego driving time before truncation. conflict_dist_m / conflict_ttc_s: a VRU
    within this distance of the ego's box, or with a time to collision under this, is a conflict.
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
    insert_timeout_s: float = 30.0

    def __post_init__(self):
        if not (self.episode_s > 0 and self.warmup_s >= 1.0 and self.k_nearest >= 1):
            raise ValueError("EnvConfig: episode_s > 0, warmup_s >= 1 and k_nearest >= 1 required")
        if not self.accel_min_mps2 < 0 < self.accel_max_mps2:
            raise ValueError("EnvConfig: accel_min_mps2 < 0 < accel_max_mps2 required")


DEFAULT_ENV = EnvConfig()
QUICK_ENV = EnvConfig(episode_s=20.0, warmup_s=5.0, k_nearest=8)  # tests and smoke runs


@dataclasses.dataclass(frozen=True)
class EgoState:
    """The ego at the current tick: centroid xy_m (2,), heading_rad, speed_mps, accel_mps2,
    s_m (arc length along the route), length_m, width_m."""

    xy_m: np.ndarray
    heading_rad: float
    speed_mps: float
    accel_mps2: float
    s_m: float
    length_m: float
    width_m: float


class ScenarioSource:
    """Builds SUMO inputs for a built-in scenario (or TOML path) through sim.scenario.spec /
    sim.scenario.netbuild / sim.scenario.demand; demand spans warmup + episode + 10 s. Raises ScenarioError."""

    def __init__(self, name: str, duration_s: float):
        from sim.scenario.netbuild import build_network
        from sim.scenario.spec import load_scenario

        self.scenario = dataclasses.replace(load_scenario(name), duration_s=float(duration_s))
        self.net_file = build_network(self.scenario)
        self.tracker_config = self.scenario.tracker
        self.ego_edges = self.scenario.ego.edges  # () = automatic route

    def inputs(self, seed: int, workdir: Path):
        from sim.scenario.demand import build_demand

        return build_demand(self.scenario, self.net_file, seed=seed, workdir=workdir)


def _with_collision_args(inputs):
    """The inputs with --collision.check-junctions true and --collision.action warn forced."""
    args, skip = [], False
    for a in inputs.sumo_args:
        if skip:
            skip = False
            continue
        if a in ("--collision.check-junctions", "--collision.action"):
            skip = True
            continue
        args.append(a)
    args += ["--collision.check-junctions", "true", "--collision.action", "warn"]
    return dataclasses.replace(inputs, sumo_args=tuple(args))


class VRUHarnessEnv(gym.Env):
    """See the module docstring. `source` (optional) replaces the scenario pipeline: an object
    with `net_file`, `tracker_config` and `inputs(seed, workdir) -> SumoInputs`."""

    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, config: EnvConfig = DEFAULT_ENV, *, source=None):
        from sim.world.sumo_map import load_hdmap

        self.config = config
        self.source = source or ScenarioSource(config.scenario,
                                               config.warmup_s + config.episode_s + 10.0)
        self.hdmap = load_hdmap(self.source.net_file)
        edges = tuple(getattr(self.source, "ego_edges", ()) or ())
        self.route: EgoRoute = (route_from_edges(self.source.net_file, edges) if edges
                                else pick_ego_route(self.source.net_file))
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
        construction). Raises WorldError on SUMO failures."""
        if self._state == "closed":
            raise RuntimeError("VRUHarnessEnv.reset: the env is closed")
        self._state = "new"  # until this reset succeeds
        super().reset(seed=seed)
        from sim.tracking.tracker import Tracker
        from sim.world.sumo import SumoWorld, WorldError

        self._seed = int(seed) if seed is not None else int(self.np_random.integers(2 ** 31 - 1))
        self.close_world()
        if self._seed not in self._inputs:
            work = Path(self._tmp.name) / f"seed{self._seed}"
            self._inputs[self._seed] = _with_collision_args(self.source.inputs(self._seed, work))
        self.world = SumoWorld(self._inputs[self._seed], seed=self._seed, ego_id=EGO_ID)
        self.tracker = Tracker(self.source.tracker_config, seed=self._seed)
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
        try:
            arr = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"VRUHarnessEnv.step: action must be a number or shape (1,) array "
                             f"of m/s^2, got {action!r}") from None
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
        arrived = EGO_ID in traci.simulation.getArrivedIDList()
        vru_hits, other_hits = [], []
        self.collision_events = []
        prev = self.ego
        for c in traci.simulation.getCollisions():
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
        """{id, is_vru, ego_speed_mps (just before), other_lon_m (the other's centroid along the
        ego's heading from the ego's centroid; nan when unknown)} of one ego collision."""
        ids = self.tick.actors.actor_ids
        hit = np.flatnonzero(ids == other)
        lon = float("nan")
        if hit.size and prev is not None:
            rel = self.tick.actors.xy_m[hit[0]] - prev.xy_m
            lon = float(rel[0] * np.cos(prev.heading_rad) + rel[1] * np.sin(prev.heading_rad))
        return {"id": str(other), "is_vru": bool(is_vru),
                "ego_speed_mps": float(prev.speed_mps) if prev is not None else 0.0,
                "other_lon_m": lon,
                "ego_length_m": float(prev.length_m) if prev is not None else 5.0}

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
        s_m = float(self.route.project(a.xy_m[i], lo, hi)[0][0])
        if prev is not None:
            s_m = max(s_m, prev.s_m)
        accel = 0.0 if prev is None else (a.speed_mps[i] - prev.speed_mps) / DT_S
        self.ego = EgoState(a.xy_m[i].copy(), float(a.heading_rad[i]), float(a.speed_mps[i]),
                            float(accel), s_m, float(a.length_m[i]), float(a.width_m[i]))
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
        conflict = (gap <= self.config.conflict_dist_m) | (ttc < self.config.conflict_ttc_s)
        return {"t_s": self.t_s, "frame": self.frame, "ego_s_m": ego.s_m,
                "ego_speed_mps": ego.speed_mps, "ego_accel_mps2": ego.accel_mps2,
                "min_vru_gap_m": float(gap.min()) if gap.size else float("inf"),
                "min_vru_ttc_s": float(ttc.min()) if ttc.size else float("inf"),
                "conflict_ids": list(vru_states.actor_ids[conflict]),
                "vru_collisions": list(vru_hits), "other_collisions": list(other_hits),
                "collision_events": list(self.collision_events),
                "route_length_m": self.route.length_m}


def check_env_determinism(env: VRUHarnessEnv, *, seed: int, steps: int = 20) -> None:
    """Reset twice with `seed`, drive `steps` ticks with a fixed action sequence and raise
    AssertionError naming the step and key where the observations differ."""
    actions = np.random.default_rng(seed).uniform(-2.0, 2.0, size=(steps, 1)).astype(np.float32)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=seed)
        seq = [obs]
        for a in actions:
            obs, *_ = env.step(a)
            seq.append(obs)
        runs.append(seq)
    for k, (a, b) in enumerate(zip(*runs)):
        for key in a:
            if not np.array_equal(a[key], b[key]):
                raise AssertionError(f"step {k}: observation {key!r} differs between resets")


if ENV_ID not in gym.envs.registry:
    gym.register(id=ENV_ID, entry_point="sim.closed_loop.env:VRUHarnessEnv")
