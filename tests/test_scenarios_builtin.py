"""The built-in interaction scenarios: each loads, its ego route takes the intended manoeuvre
(turn direction from the route's heading), crosses a crosswalk and fits a 60 s episode; the
red-running bicycles are a vType distribution in the demand."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sim.scenario.spec import DemandSpec, list_scenarios, load_scenario

INTERACTION = {  # name: (turn in degrees, left positive; signalised)
    "right_hook": (-90.0, True),
    "left_turn": (90.0, True),
    "red_runners": (0.0, True),
    "zebra": (0.0, False),
}


def test_the_interaction_scenarios_are_built_in_with_ego_edges():
    assert set(INTERACTION) <= set(list_scenarios())
    for name in INTERACTION:
        s = load_scenario(name)
        assert s.name == name and len(s.ego.edges) == 2, name
    for name in ("urban_grid", "midblock", "spider", "campus"):
        assert load_scenario(name).ego.edges == ()  # automatic route, as before
    red = load_scenario("red_runners").demand
    assert red.ped_red_violation_prob >= 0.3 and red.bike_red_violation_prob >= 0.3


def _turn_deg(xy: np.ndarray) -> float:
    d0, d1 = xy[1] - xy[0], xy[-1] - xy[-2]
    return float(np.degrees(np.angle(complex(*d1) / complex(*d0))))


@pytest.mark.sumo
@pytest.mark.parametrize("name", sorted(INTERACTION))
def test_the_ego_route_takes_the_intended_manoeuvre(name):
    import sumolib

    from sim.closed_loop.ego import route_from_edges
    from sim.scenario.netbuild import build_network

    turn, signalised = INTERACTION[name]
    s = load_scenario(name)
    net_file = build_network(s)
    route = route_from_edges(net_file, s.ego.edges)
    assert route.edges == s.ego.edges
    assert _turn_deg(route.xy_m) == pytest.approx(turn, abs=10.0)
    assert route.crossing_s_m.size >= 1  # a crosswalk on the way
    assert (route.stop_s_m.size >= 1) == signalised
    assert route.length_m < 320.0  # reachable within a 60 s episode at ~14 m/s with a red wait
    if name == "right_hook":  # a bike lane to the right of the ego's lane on its approach
        net = sumolib.net.readNet(str(net_file))
        lanes = net.getEdge(s.ego.edges[0]).getLanes()
        ego_index = int(route.lanes[0].rsplit("_", 1)[1])
        bike = [ln for ln in lanes if ln.allows("bicycle") and not ln.allows("passenger")]
        assert any(ln.getIndex() < ego_index for ln in bike)


def test_red_running_bicycles_are_a_vtype_distribution(tmp_path):
    from sim.scenario.demand import BIKE_RED_TYPE, BIKE_TYPE, write_vtypes

    root = ET.parse(write_vtypes(DemandSpec(bike_red_violation_prob=0.25,
                                            bike_red_violation_window_s=7.0),
                                 tmp_path / "a.xml")).getroot()
    dist = root.find(f"vTypeDistribution[@id='{BIKE_TYPE}']")
    assert dist is not None and dist.get("probabilities") == "0.75 0.25"
    red = root.find(f"vType[@id='{BIKE_RED_TYPE}']")
    assert red.get("jmDriveAfterRedTime") == "7" and red.get("vClass") == "bicycle"
    plain = ET.parse(write_vtypes(DemandSpec(), tmp_path / "b.xml")).getroot()
    assert plain.find(f"vType[@id='{BIKE_TYPE}']") is not None  # no violators: one vType
    assert plain.find(f"vTypeDistribution[@id='{BIKE_TYPE}']") is None
