"""Build a scenario's road network (.net.xml) with SUMO's netgenerate / netconvert, cached.

Generated networks are cached under `cache_dir` by a content hash of the network parameters and
the SUMO version, written atomically (temp file + rename) and never rebuilt while cached. A
`net_file` scenario simply returns its file. The tools come from the eclipse-sumo wheel
(`sumo.SUMO_HOME/bin`) and run as subprocess argument lists.
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib.metadata
import json
import os
import subprocess
import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path

from sim.scenario.spec import NetworkSpec, PlainSpec, Scenario

__all__ = [
    "NetBuildError",
    "NetSummary",
    "build_network",
    "check_net_file",
    "network_key",
    "summarize_net",
    "sumo_home",
    "sumo_tool",
    "sumo_version",
]

DEFAULT_CACHE_DIR = Path(".cache/nets")
_STDERR_TAIL_LINES = 8


class NetBuildError(RuntimeError):
    """A network could not be built (tool missing or failing); the message ends with the tool's
    stderr tail."""


def check_net_file(path: str | Path) -> Path:
    """Check that `path` is a readable, complete SUMO network (.net.xml, optionally gzipped):
    not empty, well-formed XML to its end, root element <net>. Streams the file (no sumolib
    objects are built). Returns the path. Raises NetBuildError naming the file."""
    import gzip
    import zlib

    path = Path(path)
    if not path.is_file():
        raise NetBuildError(f"{path}: network file not found")
    try:
        with path.open("rb") as raw:
            gz = raw.read(2) == b"\x1f\x8b"
        opener = gzip.open if gz else open
        with opener(path, "rb") as f:
            head = f.read(1)
            if not head:
                raise NetBuildError(f"{path}: empty file, expected a SUMO .net.xml")
            f.seek(0)
            root = None
            for event, elem in ET.iterparse(f, events=("start",)):
                if root is None:
                    root = elem.tag
                    if root != "net":
                        raise NetBuildError(f"{path}: root element is <{root}>, expected <net> "
                                            "(a SUMO .net.xml)")
                elem.clear()
    except ET.ParseError as e:
        (line, col) = e.position
        what = "truncated or incomplete XML" if "no element found" in str(e) or \
            "unclosed token" in str(e) else "not valid XML"
        raise NetBuildError(f"{path}: {what} ({str(e).split(':')[0]} at line {line}, column "
                            f"{col}), expected a SUMO .net.xml") from None
    except (OSError, EOFError, zlib.error) as e:
        raise NetBuildError(f"{path}: cannot read ({type(e).__name__}: {e})") from None
    return path


def sumo_home() -> Path:
    """SUMO_HOME of the eclipse-sumo wheel in this environment."""
    import sumo

    return Path(sumo.SUMO_HOME)


def sumo_tool(name: str) -> Path:
    """Path of a SUMO binary (netgenerate, netconvert, duarouter, sumo); raises NetBuildError."""
    path = sumo_home() / "bin" / name
    if not path.is_file():
        raise NetBuildError(f"SUMO tool {name!r} not found at {path} (is eclipse-sumo installed?)")
    return path


def sumo_version() -> str:
    """The installed eclipse-sumo version, e.g. '1.28.0'."""
    return importlib.metadata.version("eclipse-sumo")


def network_key(spec: NetworkSpec) -> str:
    """16-hex content hash of the network parameters and the SUMO version (the cache key)."""
    payload = json.dumps({"network": dataclasses.asdict(spec), "sumo": sumo_version()},
                         sort_keys=True, default=str)
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _run_tool(args: list[str], what: str) -> None:
    """Run one SUMO tool; raise NetBuildError with its stderr tail when it fails."""
    try:
        proc = subprocess.run(args, capture_output=True, text=True, check=False)
    except OSError as e:
        raise NetBuildError(f"{what}: cannot run {args[0]}: {e}") from None
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout).strip().splitlines()[-_STDERR_TAIL_LINES:])
        raise NetBuildError(f"{what} failed (exit {proc.returncode}):\n{tail}")


def _realism_args(spec: NetworkSpec) -> list[str]:
    """Options shared by netgenerate and netconvert: lanes, VRU infrastructure, TLS, geometry."""
    args = ["--default.lanenumber", str(spec.lanes), "--default.lanewidth", f"{spec.lane_width_m}",
            "--default.speed", f"{spec.speed_mps}",
            "--junctions.corner-detail", str(spec.corner_detail)]
    if spec.sidewalks:  # guess on every edge, whatever its speed
        args += ["--sidewalks.guess", "--sidewalks.guess.min-speed", "0",
                 "--sidewalks.guess.max-speed", "1000",
                 "--default.sidewalk-width", f"{spec.sidewalk_width_m}", "--walkingareas"]
    if spec.crossings:
        args += ["--crossings.guess", "--default.crossing-width", f"{spec.crossing_width_m}"]
    if spec.bike_lanes:
        args += ["--bikelanes.guess", "--bikelanes.guess.min-speed", "0",
                 "--bikelanes.guess.max-speed", "1000",
                 "--default.bikelane-width", f"{spec.bike_lane_width_m}"]
    if spec.traffic_lights == "all":
        args += ["--default.junctions.type", "traffic_light"]
    elif spec.traffic_lights == "guess":
        args += ["--tls.guess"]
    args += ["--tls.default-type", spec.tls_type, "--tls.layout", spec.tls_layout]
    if spec.tls_ignore_internal_jam:  # avoids TLS deadlocks of left-turning bicycles
        args += ["--tls.ignore-internal-junction-jam"]
    if spec.tls_cycle_s:
        args += ["--tls.cycle.time", str(spec.tls_cycle_s)]
    if not spec.turnarounds:
        args += ["--no-turnarounds"]
    return args + list(spec.extra_args)


def _generator_args(spec: NetworkSpec) -> list[str]:
    """netgenerate's topology options for grid / spider / rand."""
    if spec.generator == "grid":
        g = spec.grid
        return ["--grid", "--grid.number", str(g.number), "--grid.length", f"{g.length_m}",
                "--grid.attach-length", f"{g.attach_length_m}"]
    if spec.generator == "spider":
        s = spec.spider
        args = ["--spider", "--spider.arm-number", str(s.arms), "--spider.circle-number",
                str(s.circles), "--spider.space-radius", f"{s.radius_m}",
                "--spider.attach-length", f"{s.attach_length_m}"]
        return args + (["--spider.omit-center"] if s.omit_center else [])
    r = spec.rand
    return ["--rand", "--rand.iterations", str(r.iterations), "--rand.min-distance",
            f"{r.min_distance_m}", "--rand.max-distance", f"{r.max_distance_m}",
            "--seed", str(r.seed)]


def _write_xml(root: ET.Element, path: Path) -> Path:
    ET.indent(root)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return path


def write_plain_xml(plain: PlainSpec, folder: Path) -> list[str]:
    """Write plain-XML nodes/edges/connections (with crossings) into `folder`; return the
    netconvert input options (-n, -e, -x)."""
    nodes = ET.Element("nodes")
    for n in plain.nodes:
        attrs = {"id": n.id, "x": f"{n.x_m}", "y": f"{n.y_m}"}
        ET.SubElement(nodes, "node", attrs | ({"type": n.type} if n.type else {}))
    edges = ET.Element("edges")
    for e in plain.edges:
        attrs = {"id": e.id, "from": e.from_node, "to": e.to_node}
        attrs |= {"numLanes": str(e.lanes)} if e.lanes else {}
        ET.SubElement(edges, "edge", attrs | ({"speed": f"{e.speed_mps}"} if e.speed_mps else {}))
    cons = ET.Element("connections")
    for c in plain.connections:
        ET.SubElement(cons, "connection", {"from": c.from_edge, "to": c.to_edge,
                                           "fromLane": str(c.from_lane), "toLane": str(c.to_lane)})
    for c in plain.crossings:
        ET.SubElement(cons, "crossing", {"node": c.node, "edges": " ".join(c.edges),
                                         "priority": str(c.priority).lower(),
                                         "width": f"{c.width_m}"})
    return ["-n", str(_write_xml(nodes, folder / "plain.nod.xml")),
            "-e", str(_write_xml(edges, folder / "plain.edg.xml")),
            "-x", str(_write_xml(cons, folder / "plain.con.xml"))]


def _tool_args(spec: NetworkSpec, folder: Path, out: Path) -> tuple[list[str], str]:
    """The full command line and the tool name for a generated network."""
    common = _realism_args(spec) + ["--output-file", str(out), "--no-warnings"]
    if spec.generator == "netconvert":
        inputs = write_plain_xml(spec.plain, folder)
        return [str(sumo_tool("netconvert")), *inputs, *common], "netconvert"
    turn = ["--turn-lanes", str(spec.left_turn_lanes)] if spec.left_turn_lanes else []
    return [str(sumo_tool("netgenerate")), *_generator_args(spec), *turn, *common], "netgenerate"


def build_network(scenario: Scenario, cache_dir: Path = DEFAULT_CACHE_DIR) -> Path:
    """Path of the scenario's .net.xml, building (and caching) a generated network if needed.

    A cached net for the same parameters and SUMO version is returned without running any tool.
    Raises NetBuildError if a `net_file` is missing or netgenerate/netconvert fails.
    """
    spec = scenario.network
    if spec.net_file is not None:
        if not spec.net_file.is_file():
            raise NetBuildError(f"network.net_file: file not found: {spec.net_file}")
        return check_net_file(spec.net_file)
    cache_dir = Path(cache_dir)
    target = cache_dir / f"{spec.generator}-{network_key(spec)}.net.xml"
    if target.is_file():
        return target
    cache_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=cache_dir, prefix=".build-") as tmp:
        tmp_out = Path(tmp) / target.name
        args, tool = _tool_args(spec, Path(tmp), tmp_out)
        _run_tool(args, f"{tool} for scenario {scenario.name!r}")
        if not tmp_out.is_file():
            raise NetBuildError(f"{tool} for scenario {scenario.name!r} wrote no network")
        os.replace(tmp_out, target)
    return target


@dataclasses.dataclass(frozen=True)
class NetSummary:
    """Counts and extent of a network (for reports and tests). Lengths in metres."""

    edges: int
    lanes: int
    junctions: int
    traffic_lights: int
    sidewalk_lanes: int
    bike_lanes: int
    crossings: int
    signalised_crossings: int
    walkingareas: int
    size_m: tuple[float, float]
    road_length_m: float

    def line(self) -> str:
        """One human-readable line."""
        return (f"{self.size_m[0]:.0f} x {self.size_m[1]:.0f} m, {self.edges} edges, "
                f"{self.lanes} lanes ({self.sidewalk_lanes} sidewalk, {self.bike_lanes} bike), "
                f"{self.junctions} junctions, {self.traffic_lights} TLS, "
                f"{self.crossings} crossings ({self.signalised_crossings} signalised), "
                f"{self.road_length_m:.0f} m of road")


def summarize_net(net_file: Path) -> NetSummary:
    """Read a .net.xml with sumolib and count its elements. Raises NetBuildError if unreadable."""
    import sumolib

    check_net_file(net_file)
    try:
        net = sumolib.net.readNet(str(net_file), withInternal=True,
                                  withPedestrianConnections=True)
    except Exception as e:  # sumolib raises many kinds (SAX, KeyError, ...)
        raise NetBuildError(f"{net_file}: cannot read network: {e}") from None
    normal = [e for e in net.getEdges(withInternal=False) if not e.getFunction()]
    lanes = [lane for e in normal for lane in e.getLanes()]
    special = net.getEdges(withInternal=True)
    crossings = [e for e in special if e.getFunction() == "crossing"]
    (xmin, ymin), (xmax, ymax) = net.getBBoxXY()
    return NetSummary(
        edges=len(normal), lanes=len(lanes), junctions=len(net.getNodes()),
        traffic_lights=len(net.getTrafficLights()),
        sidewalk_lanes=sum(lane.getPermissions() == {"pedestrian"} for lane in lanes),
        bike_lanes=sum(lane.getPermissions() == {"bicycle"} for lane in lanes),
        crossings=len(crossings), signalised_crossings=len(_signalised(net, special)),
        walkingareas=sum(e.getFunction() == "walkingarea" for e in special),
        size_m=(float(xmax - xmin), float(ymax - ymin)),
        road_length_m=float(sum(e.getLength() for e in normal)))


def _signalised(net, edges) -> set[str]:
    """Ids of crossings entered through a TLS-controlled walkingarea connection."""
    out = set()
    for e in edges:
        if e.getFunction() != "walkingarea":
            continue
        for lane in e.getLanes():
            for conn in lane.getOutgoing():
                to = conn.getToLane().getEdge()
                # OSM nets hold tl-connections with linkIndex -1: those are not signals
                if to.getFunction() == "crossing" and conn.getTLSID() \
                        and conn.getTLLinkIndex() >= 0:
                    out.add(to.getID())
    return out
