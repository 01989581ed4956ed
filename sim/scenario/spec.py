"""Scenario definitions: TOML files loaded into frozen, validated dataclasses.

A scenario names a road network (a `.net.xml` file or a generator recipe: netgenerate grid /
spider / rand, or plain-XML nodes and edges for netconvert), the demand (pedestrians, bicycles and
vehicles per hour and their behaviour), SUMO options and the tracker settings (its `[tracker]`
table fills a `sim.tracking.config.TrackerConfig`: sensor noise, dropouts, filter tuning). The
format is documented field by field in docs/scenarios.md. The specs are checked dataclasses
(sim.common.checked: coercion, range checks, TOML tables).

Every validation failure raises `ScenarioError` (= `sim.common.checked.CheckedError`) whose message is
one line naming the file and the dotted field, e.g.
``scenarios/x.toml: demand.bicycles_per_hour: must be >= 0, got -3``. CLIs wrap their work in
`die_on_scenario_error()` to print that line to stderr and exit with status 2.

Built-in scenarios live in scenarios/*.toml and are looked up by file stem (`load_scenario`,
`list_scenarios`); `scenario_for_net` wraps any user network with the default demand.

The plain-XML tables live in sim.scenario.plain and the allow-list of `extra_args` in
sim.scenario.extra_args; both are re-exported here.
"""

import contextlib
import dataclasses
import hashlib
import json
import sys
import typing
from pathlib import Path

from sim.common.checked import Checked, CheckedError, from_table, read_toml, spec
from sim.common.errors import one_line
from sim.scenario.extra_args import check_extra_args
from sim.scenario.plain import ConnectionSpec, CrossingSpec, EdgeSpec, NodeSpec, PlainSpec
from sim.tracking.config import TRACKER_DEFAULT, TrackerConfig
from sim.scenario.motion import VRU_MOTION_OFF, VruMotionSpec

__all__ = [
    "DEFAULT_SCENARIO",
    "DEFAULT_DEMAND",
    "DEFAULT_SUMO",
    "SCENARIO_DIR",
    "ConnectionSpec",
    "CrossingSpec",
    "DemandSpec",
    "EdgeSpec",
    "EgoSpec",
    "GridSpec",
    "NetworkSpec",
    "NodeSpec",
    "PlainSpec",
    "RandSpec",
    "Scenario",
    "ScenarioError",
    "SpiderSpec",
    "SumoSpec",
    "VruMotionSpec",
    "die_on_scenario_error",
    "list_scenarios",
    "load_scenario",
    "load_scenario_file",
    "scenario_for_net",
]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"
DEFAULT_SCENARIO = "urban_grid"
GENERATORS = ("grid", "spider", "rand", "netconvert")
MAX_DURATION_S = 86400.0      # one simulated day: longer runs are a typo, not a dataset
MAX_RATE_PER_HOUR = 36000.0   # ten departures a second per class (1e12 would hang randomTrips)


ScenarioError = CheckedError  # the error of every checked spec (sim.common.checked); one class


# ----------------------------------------------------------------------------- network


@dataclasses.dataclass(frozen=True)
class GridSpec(Checked):
    """netgenerate --grid: `number` x `number` junctions `length_m` apart, with dead-end arms of
    `attach_length_m` (0 = none) on the outer junctions."""

    number: int = spec(3, ge=2, le=30)
    length_m: float = spec(120.0, gt=0, le=5000)
    attach_length_m: float = spec(60.0, ge=0, le=5000)


@dataclasses.dataclass(frozen=True)
class SpiderSpec(Checked):
    """netgenerate --spider: `arms` radial roads, `circles` rings `radius_m` apart."""

    arms: int = spec(5, ge=3, le=32)
    circles: int = spec(2, ge=1, le=30)
    radius_m: float = spec(80.0, gt=0, le=5000)
    omit_center: bool = False
    attach_length_m: float = spec(0.0, ge=0, le=5000)


@dataclasses.dataclass(frozen=True)
class RandSpec(Checked):
    """netgenerate --rand: `iterations` edges added between nodes min..max distance apart."""

    iterations: int = spec(30, ge=1, le=5000)
    min_distance_m: float = spec(60.0, gt=0, le=10000)
    max_distance_m: float = spec(150.0, gt=0, le=10000)
    seed: int = spec(1, ge=0, le=2**31 - 1)

    def _cross_check(self):
        if self.max_distance_m < self.min_distance_m:
            raise ScenarioError(f"must be >= min_distance_m ({self.min_distance_m}), got "
                                f"{self.max_distance_m}", field="max_distance_m")


@dataclasses.dataclass(frozen=True)
class NetworkSpec(Checked):
    """Where the road network comes from: `net_file`, or `generator` with its parameters plus the
    realism options passed to netgenerate/netconvert (sidewalks, crossings, bike lanes, TLS).
    Speeds in m/s, widths and lengths in metres."""

    net_file: Path | None = None
    generator: str = spec("", choices=("",) + GENERATORS)
    lanes: int = spec(2, ge=1, le=8)
    lane_width_m: float = spec(3.2, gt=0, le=20)
    speed_mps: float = spec(13.89, gt=0, le=70)
    sidewalks: bool = True
    sidewalk_width_m: float = spec(2.0, gt=0, le=20)
    crossings: bool = True
    crossing_width_m: float = spec(4.0, gt=0, le=20)
    bike_lanes: bool = True
    bike_lane_width_m: float = spec(1.5, gt=0, le=20)
    traffic_lights: str = spec("all", choices=("all", "guess", "none"))
    tls_type: str = spec("static", choices=("static", "actuated"))
    tls_cycle_s: int = spec(0, ge=0, le=3600)  # 0 = SUMO's default (90 s)
    tls_layout: str = spec("opposites", choices=("opposites", "incoming"))
    tls_ignore_internal_jam: bool = True
    left_turn_lanes: int = spec(0, ge=0, le=4)
    turnarounds: bool = False
    corner_detail: int = spec(5, ge=0, le=100)
    extra_args: tuple[str, ...] = ()
    grid: GridSpec = GridSpec()
    spider: SpiderSpec = SpiderSpec()
    rand: RandSpec = RandSpec()
    plain: PlainSpec = PlainSpec()

    def _cross_check(self):
        if (self.net_file is None) == (self.generator == ""):
            raise ScenarioError("set exactly one of net_file or generator", field="generator")
        if self.net_file is not None and not self.net_file.is_file():
            raise ScenarioError(f"file not found: {self.net_file}", field="net_file")
        check_extra_args(self.extra_args, "netconvert" if self.generator == "netconvert"
                         else "netgenerate" if self.generator else "network")
        if self.generator == "netconvert" and (not self.plain.nodes or not self.plain.edges):
            raise ScenarioError("generator 'netconvert' needs plain.nodes and plain.edges",
                                field="plain")
        if self.generator != "netconvert" and not self.plain.empty:
            raise ScenarioError("only valid with generator = 'netconvert'", field="plain")
        if self.generator == "netconvert" and self.left_turn_lanes:
            raise ScenarioError("netgenerate only; give plain edges more lanes instead",
                                field="left_turn_lanes")


# ----------------------------------------------------------------------------- demand etc.


@dataclasses.dataclass(frozen=True)
class DemandSpec(Checked):
    """Traffic demand (randomTrips.py) and behaviour (vTypes).

    Rates are departures per hour over [0, duration_s]. `*_speed_dev` is the deviation of SUMO's
    speedFactor "normc(1,dev,0.2,2)". Red-light violation: a `ped_red_violation_prob` fraction of
    pedestrians get jmDriveAfterRedTime = `ped_red_violation_window_s` (what the striping model
    honours: they still enter a crossing whose red started less than that many seconds ago); a
    `bike_red_violation_prob` share of bicycles gets jmDriveAfterRedTime =
    `bike_red_violation_window_s` (they pass a red light that began less than that ago).
    """

    pedestrians_per_hour: float = spec(1200.0, ge=0, le=MAX_RATE_PER_HOUR)
    bicycles_per_hour: float = spec(900.0, ge=0, le=MAX_RATE_PER_HOUR)
    vehicles_per_hour: float = spec(600.0, ge=0, le=MAX_RATE_PER_HOUR)
    min_trip_distance_m: float = spec(50.0, ge=0, le=100000)
    vehicle_fringe_factor: float = spec(5.0, ge=1, le=1e6)
    random_depart: bool = True
    ped_speed_dev: float = spec(0.1, ge=0, le=1)
    bike_speed_dev: float = spec(0.15, ge=0, le=1)
    veh_speed_dev: float = spec(0.1, ge=0, le=1)
    jm_crossing_gap_m: float = spec(8.0, ge=0, le=100)
    ped_impatience: float = spec(0.1, ge=0, le=1)
    ped_red_violation_prob: float = spec(0.05, ge=0, le=1)
    ped_red_violation_window_s: float = spec(30.0, gt=0, le=3600)
    bike_red_violation_prob: float = spec(0.0, ge=0, le=1)
    bike_red_violation_window_s: float = spec(5.0, gt=0, le=3600)
    bike_max_speed_mps: float = spec(6.0, gt=0, le=20)
    bike_lat_alignment: str = spec("right", choices=(
        "right", "center", "left", "arbitrary", "nice", "compact"))
    bike_min_gap_lat_m: float = spec(0.3, ge=0, le=5)
    bike_max_speed_lat_mps: float = spec(1.0, gt=0, le=10)
    # Bicycle vType attributes that are written only when set (None: SUMO's own default, and
    # the vType file, Scenario.to_dict() and so the shard identity stay as they were before).
    bike_desired_max_speed_mps: float | None = spec(None, gt=0, le=20)
    bike_accel_mps2: float | None = spec(None, gt=0, le=10)
    bike_decel_mps2: float | None = spec(None, gt=0, le=10)
    bike_sigma: float | None = spec(None, ge=0, le=1)
    bike_speed_factor_mean: float | None = spec(None, ge=0.2, le=2)
    # Riders who do not yield to vehicles at junctions: SUMO's jmIgnoreFoeProb and
    # jmIgnoreJunctionFoeProb at this probability, for foes of any speed (jmIgnoreFoeSpeed 100
    # m/s). 1: a rider rides on whatever the ego does (the closed loop's interaction scenarios).
    bike_ignore_foe_prob: float | None = spec(None, ge=0, le=1)

    OPTIONAL_FIELDS: typing.ClassVar[tuple[str, ...]] = (
        "bike_desired_max_speed_mps", "bike_accel_mps2", "bike_decel_mps2", "bike_sigma",
        "bike_speed_factor_mean", "bike_ignore_foe_prob")


@dataclasses.dataclass(frozen=True)
class SumoSpec(Checked):
    """SUMO run options. lateral_resolution_m > 0 turns on the sublane model (bicycles move
    laterally); time_to_teleport_s = -1 never teleports jammed vehicles."""

    lateral_resolution_m: float = spec(0.8, gt=0, le=10)
    pedestrian_model: str = spec("striping", choices=("striping", "nonInteracting", "jupedsim"))
    collision_check_junctions: bool = True
    collision_action: str = spec("warn", choices=("none", "warn", "teleport", "remove"))
    time_to_teleport_s: float = spec(300.0, ge=-1, le=MAX_DURATION_S)
    ignore_route_errors: bool = True
    extra_args: tuple[str, ...] = ()

    def _cross_check(self):
        check_extra_args(self.extra_args, "SUMO")


@dataclasses.dataclass(frozen=True)
class EgoSpec(Checked):
    """The closed-loop ego's route: `edges` (SUMO edge ids in driving order) fixes it, e.g. to
    make it take a given turn; empty = `sim.closed_loop.ego.pick_ego_route`'s automatic choice. Whether the
    edges exist and connect is checked when the env builds the route (RouteError)."""

    edges: tuple[str, ...] = ()


DEFAULT_DEMAND = DemandSpec()
DEFAULT_SUMO = SumoSpec()


@dataclasses.dataclass(frozen=True)
class Scenario(Checked):
    """One scenario: network, demand, SUMO options, tracker settings, the closed-loop ego's
    route and the VRU motion layer (`[vru_motion]`); duration in seconds."""

    name: str
    description: str = ""
    duration_s: float = spec(600.0, gt=0, le=MAX_DURATION_S)
    step_length_s: float = spec(0.1, ge=0.1, le=0.1)
    network: NetworkSpec = NetworkSpec(generator="grid")
    demand: DemandSpec = DEFAULT_DEMAND
    sumo: SumoSpec = DEFAULT_SUMO
    tracker: TrackerConfig = TRACKER_DEFAULT
    ego: EgoSpec = EgoSpec()
    vru_motion: VruMotionSpec = VRU_MOTION_OFF

    def _cross_check(self):
        if not self.name or any(c in self.name for c in "/\\ \t"):
            raise ScenarioError(f"must be a non-empty name without spaces or slashes, got "
                                f"{self.name!r}", field="name")

    def to_dict(self) -> dict:
        """A JSON-ready dict of every field (paths as strings), less what is unset and leaves
        every byte as before: the optional `[demand]` fields that are None and a `[vru_motion]`
        table that is not enabled (so existing shards keep their identity key)."""
        d = json.loads(json.dumps(dataclasses.asdict(self), default=str))
        for name in DemandSpec.OPTIONAL_FIELDS:
            if d["demand"].get(name) is None:
                d["demand"].pop(name, None)
        if not self.vru_motion.enabled:
            d.pop("vru_motion")
        return d

    def content_hash(self) -> str:
        """sha256 hex of all fields plus the bytes of `network.net_file` when set."""
        h = hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode())
        if self.network.net_file is not None:
            h.update(hashlib.sha256(self.network.net_file.read_bytes()).digest())
        return h.hexdigest()


# ----------------------------------------------------------------------------- loading


def _check_generator_tables(network) -> None:
    """[network.grid] etc. only next to the matching generator (a typo guard)."""
    if not isinstance(network, dict):
        return
    for sub, generator in (("grid", "grid"), ("spider", "spider"), ("rand", "rand"),
                           ("plain", "netconvert")):
        if sub in network and network.get("generator") != generator:
            raise ScenarioError(f"only valid with generator = {generator!r}",
                                field=f"network.{sub}")


def load_scenario_file(path: Path | str) -> Scenario:
    """Load and validate one scenario TOML; `name` defaults to the file stem.

    Raises ScenarioError (one line, naming the file and dotted field), also for a file with no
    keys at all and for one that is not UTF-8 text.
    """
    path = Path(path)
    data = read_toml(path)
    if not data:  # a wrong or truncated file must not silently become the default scenario
        raise ScenarioError("empty scenario file: no keys (give at least `name` or a table; "
                            "docs/scenarios.md)", source=_display(path))
    data.setdefault("name", path.stem)
    try:
        _check_generator_tables(data.get("network"))
        return from_table(Scenario, data, "", path.resolve().parent)
    except ScenarioError as e:
        raise e.located(source=_display(path)) from None


def _display(path: Path) -> str:
    """The path relative to the current directory when below it, else as given."""
    with contextlib.suppress(ValueError):
        return str(path.resolve().relative_to(Path.cwd()))
    return str(path)


def list_scenarios() -> list[str]:
    """Sorted names (file stems) of the built-in scenarios in scenarios/."""
    return sorted(p.stem for p in SCENARIO_DIR.glob("*.toml"))


def load_scenario(name_or_path: str | Path) -> Scenario:
    """A built-in scenario by name, or a scenario TOML by path. A built-in's `name` must equal
    its file stem. Raises ScenarioError for an unknown name or an invalid file."""
    text = str(name_or_path)
    if text.endswith(".toml") or Path(text).is_file() or "/" in text:
        return load_scenario_file(Path(text))
    if text not in list_scenarios():
        raise ScenarioError(f"unknown scenario {text!r} (built-in: {', '.join(list_scenarios())};"
                            " or give a path to a .toml file)", field="scenario")
    scenario = load_scenario_file(SCENARIO_DIR / f"{text}.toml")
    if scenario.name != text:
        raise ScenarioError(f"must equal the file stem {text!r}, got {scenario.name!r}",
                            field="name", source=_display(SCENARIO_DIR / f"{text}.toml"))
    return scenario


def scenario_for_net(net_path: Path | str, *, duration_s: float = 600.0) -> Scenario:
    """A scenario around a user `.net.xml` (e.g. an OSM import) with the default demand, SUMO
    options and tracker settings. Raises ScenarioError if the file does not exist."""
    path = Path(net_path).expanduser().resolve()
    stem = path.name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net")
    stem = stem.replace(" ", "_") or "net"
    try:
        return Scenario(name=stem, description=f"user network {path.name}", duration_s=duration_s,
                        network=NetworkSpec(net_file=path))
    except ScenarioError as e:
        raise e.located(prefix="network", source="--net") from None


@contextlib.contextmanager
def die_on_scenario_error(*also: type[Exception]):
    """CLI pattern: turn ScenarioError (and the `also` exception types) into one stderr line
    ``error: <message>`` and exit status 2. Use as ``with die_on_scenario_error(): ...`` or as a
    decorator."""
    try:
        yield
    except (ScenarioError, *also) as e:
        print(f"error: {one_line(e)}", file=sys.stderr)
        raise SystemExit(2) from None


def main(argv: list[str] | None = None) -> int:
    """`python -m sim.scenario [NAME|PATH ...]`: list built-ins or validate and summarise."""
    import argparse

    parser = argparse.ArgumentParser(prog="python -m sim.scenario", description=(
        "List the built-in scenarios, or validate scenario TOML files / names and print them."))
    parser.add_argument("scenarios", nargs="*", help="built-in names or paths to .toml files")
    args = parser.parse_args(argv)
    with die_on_scenario_error():
        for item in args.scenarios or list_scenarios():
            s = load_scenario(item)
            print(f"{s.name}: {s.description or '(no description)'} "
                  f"[{s.network.generator or s.network.net_file}, {s.duration_s:g} s, "
                  f"hash {s.content_hash()[:12]}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
