"""highway-env as a second world: the same `step() -> WorldTick` interface as `sim.world.sumo.SumoWorld`.

`HighwayWorld(env_id, seed=...)` builds a highway-env environment headless (`render_mode=None`,
`SDL_VIDEODRIVER=dummy`), turns its lane network into an `HDMap` (one "road" polygon and one
directed centreline per lane) and reports every vehicle as an `ActorType.VEHICLE` each 0.1 s tick.

Frame. highway-env draws with y pointing DOWN (screen coordinates) and measures headings from +x
towards +y, i.e. clockwise on screen. The conversion to the harness frame (docs/architecture.md:
y north, heading counter-clockwise) happens once, here, in `world_from_highway`: x_world = x, y_world = -y,
heading_world = -heading. highway-env's vehicle position is already the bounding-box centroid.

Stepping. `env.step()` is not called: it ties the physics to the controlled vehicle's action, builds
an observation and a reward, and ends the episode when the controlled vehicle arrives. Instead each
tick runs the inner loop of `AbstractEnv._simulate` itself: `simulation_hz / 10` sub-steps of
`road.act(); road.step(1 / simulation_hz)`, so one `step()` advances exactly 0.1 s. The controlled
vehicle is replaced by an IDM/MOBIL vehicle (highway-env's `IDMVehicle`, like the others) at every
reset, so all traffic follows one policy. Intersection envs keep spawning vehicles at
`spawn_per_s` and clear those leaving, as their own `step()` does.

Vehicles leave the world when they drive off the end of the network (`not vehicle.on_road`) or
collide (both parties are removed, counted in `.collisions`, like SUMO's default collision action).
When no vehicle is left the episode ends and the env is reset with the next episode seed,
`SeedSequence([seed, episode])`, so a world is a deterministic function of (env_id, seed, config).
Actor ids ("hw000000", ...) are unique over the whole run, across episodes.
"""

from __future__ import annotations

import dataclasses
import math
import os
import warnings

import numpy as np

from sim.hdmap import Centerlines, HDMap, PolygonLayer, POLYGON_LAYERS, StopLines
from sim.types import ActorStates, ActorType, DT_S, SignalStates, wrap_angle
from sim.world.sumo import WorldError, WorldTick

__all__ = [
    "HighwayConfig",
    "HIGHWAY_DEFAULT",
    "HIGHWAY_FAST",
    "SUPPORTED_ENV_IDS",
    "HighwayWorld",
    "check_env_id",
    "scenario_name",
    "world_from_highway",
    "lane_id",
    "hdmap_from_network",
    "check_highway_determinism",
]

SCENARIO_PREFIX = "hwy_"

# Single-agent driving envs with a lane network and IDM traffic. Excluded: parking (no lanes to
# drive, parked obstacles), lane-keeping (no render_mode argument), multi-agent variants.
SUPPORTED_ENV_IDS = (
    "exit-v0", "exit-v1",
    "highway-v0", "highway-fast-v0",
    "intersection-v0", "intersection-v1", "intersection-v2",
    "merge-v0", "merge-v1", "merge-generic-v0", "merge-generic-v1",
    "racetrack-v0", "racetrack-v1", "racetrack-large-v0", "racetrack-large-v1",
    "racetrack-oval-v0", "racetrack-oval-v1",
    "roundabout-v0", "roundabout-v1", "roundabout-generic-v0", "roundabout-generic-v1",
    "two-way-v0",
    "u-turn-v0", "u-turn-v1",
)


@dataclasses.dataclass(frozen=True)
class HighwayConfig:
    """How a highway-env world runs and is mapped.

    simulation_hz: highway-env physics rate (Hz); a positive multiple of 10 so a 0.1 s tick is a
      whole number of sub-steps. spawn_per_s: expected spawn attempts per second in intersection
      envs (highway-env's default is 0.6 attempts per 1 Hz policy step). default_duration_s:
      simulated seconds of a shard when the caller gives none. curve_step_m / straight_step_m:
      arc-length spacing of map samples on curved / straight lanes (m).
    """

    simulation_hz: int = 20
    spawn_per_s: float = 0.6
    default_duration_s: float = 300.0
    curve_step_m: float = 1.0
    straight_step_m: float = 50.0

    def __post_init__(self):
        if self.simulation_hz <= 0 or self.simulation_hz % 10:
            raise ValueError(f"HighwayConfig.simulation_hz must be a positive multiple of 10, "
                             f"got {self.simulation_hz}")
        if not 0.0 <= self.spawn_per_s <= 1.0 / DT_S:
            raise ValueError(f"HighwayConfig.spawn_per_s must be in [0, 10], "
                             f"got {self.spawn_per_s}")
        for name in ("default_duration_s", "curve_step_m", "straight_step_m"):
            if not getattr(self, name) > 0:
                raise ValueError(f"HighwayConfig.{name} must be > 0, got {getattr(self, name)}")

    @property
    def substeps(self) -> int:
        """highway-env sub-steps per 0.1 s tick."""
        return self.simulation_hz // 10


HIGHWAY_DEFAULT = HighwayConfig()
HIGHWAY_FAST = dataclasses.replace(HIGHWAY_DEFAULT, simulation_hz=10)


def check_env_id(env_id: str) -> str:
    """Return `env_id` if HighwayWorld supports it; raise ValueError (one line, listing the
    supported ids) otherwise."""
    if env_id not in SUPPORTED_ENV_IDS:
        raise ValueError(f"unsupported highway-env id {env_id!r} (supported: "
                         f"{', '.join(SUPPORTED_ENV_IDS)})")
    return env_id


def scenario_name(env_id: str) -> str:
    """Scenario name used for shard names, e.g. 'intersection-v1' -> 'hwy_intersection-v1'.
    Raises ValueError for an unsupported id."""
    return SCENARIO_PREFIX + check_env_id(env_id)


def world_from_highway(xy: np.ndarray,
                       heading: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
    """highway-env (x right, y down, heading clockwise on screen) -> world frame (x east, y north,
    heading rad CCW from +x, wrapped to (-pi, pi]). xy: (..., 2) m. Returns (xy_m, heading_rad)."""
    xy_m = np.array(xy, dtype=np.float64, copy=True)
    xy_m[..., 1] *= -1.0
    return xy_m, wrap_angle(-np.asarray(heading, dtype=np.float64))


def lane_id(lane_index) -> str:
    """Map element id of a highway-env lane index (from_node, to_node, i) -> 'from>to>i'."""
    start, end, i = lane_index
    return f"{start}>{end}>{int(i)}"


def _lane_samples(lane, config: HighwayConfig) -> np.ndarray:
    """(S,) arc lengths (m) along a lane, ends included."""
    from highway_env.road.lane import StraightLane

    step = config.straight_step_m if isinstance(lane, StraightLane) else config.curve_step_m
    return np.linspace(0.0, float(lane.length), max(2, math.ceil(lane.length / step) + 1))


def _lane_geometry(lane, config: HighwayConfig) -> tuple[np.ndarray, np.ndarray]:
    """(centreline (S, 2), polygon (2S, 2)) of one lane in the world frame."""
    s = _lane_samples(lane, config)
    half = np.array([lane.width_at(si) / 2.0 for si in s])
    centre = np.array([lane.position(si, 0.0) for si in s])
    left = np.array([lane.position(si, -h) for si, h in zip(s, half)])
    right = np.array([lane.position(si, h) for si, h in zip(s, half)])
    centre_m, _ = world_from_highway(centre, 0.0)
    ring_m, _ = world_from_highway(np.concatenate([left, right[::-1]]), 0.0)
    return centre_m, ring_m


def hdmap_from_network(network, *, name: str, config: HighwayConfig = HIGHWAY_DEFAULT) -> HDMap:
    """HDMap of a highway-env `RoadNetwork`: per lane a "road" polygon (lane surface, full width)
    and a vehicle centreline in travel direction (s increasing), world frame; no signals."""
    ids, lines, rings = [], [], []
    for start, ends in network.graph.items():
        for end, lanes in ends.items():
            for i, lane in enumerate(lanes):
                centre, ring = _lane_geometry(lane, config)
                ids.append(lane_id((start, end, i)))
                lines.append(centre)
                rings.append(ring)
    polygons = {layer: PolygonLayer.empty() for layer in POLYGON_LAYERS}
    polygons["road"] = PolygonLayer.from_list(ids, rings)
    n = len(ids)
    centerlines = Centerlines.from_list(ids, lines, [True] * n, [False] * n)
    hdmap = HDMap(polygons, centerlines, StopLines.empty(), name=name)
    hdmap.validate()
    return hdmap


def _episode_seed(seed: int, episode: int) -> int:
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


_IDM_CLASS_DEFAULTS: dict = {}  # IDMVehicle class attributes that intersection envs overwrite


def _restore_idm_defaults() -> None:
    """Undo the class-wide IDM tweaks an intersection env makes at reset (DISTANCE_WANTED, ...),
    so a world depends only on its own (env_id, seed, config), not on envs run before it."""
    from highway_env.vehicle.behavior import IDMVehicle

    if not _IDM_CLASS_DEFAULTS:
        for name in ("DISTANCE_WANTED", "COMFORT_ACC_MAX", "COMFORT_ACC_MIN"):
            _IDM_CLASS_DEFAULTS[name] = IDMVehicle.__dict__.get(name, getattr(IDMVehicle, name))
    for name, value in _IDM_CLASS_DEFAULTS.items():
        setattr(IDMVehicle, name, value)


def _make_env(env_id: str, config: HighwayConfig):
    """The unwrapped highway-env environment, configured for 0.1 s ticks and long episodes."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    import gymnasium
    import highway_env  # noqa: F401  (registers the envs)

    env_config = {"simulation_frequency": config.simulation_hz, "policy_frequency": 10,
                  "duration": 10 ** 9}
    _restore_idm_defaults()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "env-v0 is out of date" deprecation notices
        env = gymnasium.make(check_env_id(env_id), render_mode=None, config=env_config)
    return env.unwrapped


class HighwayWorld:
    """A running highway-env simulation with SumoWorld's interface (`sim.types.World`).

    `HighwayWorld(env_id, seed=...)`; `step()` advances 0.1 s and returns a `WorldTick` (actors
    sorted by id, all ActorType.VEHICLE; `SignalStates.empty()`). Attributes: `.hdmap`,
    `.scenario_name`, `.default_duration_s`, `.env` (the unwrapped highway-env env), `.episode`,
    `.collisions` (vehicles removed after a crash), `.teleports` (always 0). Context manager.
    Raises ValueError for an unsupported id or a negative seed; WorldError if a reset changes the
    road network (the map is static).
    """

    def __init__(self, env_id: str, *, seed: int, config: HighwayConfig = HIGHWAY_DEFAULT):
        if int(seed) < 0:
            raise ValueError(f"HighwayWorld: seed must be >= 0, got {seed}")
        self.env_id = check_env_id(env_id)
        self.scenario_name = scenario_name(env_id)
        self.seed = int(seed)
        self.config = config
        self.default_duration_s = float(config.default_duration_s)
        self.frame = -1
        self.episode = -1
        self.teleports = 0
        self.collisions = 0
        self._ids: dict[int, tuple[object, str]] = {}  # id(vehicle) -> (vehicle, actor id)
        self._next_id = 0
        self.env = _make_env(env_id, config)
        self._reset()
        self.hdmap = hdmap_from_network(self.env.road.network, name=self.scenario_name,
                                        config=config)
        self._lane_ids = set(self.hdmap.centerlines.lane_ids)

    @property
    def road(self):
        """The highway-env `Road` (network + vehicles) of the current episode."""
        return self.env.road

    @property
    def t_s(self) -> float:
        """Simulated time of the last tick (s); 0 before the first step."""
        return round((self.frame + 1) * DT_S, 9)

    def __enter__(self) -> "HighwayWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Close the env (idempotent)."""
        if self.env is not None:
            self.env.close()
            self.env = None

    def is_finished(self) -> bool:
        """Never: an emptied world resets to the next episode."""
        return False

    def _reset(self) -> None:
        """Start the next episode and hand its controlled vehicles to IDM/MOBIL."""
        self.episode += 1
        _restore_idm_defaults()
        self.env.reset(seed=_episode_seed(self.seed, self.episode))
        road = self.env.road
        for ego in list(self.env.controlled_vehicles):
            road.vehicles[road.vehicles.index(ego)] = self._idm_from(ego)
        self.env.controlled_vehicles = []
        if self.episode > 0:
            now = {lane_id((a, b, i)) for a, ends in road.network.graph.items()
                   for b, lanes in ends.items() for i in range(len(lanes))}
            if now != self._lane_ids:
                raise WorldError(f"{self.env_id}: the road network changed at reset "
                                 f"(episode {self.episode}); the map must be static")

    def _idm_from(self, vehicle):
        """An IDMVehicle at `vehicle`'s state, with its route (or one to the env's destination)."""
        from highway_env.vehicle.behavior import IDMVehicle

        idm = IDMVehicle(self.env.road, vehicle.position, heading=vehicle.heading,
                         speed=vehicle.speed, route=getattr(vehicle, "route", None))
        destination = self.env.config.get("destination")
        if idm.route is None and destination:
            idm.plan_route_to(destination)
        if idm.route is None:
            idm.route = [idm.lane_index]
        idm.randomize_behavior()
        return idm

    def step(self) -> WorldTick:
        """Advance one 0.1 s tick; return ground truth in the world frame."""
        from highway_env.envs.intersection_env import IntersectionEnv

        env, dt = self.env, 1.0 / self.config.simulation_hz
        for _ in range(self.config.substeps):
            env.road.act()
            env.road.step(dt)
            env.steps += 1
        env.time += DT_S
        if isinstance(env, IntersectionEnv):  # what IntersectionEnv.step adds to _simulate
            env._clear_vehicles()
            env._spawn_vehicle(spawn_probability=self.config.spawn_per_s * DT_S)
        self._remove_departed()
        if not env.road.vehicles:
            self._reset()
        self.frame += 1
        return WorldTick(self.frame, self.t_s, self._read_actors(), SignalStates.empty())

    def _remove_departed(self) -> None:
        """Drop crashed vehicles and those that drove off the end of the network."""
        road = self.env.road
        crashed = sum(bool(v.crashed) for v in road.vehicles)
        self.collisions += crashed
        road.vehicles = [v for v in road.vehicles if not v.crashed and v.on_road]

    def _actor_id(self, vehicle) -> str:
        key = id(vehicle)
        if key not in self._ids:
            self._ids[key] = (vehicle, f"hw{self._next_id:06d}")
            self._next_id += 1
        return self._ids[key][1]

    def _read_actors(self) -> ActorStates:
        vehicles = list(self.env.road.vehicles)
        alive = {id(v) for v in vehicles}
        self._ids = {k: v for k, v in self._ids.items() if k in alive}
        if not vehicles:
            return ActorStates.empty()
        ids = np.array([self._actor_id(v) for v in vehicles], dtype=object)
        xy, heading = world_from_highway(np.array([v.position for v in vehicles], dtype=np.float64),
                                         np.array([v.heading for v in vehicles]))
        speed = np.array([v.speed for v in vehicles], dtype=np.float64)
        size = np.array([(v.LENGTH, v.WIDTH) for v in vehicles], dtype=np.float64)
        order = np.argsort(ids.astype(str), kind="stable")
        return ActorStates(ids[order], np.full(len(ids), int(ActorType.VEHICLE), np.int8),
                           xy[order], heading[order], speed[order], size[order, 0].copy(),
                           size[order, 1].copy())


def check_highway_determinism(env_id: str, *, seed: int, ticks: int = 50,
                              config: HighwayConfig = HIGHWAY_DEFAULT) -> None:
    """Run `ticks` ticks twice with one seed; raise AssertionError if any actor state differs."""
    runs = []
    for _ in range(2):
        with HighwayWorld(env_id, seed=seed, config=config) as world:
            runs.append([world.step().actors for _ in range(ticks)])
    for k, (a, b) in enumerate(zip(*runs)):
        for f in dataclasses.fields(ActorStates):
            if not np.array_equal(getattr(a, f.name), getattr(b, f.name)):
                raise AssertionError(f"{env_id} seed {seed}: ActorStates.{f.name} differs at "
                                     f"tick {k}")
