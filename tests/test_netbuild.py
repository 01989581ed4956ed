"""Network building (netgenerate / netconvert, cache) and seeded demand (randomTrips, libsumo)."""

import dataclasses
import re
import subprocess
import warnings

import pytest

from sim.scenario import netbuild
from sim.scenario.demand import (
    DemandWarning,
    build_demand,
    sumo_args,
)
from tests.determinism import check_demand_deterministic
from sim.scenario.netbuild import NetBuildError, build_network, network_key, summarize_net
from sim.scenario.spec import (
    CrossingSpec,
    DemandSpec,
    EdgeSpec,
    GridSpec,
    NetworkSpec,
    NodeSpec,
    PlainSpec,
    Scenario,
    ScenarioError,
    load_scenario,
    scenario_for_net,
)

pytestmark = pytest.mark.sumo

SMALL_GRID = NetworkSpec(generator="grid", grid=GridSpec(number=2, length_m=100.0,
                                                         attach_length_m=40.0))
SMALL = Scenario(name="small", duration_s=120.0, network=SMALL_GRID,
                 demand=DemandSpec(pedestrians_per_hour=1800, bicycles_per_hour=1200,
                                   vehicles_per_hour=600))


def test_grid_net_has_vru_infrastructure_and_tls(tmp_path):
    net = build_network(SMALL, cache_dir=tmp_path)
    summary = summarize_net(net)
    assert summary.junctions >= 4 and summary.traffic_lights == 4
    assert summary.sidewalk_lanes == summary.edges  # one sidewalk per edge
    assert summary.bike_lanes == summary.edges
    assert summary.crossings >= 8 and summary.signalised_crossings == summary.crossings
    assert summary.walkingareas > 0


def test_cache_hit_runs_no_tool(tmp_path, monkeypatch):
    first = build_network(SMALL, cache_dir=tmp_path)
    mtime = first.stat().st_mtime_ns

    def fail(*args, **kwargs):
        raise AssertionError("tool rerun despite cache")

    monkeypatch.setattr(netbuild, "_run_tool", fail)
    second = build_network(SMALL, cache_dir=tmp_path)
    assert second == first and second.stat().st_mtime_ns == mtime
    assert [p.name for p in tmp_path.iterdir()] == [first.name]  # no temp files left


def test_cache_key_depends_on_parameters():
    other = dataclasses.replace(SMALL_GRID, lanes=3)
    assert network_key(other) != network_key(SMALL_GRID)
    assert network_key(dataclasses.replace(SMALL_GRID)) == network_key(SMALL_GRID)


def test_tool_failure_reports_stderr_tail(tmp_path):
    bad = dataclasses.replace(SMALL, network=dataclasses.replace(
        SMALL_GRID, extra_args=("--tls.guess.threshold", "forty")))
    with pytest.raises(NetBuildError, match="(?s)netgenerate .* failed.*forty"):
        build_network(bad, cache_dir=tmp_path)
    assert not list(tmp_path.glob("*.net.xml"))


def _help_options(tool: str) -> dict[str, tuple[str, str]]:
    """{'--name': (section, value type)} from `tool --help` of the installed SUMO."""
    out = subprocess.run([str(netbuild.sumo_tool(tool)), "--help"], capture_output=True,
                         text=True, check=True).stdout
    options, section = {}, ""
    for line in out.splitlines():
        if line.endswith(" Options:") and not line.startswith(" "):
            section = line.removesuffix(" Options:")
        elif m := re.match(r"^  (?:-\S, )?(--\S+)(?: ([A-Z]+))?", line):
            options[m.group(1)] = (section, m.group(2) or "BOOL")
    return options


@pytest.mark.parametrize("tool", ["netgenerate", "netconvert", "sumo"])
def test_extra_args_allow_list_matches_the_installed_tools(tool):
    """Every allowed option exists in the tool, takes no FILE and is in no section that writes
    or reads files; its value-or-flag kind is the tool's."""
    from sim.scenario.extra_args import NETCONVERT_OPTIONS, NETGENERATE_OPTIONS, SUMO_OPTIONS

    allowed = {"netgenerate": NETGENERATE_OPTIONS, "netconvert": NETCONVERT_OPTIONS,
               "sumo": SUMO_OPTIONS}[tool]
    help_options = _help_options(tool)
    assert "--fcd-output" in help_options or tool != "sumo"  # the parse found the sections
    for name, takes_value in allowed.items():
        section, kind = help_options[name]
        assert kind != "FILE" and section not in ("Output", "Input", "Configuration"), name
        assert takes_value == (kind != "BOOL"), name
        assert "output" not in name and "save" not in name and "file" not in name, name
    writers = [n for n, (sec, kind) in help_options.items() if sec == "Output" or kind == "FILE"]
    assert writers and not set(writers) & set(allowed)


def test_output_options_never_reach_the_tools(tmp_path):
    """A scenario cannot make netgenerate or SUMO write outside the harness's own folders:
    the output options are refused when the spec is built, before any tool runs."""
    evil = tmp_path / "evil"
    with pytest.raises(ScenarioError, match=r"extra_args\[0\]: '--plain-output-prefix'"):
        dataclasses.replace(SMALL_GRID, extra_args=("--plain-output-prefix", str(evil)))
    with pytest.raises(ScenarioError, match=r"extra_args\[0\]: '--fcd-output'"):
        dataclasses.replace(SMALL.sumo, extra_args=("--fcd-output", str(evil)))
    assert not list(tmp_path.iterdir())


def test_plain_netconvert_midblock_crossing(tmp_path):
    plain = PlainSpec(
        nodes=(NodeSpec("W", -100, 0, "priority"), NodeSpec("M", 0, 0, "priority"),
               NodeSpec("E", 100, 0, "priority")),
        edges=(EdgeSpec("WM", "W", "M"), EdgeSpec("MW", "M", "W"),
               EdgeSpec("ME", "M", "E"), EdgeSpec("EM", "E", "M")),
        crossings=(CrossingSpec("M", ("ME", "EM"), priority=True),))
    s = Scenario(name="zebra", network=NetworkSpec(generator="netconvert", plain=plain,
                                                    traffic_lights="none"))
    summary = summarize_net(build_network(s, cache_dir=tmp_path))
    assert summary.crossings == 1 and summary.signalised_crossings == 0
    assert summary.traffic_lights == 0 and summary.sidewalk_lanes == 4


def test_builtin_midblock_builds(tmp_path):
    summary = summarize_net(build_network(load_scenario("midblock"), cache_dir=tmp_path))
    assert summary.traffic_lights == 2
    assert summary.crossings > summary.signalised_crossings > 0  # zebra + signalised ones


def test_net_file_scenario_returns_its_path(tmp_path):
    net = build_network(SMALL, cache_dir=tmp_path / "a")
    assert build_network(scenario_for_net(net), cache_dir=tmp_path / "b") == net
    assert not (tmp_path / "b").exists()


def test_sumo_args_carry_the_realism_options():
    args = sumo_args(SMALL, seed=7)
    pairs = dict(zip(args[::2], args[1::2]))
    assert pairs["--step-length"] == "0.1" and pairs["--lateral-resolution"] == "0.8"
    assert pairs["--collision.check-junctions"] == "true" and pairs["--seed"] == "7"
    assert pairs["--pedestrian.model"] == "striping"


@pytest.mark.slow
def test_demand_deterministic_per_seed(tmp_path):
    net = build_network(SMALL, cache_dir=tmp_path / "nets")
    first = check_demand_deterministic(SMALL, net, seed=3, workdir=tmp_path / "s3")
    other = build_demand(SMALL, net, seed=4, workdir=tmp_path / "s4")
    assert [p.name for p in first.route_files] == ["ped.rou.xml", "bike.rou.xml", "veh.rou.xml"]
    assert first.route_files[0].read_bytes() != other.route_files[0].read_bytes()


@pytest.mark.slow
def test_routes_run_in_libsumo(tmp_path):
    libsumo = pytest.importorskip("libsumo")
    net = build_network(SMALL, cache_dir=tmp_path / "nets")
    inputs = build_demand(SMALL, net, seed=1, workdir=tmp_path / "demand")
    libsumo.start(inputs.command() + ["--no-warnings", "true"])
    try:
        peak = {"ped": 0, "bike": 0}
        for step in range(600):  # 60 s
            libsumo.simulationStep()
            if step % 50 == 49:
                vehicles = libsumo.vehicle.getIDList()
                peak["ped"] = max(peak["ped"], len(libsumo.person.getIDList()))
                peak["bike"] = max(peak["bike"], sum(
                    libsumo.vehicle.getVehicleClass(v) == "bicycle" for v in vehicles))
        assert "ped_red" in libsumo.vehicletype.getIDList()
        assert libsumo.simulation.getTime() == pytest.approx(60.0)
    finally:
        libsumo.close()
    assert peak["ped"] >= 10 and peak["bike"] >= 5


def _write_car_only_net(folder):
    """A three-node road that allows only passenger cars (like OSM ways without sidewalks)."""
    (folder / "n.nod.xml").write_text(
        '<nodes><node id="A" x="0" y="0"/><node id="B" x="200" y="0"/>'
        '<node id="C" x="400" y="0"/></nodes>')
    edges = "".join(f'<edge id="{a}{b}" from="{a}" to="{b}" numLanes="1" allow="passenger"/>'
                    for a, b in ("AB", "BA", "BC", "CB"))
    (folder / "e.edg.xml").write_text(f"<edges>{edges}</edges>")
    net = folder / "cars.net.xml"
    subprocess.run([str(netbuild.sumo_tool("netconvert")), "-n", str(folder / "n.nod.xml"),
                    "-e", str(folder / "e.edg.xml"), "-o", str(net)], check=True,
                   capture_output=True)
    return net


def test_net_without_pedestrian_edges_warns(tmp_path):
    net = _write_car_only_net(tmp_path)
    s = dataclasses.replace(scenario_for_net(net), duration_s=60.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        inputs = build_demand(s, net, seed=0, workdir=tmp_path / "demand")
    messages = [str(w.message) for w in caught if issubclass(w.category, DemandWarning)]
    assert any("no edges allow pedestrian" in m for m in messages)
    assert any("no edges allow bicycle" in m for m in messages)
    assert [p.name for p in inputs.route_files] == ["veh.rou.xml"]
