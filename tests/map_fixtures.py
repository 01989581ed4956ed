"""Small HD maps built in code for tests (no files on disk)."""

from __future__ import annotations

from sim.hdmap import Centerlines, HDMap, PolygonLayer, StopLines


def tiny_map() -> HDMap:
    """A 100 m two-lane road along +x with a sidewalk, a signalised crosswalk at x = 48..52 and
    a stop line before it."""
    road = PolygonLayer.from_list(["e0_0"], [[(0, -4), (100, -4), (100, 4), (0, 4)]])
    walk = PolygonLayer.from_list(["e0_sw"], [[(0, 4), (100, 4), (100, 6), (0, 6)]])
    cross = PolygonLayer.from_list([":c_0"], [[(48, -4), (52, -4), (52, 4), (48, 4)]], ["J"], [3])
    lanes = Centerlines.from_list(["e0_0", "e1_0"], [[(0, -2), (100, -2)], [(100, 2), (0, 2)]])
    stops = StopLines.from_list([[(47, -4), (47, 0)]], ["J"], [0], ["lane"], ["e0_0"])
    return HDMap({"road": road, "sidewalk": walk, "crosswalk": cross}, lanes, stops, name="tiny")
