"""Seeded traffic demand for a scenario: vTypes + routed pedestrians, bicycles and vehicles.

`build_demand` writes a vType file (speed distributions, junction-model and sublane parameters)
and runs SUMO's randomTrips.py (with duarouter, so every written route is valid) once per class,
then returns the `SumoInputs` the world passes to SUMO. The same seed gives the same bytes
(generation-time header comments are stripped). A class whose edges do not exist in the network
(e.g. an OSM import without sidewalks or bicycle lanes) is skipped with a `DemandWarning`.

Pedestrians crossing against red: SUMO's striping model honours the vType junction parameter
jmDriveAfterRedTime for persons (a pedestrian still enters a crossing whose red light started less
than that many seconds ago); a `ped_red_violation_prob` share of pedestrians gets that vType
through a vTypeDistribution. jmIgnoreFoeProb does not make striping pedestrians pass red lights.
"""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from sim.scenario.netbuild import NetBuildError, check_net_file, sumo_home
from sim.scenario.spec import DemandSpec, Scenario
from sim.types import DT_S
from sim.scenario.motion import VruMotionSpec

__all__ = [
    "DemandError",
    "DemandWarning",
    "SumoInputs",
    "build_demand",
    "ProbeRow",
    "probe_counts",
    "sumo_args",
    "write_vtypes",
]

PED_TYPE, PED_RED_TYPE, PED_DIST = "ped", "ped_red", "ped_dist"
BIKE_TYPE, CAR_TYPE = "bike", "car"
BIKE_OK_TYPE, BIKE_RED_TYPE = "bike_ok", "bike_red"
# randomTrips.py errors that mean "this network has no trips for the class", not a failure
_NOTHING_TO_GENERATE = ("no valid edges", "Trips couldn't be generated")
_LEADING_COMMENT = re.compile(rb"\s*<!--.*?-->", re.DOTALL)


class DemandError(RuntimeError):
    """The network cannot be read (one line naming the file), or randomTrips.py / duarouter
    failed (the message ends with the tool's stderr tail)."""


class DemandWarning(UserWarning):
    """Some demand could not be generated (e.g. no pedestrian-capable edges)."""


@dataclasses.dataclass(frozen=True)
class SumoInputs:
    """Everything SUMO needs for one run: files and extra command-line options."""

    net_file: Path
    route_files: tuple[Path, ...]
    additional_files: tuple[Path, ...]
    sumo_args: tuple[str, ...]
    vru_motion: "VruMotionSpec | None" = None  # the motion layer (sim.world.vru_motion)

    def command(self, binary: str = "sumo") -> list[str]:
        """The full SUMO command line (for libsumo.start / traci.start / subprocess)."""
        cmd = [binary, "-n", str(self.net_file)]
        if self.route_files:
            cmd += ["-r", ",".join(str(p) for p in self.route_files)]
        if self.additional_files:
            cmd += ["-a", ",".join(str(p) for p in self.additional_files)]
        return cmd + list(self.sumo_args)


def _speed_factor(dev: float) -> str:
    return f"normc(1,{dev:g},0.2,2)"


IGNORE_FOE_SPEED_MPS = 100.0  # jmIgnoreFoeSpeed: foes slower than this may be ignored (all)


def _bike_optional(demand: DemandSpec) -> dict[str, str]:
    """The bicycle vType attributes that are written only when set (unset: SUMO's defaults,
    and the file keeps the bytes it had before these fields existed)."""
    out = {}
    for attr, value in (("desiredMaxSpeed", demand.bike_desired_max_speed_mps),
                        ("accel", demand.bike_accel_mps2), ("decel", demand.bike_decel_mps2),
                        ("sigma", demand.bike_sigma)):
        if value is not None:
            out[attr] = f"{value:g}"
    if demand.bike_ignore_foe_prob is not None:  # riders who do not yield (spec.DemandSpec)
        p = f"{demand.bike_ignore_foe_prob:g}"
        out.update({"jmIgnoreFoeProb": p, "jmIgnoreJunctionFoeProb": p,
                    "jmIgnoreFoeSpeed": f"{IGNORE_FOE_SPEED_MPS:g}"})
    if demand.bike_speed_factor_mean is not None:
        out["speedFactor"] = (f"normc({demand.bike_speed_factor_mean:g},"
                              f"{demand.bike_speed_dev:g},0.2,2)")
    return out


def write_vtypes(demand: DemandSpec, path: Path) -> Path:
    """Write the vType additional file: compliant and red-walking pedestrians (mixed by a
    vTypeDistribution), a sublane bicycle (its `desiredMaxSpeed`, `accel`, `decel`, `sigma`,
    speedFactor mean and junction-foe ignoring only when set) and a passenger car."""
    root = ET.Element("additional")
    ped = {"vClass": "pedestrian", "speedFactor": _speed_factor(demand.ped_speed_dev),
           "jmCrossingGap": f"{demand.jm_crossing_gap_m:g}",
           "impatience": f"{demand.ped_impatience:g}"}
    ET.SubElement(root, "vType", {"id": PED_TYPE, **ped})
    ET.SubElement(root, "vType", {"id": PED_RED_TYPE, **ped, "color": "1,0.4,0",
                                  "jmDriveAfterRedTime": f"{demand.ped_red_violation_window_s:g}"})
    p = demand.ped_red_violation_prob
    ET.SubElement(root, "vTypeDistribution", {"id": PED_DIST,
                                              "vTypes": f"{PED_TYPE} {PED_RED_TYPE}",
                                              "probabilities": f"{1.0 - p:g} {p:g}"})
    bike = {
        "vClass": "bicycle", "length": "1.7", "width": "0.65", "minGap": "0.5",
        "maxSpeed": f"{demand.bike_max_speed_mps:g}",
        "speedFactor": _speed_factor(demand.bike_speed_dev),
        "latAlignment": demand.bike_lat_alignment, "minGapLat": f"{demand.bike_min_gap_lat_m:g}",
        "maxSpeedLat": f"{demand.bike_max_speed_lat_mps:g}", "laneChangeModel": "SL2015",
        **_bike_optional(demand)}
    q = demand.bike_red_violation_prob
    if q == 0:  # one vType (the file stays as it was before red-running bicycles existed)
        ET.SubElement(root, "vType", {"id": BIKE_TYPE, **bike})
    else:  # trips name BIKE_TYPE: make it a distribution of compliant and red-running bikes
        ET.SubElement(root, "vType", {"id": BIKE_OK_TYPE, **bike})
        ET.SubElement(root, "vType", {"id": BIKE_RED_TYPE, **bike, "color": "1,0,1",
                                      "jmDriveAfterRedTime":
                                          f"{demand.bike_red_violation_window_s:g}"})
        ET.SubElement(root, "vTypeDistribution", {"id": BIKE_TYPE,
                                                  "vTypes": f"{BIKE_OK_TYPE} {BIKE_RED_TYPE}",
                                                  "probabilities": f"{1.0 - q:g} {q:g}"})
    ET.SubElement(root, "vType", {"id": CAR_TYPE, "vClass": "passenger",
                                  "speedFactor": _speed_factor(demand.veh_speed_dev)})
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return path


def sumo_args(scenario: Scenario, *, seed: int) -> tuple[str, ...]:
    """Extra SUMO options: 0.1 s steps, sublane resolution, striping pedestrians, junction
    collision checks, teleport time, seed, quiet logs, then `sumo.extra_args`."""
    s = scenario.sumo
    return (
        "--step-length", f"{scenario.step_length_s:g}",
        "--lateral-resolution", f"{s.lateral_resolution_m:g}",
        "--pedestrian.model", s.pedestrian_model,
        "--collision.check-junctions", str(s.collision_check_junctions).lower(),
        "--collision.action", s.collision_action,
        "--time-to-teleport", f"{s.time_to_teleport_s:g}",
        "--ignore-route-errors", str(s.ignore_route_errors).lower(),
        "--seed", str(seed),
        "--no-step-log", "true",
        "--duration-log.disable", "true",
        *s.extra_args,
    )


@dataclasses.dataclass(frozen=True)
class _Class:
    """One demand class for randomTrips.py."""

    key: str  # file / id prefix
    rate_per_hour: float
    options: tuple[str, ...]
    permission: str  # SUMO vClass an edge must allow


def _classes(d: DemandSpec) -> list[_Class]:
    ped = ("--pedestrians", "--trip-attributes", f'type="{PED_DIST}"',
           "--random-departpos", "--random-arrivalpos")
    bike = ("--edge-permission", "bicycle", "--trip-attributes",
            f'type="{BIKE_TYPE}" departLane="best" departSpeed="max"')
    car = ("--edge-permission", "passenger", "--fringe-factor", f"{d.vehicle_fringe_factor:g}",
           "--trip-attributes", f'type="{CAR_TYPE}" departLane="best" departSpeed="max"')
    return [_Class("ped", d.pedestrians_per_hour, ped, "pedestrian"),
            _Class("bike", d.bicycles_per_hour, bike, "bicycle"),
            _Class("veh", d.vehicles_per_hour, car, "passenger")]


def _capable_edge_counts(net_file: Path) -> dict[str, int]:
    """Number of normal edges with a lane allowing pedestrian / bicycle / passenger."""
    import sumolib

    try:
        check_net_file(net_file)
        net = sumolib.net.readNet(str(net_file))
    except NetBuildError as e:
        raise DemandError(str(e)) from None
    except Exception as e:  # sumolib raises assorted parser errors (KeyError, SAX, ...)
        raise DemandError(f"{net_file}: cannot read SUMO network ({type(e).__name__}: {e})") \
            from None
    counts = {"pedestrian": 0, "bicycle": 0, "passenger": 0}
    for edge in net.getEdges(withInternal=False):
        if edge.getFunction():
            continue
        for vclass in counts:
            counts[vclass] += any(lane.allows(vclass) for lane in edge.getLanes())
    return counts


def _random_trips(net_file: Path, vtypes: Path, cls: _Class, *, seed: int, end_s: float,
                  min_distance_m: float, random_depart: bool, workdir: Path) -> Path | None:
    """Run randomTrips.py + duarouter for one class; return the route file (header stripped),
    or None when the network offers no trip for the class. Raises DemandError on failure."""
    trips, routes = workdir / f"{cls.key}.trips.xml", workdir / f"{cls.key}.rou.xml"
    vtype_copy = workdir / f"{cls.key}.vtypes-copy.xml"  # duarouter's copy, deleted below
    args = [sys.executable, str(sumo_home() / "tools" / "randomTrips.py"),
            "-n", str(net_file), "-a", str(vtypes), "-o", str(trips), "-r", str(routes),
            "--seed", str(seed), "-b", "0", "-e", f"{end_s:g}",
            "--insertion-rate", f"{cls.rate_per_hour:g}", "--prefix", f"{cls.key}_",
            "--min-distance", f"{min_distance_m:g}", "--vtype-output", str(vtype_copy),
            *cls.options]
    args += ["--random-depart"] if random_depart else []
    proc = subprocess.run(args, capture_output=True, text=True, cwd=workdir, check=False)
    if proc.returncode != 0 and any(m in proc.stderr for m in _NOTHING_TO_GENERATE):
        return None
    if proc.returncode != 0 or not routes.is_file():
        tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-8:])
        raise DemandError(f"randomTrips.py for {cls.key} on {net_file} failed "
                          f"(exit {proc.returncode}):\n{tail}")
    for path in (trips, routes):
        path.write_bytes(_strip_header_comments(path.read_bytes()))
    for scratch in (vtype_copy, workdir / f"{cls.key}.rou.alt.xml"):
        scratch.unlink(missing_ok=True)
    return routes


def _strip_header_comments(data: bytes) -> bytes:
    """Drop the comments between the XML declaration and the root element (randomTrips and
    duarouter write their run time and absolute paths there)."""
    head_end = data.find(b"?>") + 2 if data.startswith(b"<?xml") else 0
    head, rest = data[:head_end], data[head_end:]
    while (m := _LEADING_COMMENT.match(rest)) is not None:
        rest = rest[m.end():]
    return head + rest


def _count_departures(route_file: Path) -> int:
    text = route_file.read_bytes()
    return text.count(b"<person ") + text.count(b"<vehicle ") + text.count(b"<trip ")


def build_demand(scenario: Scenario, net_file: Path, *, seed: int, workdir: Path,
                 end_s: float | None = None) -> SumoInputs:
    """Write vTypes and seeded routes for `scenario` on `net_file` into `workdir`.

    Departures span [0, end_s] (default: scenario.duration_s). Per-class randomTrips seeds are
    drawn from np.random.default_rng(seed); the classes are routed in parallel processes. Warns
    (DemandWarning) and skips a class without capable edges or routable trips. Raises DemandError
    if randomTrips.py / duarouter fails.
    """
    from concurrent.futures import ThreadPoolExecutor

    net_file, workdir = Path(net_file).resolve(), Path(workdir).resolve()
    workdir.mkdir(parents=True, exist_ok=True)
    demand = scenario.demand
    end_s = float(scenario.duration_s if end_s is None else end_s)
    vtypes = write_vtypes(demand, workdir / "vtypes.add.xml")
    capable = _capable_edge_counts(net_file)
    class_seeds = np.random.default_rng(seed).integers(0, 2**31 - 1, size=3)
    jobs = []
    for cls, cls_seed in zip(_classes(demand), class_seeds):
        if cls.rate_per_hour <= 0:
            continue
        if capable[cls.permission] == 0:
            warnings.warn(f"{net_file.name}: no edges allow {cls.permission}; generating no "
                          f"{cls.key} demand", DemandWarning, stacklevel=2)
            continue
        jobs.append((cls, int(cls_seed)))
    with ThreadPoolExecutor(max_workers=max(1, len(jobs))) as pool:  # each call is a subprocess
        paths = list(pool.map(lambda job: _random_trips(
            net_file, vtypes, job[0], seed=job[1], end_s=end_s,
            min_distance_m=demand.min_trip_distance_m, random_depart=demand.random_depart,
            workdir=workdir), jobs))
    routes = []
    for (cls, _), path in zip(jobs, paths):
        if path is None or _count_departures(path) == 0:
            warnings.warn(f"{net_file.name}: no routable {cls.key} trips; generating no {cls.key}"
                          " demand", DemandWarning, stacklevel=2)
            continue
        routes.append(path)
    motion = scenario.vru_motion if scenario.vru_motion.enabled else None
    return SumoInputs(net_file=net_file, route_files=tuple(routes), additional_files=(vtypes,),
                      sumo_args=sumo_args(scenario, seed=seed), vru_motion=motion)


@dataclasses.dataclass(frozen=True)
class ProbeRow:
    """Actors alive at one probe time (seconds) of a short SUMO run."""

    t_s: float
    pedestrians: int
    bicycles: int
    vehicles: int


def probe_counts(inputs: SumoInputs, *, duration_s: float, every_s: float = 10.0) -> list[ProbeRow]:
    """Run SUMO (libsumo, this process's one simulation) for `duration_s` seconds and count the
    pedestrians, bicycles and other vehicles alive every `every_s` seconds."""
    import libsumo
    from tqdm import tqdm

    libsumo.start(inputs.command())
    rows = []
    try:
        steps = int(round(duration_s / DT_S))
        every = max(1, int(round(every_s / DT_S)))
        for k in tqdm(range(1, steps + 1), desc="probe", unit="step", leave=False):
            libsumo.simulationStep()
            if k % every == 0:
                vehicles = libsumo.vehicle.getIDList()
                bikes = sum(libsumo.vehicle.getVehicleClass(v) == "bicycle" for v in vehicles)
                rows.append(ProbeRow(libsumo.simulation.getTime(),
                                     len(libsumo.person.getIDList()), bikes, len(vehicles) - bikes))
    finally:
        libsumo.close()
    return rows


def main(argv: list[str] | None = None) -> int:
    """`python -m sim.demand`: build a scenario's network and demand, optionally probe it."""
    import argparse

    from sim.scenario.netbuild import NetBuildError, build_network, summarize_net
    from sim.scenario.spec import DEFAULT_SCENARIO, die_on_scenario_error, load_scenario

    parser = argparse.ArgumentParser(prog="python -m sim.demand", description=(
        "Build the network and seeded demand of a scenario and print what was made; with "
        "--probe-s, run SUMO that long and print the actors alive every 10 s."))
    parser.add_argument("scenario", nargs="?", default=DEFAULT_SCENARIO,
                        help=f"built-in name or .toml path (default: {DEFAULT_SCENARIO})")
    parser.add_argument("--net", type=Path, help="use this .net.xml(.gz) with the default demand scaled to its size")
    parser.add_argument("--seed", type=int, default=0, help="demand and SUMO seed (default 0)")
    parser.add_argument("--workdir", type=Path, default=Path("out/demand"),
                        help="where route files go (default out/demand/<scenario>)")
    parser.add_argument("--cache-dir", type=Path, default=Path(".cache/nets"),
                        help="network cache (default .cache/nets)")
    parser.add_argument("--probe-s", type=float, default=0.0,
                        help="simulate this many seconds and print counts (default: no run)")
    args = parser.parse_args(argv)
    with die_on_scenario_error(NetBuildError, DemandError):
        if args.net:
            from sim.scenario.net_demand import scenario_for_user_net

            check_net_file(args.net)
            scenario = scenario_for_user_net(args.net)
        else:
            scenario = load_scenario(args.scenario)
        net = build_network(scenario, cache_dir=args.cache_dir)
        print(f"{scenario.name}: {net}\n  {summarize_net(net).line()}")
        inputs = build_demand(scenario, net, seed=args.seed, workdir=args.workdir / scenario.name)
        for path in inputs.route_files:
            print(f"  {path}: {_count_departures(path)} departures")
        if args.probe_s > 0:
            rows = probe_counts(inputs, duration_s=args.probe_s)
            for r in rows:
                print(f"  t={r.t_s:6.1f} s  pedestrians={r.pedestrians:4d}  "
                      f"bicycles={r.bicycles:4d}  vehicles={r.vehicles:4d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
