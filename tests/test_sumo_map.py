"""HDMap from SUMO networks: generated grids and nets with real-world (OSM) oddities."""

import numpy as np
import pytest

from sim.world.sumo_map import MapError, load_hdmap
from tests.sumo_fixtures import grid_net, with_osm_oddities

pytestmark = pytest.mark.sumo


@pytest.fixture(scope="module")
def net(tmp_path_factory):
    return grid_net(tmp_path_factory.mktemp("net") / "grid.net.xml")


def test_layers_present(net):
    m = load_hdmap(net)
    m.validate()
    for layer in ("road", "junction", "walkingarea", "sidewalk", "crosswalk", "bike_lane"):
        assert m.layer(layer).num > 0, layer
    assert m.centerlines.num > 0
    kinds = set(m.stop_lines.kind.tolist())
    assert kinds == {"lane", "crosswalk"}
    assert (m.stop_lines.link_index >= 0).all()


def test_crosswalks_carry_signals(net):
    cw = m_cw = load_hdmap(net).layer("crosswalk")
    assert (m_cw.link_index >= 0).all() and all(cw.tls_id)


def test_centreline_direction_follows_lane(net):
    """Vertex order is travel direction: an eastbound edge's centreline heads +x."""
    import sumolib

    sn = sumolib.net.readNet(str(net))
    m = load_hdmap(net)
    for i, lane_id in enumerate(m.centerlines.lane_ids):
        if lane_id.startswith(":"):
            continue
        line = m.centerlines.line(i)
        lane = sn.getLane(lane_id)
        f, t = lane.getEdge().getFromNode().getCoord(), lane.getEdge().getToNode().getCoord()
        travel = np.subtract(t, f)
        assert np.dot(line[-1] - line[0], travel) > 0, lane_id


def test_stop_line_at_lane_end(net):
    import sumolib

    sn = sumolib.net.readNet(str(net))
    m = load_hdmap(net)
    i = int(np.flatnonzero(m.stop_lines.kind == "lane")[0])
    lane = sn.getLane(m.stop_lines.element_id[i])
    end = np.asarray(lane.getShape()[-1])
    assert np.allclose(m.stop_lines.center_m[i], end, atol=1e-6)
    width = np.linalg.norm(m.stop_lines.xy_m[i, 1] - m.stop_lines.xy_m[i, 0])
    assert width == pytest.approx(lane.getWidth())


def test_osm_oddities(tmp_path, net):
    """linkIndex=-1 connections are skipped, long state strings do not break the map."""
    odd = with_osm_oddities(net, tmp_path / "odd.net.xml")
    assert 'linkIndex="-1"' in odd.read_text()
    normal, m = load_hdmap(net), load_hdmap(odd)
    assert (m.stop_lines.link_index >= 0).all()
    assert m.stop_lines.num <= normal.stop_lines.num


def test_lanes_without_sidewalks(tmp_path):
    m = load_hdmap(grid_net(tmp_path / "bare.net.xml", sidewalks=False))
    assert m.layer("sidewalk").num == 0 and m.layer("crosswalk").num == 0
    assert m.layer("road").num > 0 and m.stop_lines.num > 0


def test_bad_files(tmp_path):
    with pytest.raises(MapError, match="not found"):
        load_hdmap(tmp_path / "missing.net.xml")
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id='x'")
    with pytest.raises(MapError, match="bad.net.xml"):
        load_hdmap(bad)
