"""SumoWorld against real libsumo: frame conventions, signals, errors."""

import types

import numpy as np
import pytest

from sim.types import ActorType, World
from sim.world.sumo import SumoWorld, WorldError
from tests.sumo_fixtures import grid_net, vehicle_route, with_osm_oddities

pytestmark = pytest.mark.sumo


def _inputs(net, routes=()):
    return types.SimpleNamespace(net_file=net, route_files=tuple(routes), additional_files=(),
                                 sumo_args=("--lateral-resolution", "0.8"))


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    return grid_net(tmp_path_factory.mktemp("wnet") / "grid.net.xml")


def test_heading_and_centroid_conventions(net, tmp_path):
    """An eastbound car has heading 0 and moves +x; its centroid sits length/2 behind the bumper."""
    routes = vehicle_route(tmp_path / "r.rou.xml", "A0B0", "B0B1")
    with SumoWorld(_inputs(net, [routes]), seed=1) as w:
        ticks = [w.step() for _ in range(40)]
        last = ticks[-1].actors
        assert last.num == 1 and last.actor_type[0] == ActorType.VEHICLE
        front = np.array(w.traci.vehicle.getPosition("v0"))
    moving = [t.actors for t in ticks if t.actors.num and t.actors.speed_mps[0] > 1.0]
    a, b = moving[0], moving[-1]
    assert abs(b.heading_rad[0]) < 1e-6  # east = 0 rad (SUMO angle 90 deg)
    assert b.xy_m[0, 0] > a.xy_m[0, 0] and abs(b.xy_m[0, 1] - a.xy_m[0, 1]) < 1e-6
    assert np.allclose(last.xy_m[0], front - [last.length_m[0] / 2, 0.0], atol=1e-6)


def test_northbound_heading(net, tmp_path):
    routes = vehicle_route(tmp_path / "r.rou.xml", "A0A1", "A1B1")
    with SumoWorld(_inputs(net, [routes]), seed=1) as w:
        assert isinstance(w, World) and w.frame == -1
        for _ in range(30):
            tick = w.step()
        assert (w.frame, w.teleports, w.collisions) == (29, 0, 0)
        assert w.t_s == tick.t_s == pytest.approx(3.0)
    assert tick.actors.heading_rad[0] == pytest.approx(np.pi / 2)


def test_signals_cover_every_state_index(net, tmp_path):
    """State strings longer than the link list (OSM) yield one entry per character, none at -1."""
    odd = with_osm_oddities(net, tmp_path / "odd.net.xml", bad_link_index=False)
    assert "rrr\"" in odd.read_text()
    with SumoWorld(_inputs(odd), seed=0) as w:
        tick = w.step()
        states = {t: w.traci.trafficlight.getRedYellowGreenState(t)
                  for t in w.traci.trafficlight.getIDList()}
    sig = tick.signals
    sig.validate()
    tick.actors.validate()
    assert (sig.link_index >= 0).all()
    for tls, state in states.items():
        sel = sig.tls_id == tls
        assert "".join(sig.state[sel]) == state


def test_one_world_per_process(net):
    with SumoWorld(_inputs(net), seed=0):
        with pytest.raises(WorldError, match="already running"):
            SumoWorld(_inputs(net), seed=0)


def test_bad_net_raises(tmp_path, net):
    empty = tmp_path / "empty.net.xml"
    empty.write_text("<net></net>")
    with pytest.raises(WorldError, match="not a SUMO network"):
        SumoWorld(_inputs(empty), seed=0)
    truncated = tmp_path / "trunc.net.xml"
    truncated.write_text(net.read_text()[:5000])
    with pytest.raises(WorldError, match="trunc.net.xml"):
        SumoWorld(_inputs(truncated), seed=0)
    # a failed start leaves the process free for the next world
    with SumoWorld(_inputs(net), seed=0) as w:
        w.step()


def test_routing_failure_raises(tmp_path, net):
    routes = tmp_path / "bad.rou.xml"
    routes.write_text('<routes><trip id="x" depart="0" from="nope" to="A0B0"/></routes>')
    with pytest.raises(WorldError, match="nope"):
        with SumoWorld(_inputs(net, [routes]), seed=0) as w:
            for _ in range(5):
                w.step()
