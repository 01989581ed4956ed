"""Build the static HD map (`sim.hdmap.HDMap`) from any SUMO network with sumolib.

Layers: road (surface of every non-internal lane that allows vehicles or is shared), bike_lane
(bicycle-only lanes), sidewalk (pedestrian-only lanes), crosswalk (crossing edges, with their signal),
walkingarea, junction (node shapes). Centrelines: every lane (normal and internal) that allows
vehicles or bicycles, in travel direction. Stop lines: the end of each TLS-controlled lane and the
start of each signalised crosswalk, with the (tls_id, link_index) that governs it.

Real-world nets (OSM imports) hold connections with `linkIndex=-1` (skipped: reading `state[-1]`
would silently take the wrong signal), lanes without sidewalks, internal junctions and degenerate
shapes; all are handled. Lanes of other classes (rail, ships) are ignored.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import shapely

from sim.hdmap import Centerlines, HDMap, PolygonLayer, StopLines

__all__ = ["MapError", "load_hdmap"]

_VEHICLE_CLASSES = ("passenger", "bus", "truck", "delivery", "taxi", "motorcycle", "evehicle")


class MapError(RuntimeError):
    """The network file cannot be read or holds no usable geometry."""


def load_hdmap(net_file: str | Path) -> HDMap:
    """Read `net_file` (.net.xml, optionally gzipped) into an HDMap.

    Raises MapError (naming the file) when the file is empty, truncated or not XML, when sumolib
    cannot parse it, or when it contains no lanes.
    """
    import sumolib  # local: keeps sim.hdmap users free of SUMO

    from sim.scenario.netbuild import NetBuildError, check_net_file

    net_file = Path(net_file)
    if not net_file.is_file():
        raise MapError(f"{net_file}: network file not found")
    try:
        check_net_file(net_file)  # empty / truncated / non-XML: one line naming the file
    except NetBuildError as e:
        raise MapError(str(e)) from None
    try:
        net = sumolib.net.readNet(str(net_file), withInternal=True,
                                  withPedestrianConnections=True, withLatestPrograms=True)
    except Exception as e:  # sumolib raises assorted parser errors
        raise MapError(f"{net_file}: cannot read SUMO network ({type(e).__name__}: {e})") from None
    polys = {name: ([], [], [], []) for name in
             ("road", "junction", "walkingarea", "sidewalk", "crosswalk", "bike_lane")}
    lines: tuple[list, list, list, list] = ([], [], [], [])
    crossing_signal = _crossing_signals(net)
    for edge in net.getEdges(withInternal=True):
        _add_edge(edge, polys, lines, crossing_signal)
    for node in net.getNodes():
        shape = _ring(node.getShape())
        if node.getType() != "internal" and shape is not None:
            _append(polys["junction"], node.getID(), shape)
    if not lines[0] and not any(p[0] for p in polys.values()):
        raise MapError(f"{net_file}: network holds no lanes")
    layers = {name: PolygonLayer.from_list(ids, ps, tls, li)
              for name, (ids, ps, tls, li) in polys.items()}
    centerlines = Centerlines.from_list(lines[0], lines[1], lines[2], lines[3])
    return HDMap(layers, centerlines, _stop_lines(net), name=net_file.name)


def _append(layer: tuple, element_id: str, poly: np.ndarray, tls: str = "", link: int = -1) -> None:
    layer[0].append(element_id)
    layer[1].append(poly)
    layer[2].append(tls)
    layer[3].append(link)


def _ring(shape) -> np.ndarray | None:
    """(K, 2) open ring from a SUMO shape, or None when degenerate (< 3 distinct points)."""
    pts = np.asarray([p[:2] for p in shape], dtype=np.float64).reshape(-1, 2)
    if len(pts) >= 2 and np.allclose(pts[0], pts[-1]):
        pts = pts[:-1]
    if len(pts) < 3 or len(np.unique(pts.round(3), axis=0)) < 3:
        return None
    return pts


def _lane_polygon(shape, width_m: float) -> np.ndarray | None:
    """Lane surface: the centreline buffered by width/2 with flat caps, as an open ring."""
    pts = np.asarray([p[:2] for p in shape], dtype=np.float64)
    if len(pts) < 2 or width_m <= 0:
        return None
    surface = shapely.LineString(pts).buffer(width_m / 2.0, cap_style="flat", join_style="mitre",
                                             mitre_limit=3.0)
    if surface.is_empty:
        return None
    if surface.geom_type == "MultiPolygon":
        surface = max(surface.geoms, key=lambda g: g.area)
    return _ring(surface.exterior.coords)


def _classify_lane(lane) -> str | None:
    """'sidewalk', 'bike_lane', 'road' or None (a lane no road user of ours can use)."""
    ped, bike = lane.allows("pedestrian"), lane.allows("bicycle")
    veh = any(lane.allows(c) for c in _VEHICLE_CLASSES)
    if veh:
        return "road"
    if bike:
        return "bike_lane"
    if ped:
        return "sidewalk"
    return None


def _add_edge(edge, polys: dict, lines: tuple, crossing_signal: dict) -> None:
    function = edge.getFunction()
    for lane in edge.getLanes():
        shape = lane.getShape()
        if function == "walkingarea":
            ring = _ring(shape)
            if ring is not None:
                _append(polys["walkingarea"], lane.getID(), ring)
            continue
        if function == "crossing":
            poly = _lane_polygon(shape, lane.getWidth())
            if poly is not None:
                tls, link = crossing_signal.get(edge.getID(), ("", -1))
                _append(polys["crosswalk"], edge.getID(), poly, tls, link)
            continue
        kind = _classify_lane(lane)
        if kind is None:
            continue
        if function == "":
            poly = _lane_polygon(shape, lane.getWidth())
            if poly is not None:
                _append(polys[kind], lane.getID(), poly)
        if kind in ("road", "bike_lane") and len(shape) >= 2:
            lines[0].append(lane.getID())
            lines[1].append(np.asarray([p[:2] for p in shape], dtype=np.float64))
            lines[2].append(kind == "road")
            lines[3].append(bool(lane.allows("bicycle")))


def _tls_links(net):
    """Yield (tls_id, link_index, in_lane, out_lane, direction) for every valid controlled link."""
    for tls in net.getTrafficLights():
        for conn in tls.getConnections():
            in_lane, out_lane, link_index = conn[0], conn[1], int(conn[2])
            if link_index < 0:  # OSM oddity: tl set but no index; state[-1] would be wrong
                continue
            yield tls.getID(), link_index, in_lane, out_lane


def _crossing_signals(net) -> dict[str, tuple[str, int]]:
    """{crossing edge id: (tls_id, link_index)} from walkingarea -> crossing connections."""
    out: dict[str, tuple[str, int]] = {}
    for tls_id, link_index, in_lane, out_lane in _tls_links(net):
        if out_lane.getEdge().getFunction() == "crossing" and out_lane.getEdge().getID() not in out:
            out[out_lane.getEdge().getID()] = (tls_id, link_index)
    return out


def _across(point: np.ndarray, direction: np.ndarray, width_m: float) -> np.ndarray:
    """(2, 2) segment of length width_m through `point`, perpendicular to `direction`."""
    d = direction / max(float(np.linalg.norm(direction)), 1e-9)
    normal = np.array([-d[1], d[0]])
    return np.stack([point - normal * width_m / 2, point + normal * width_m / 2])


def _stop_lines(net) -> StopLines:
    """One stop line per controlled lane (its lowest link index) and per signalised crossing."""
    chosen: dict[tuple[str, str], tuple] = {}
    for tls_id, link_index, in_lane, out_lane in _tls_links(net):
        if out_lane.getEdge().getFunction() == "crossing":
            key, lane, kind = ("crosswalk", out_lane.getEdge().getID()), out_lane, "crosswalk"
        elif in_lane.getEdge().getFunction() == "walkingarea":
            continue
        else:
            key, lane, kind = ("lane", in_lane.getID()), in_lane, "lane"
        if key not in chosen or link_index < chosen[key][1]:
            chosen[key] = (tls_id, link_index, lane, kind)
    segs, tls_ids, links, kinds, elems = [], [], [], [], []
    for (kind, element), (tls_id, link_index, lane, _) in sorted(chosen.items()):
        pts = np.asarray([p[:2] for p in lane.getShape()], dtype=np.float64)
        if len(pts) < 2:
            continue
        if kind == "crosswalk":
            seg = _across(pts[0], pts[1] - pts[0], lane.getWidth())
        else:
            seg = _across(pts[-1], pts[-1] - pts[-2], lane.getWidth())
        segs.append(seg)
        tls_ids.append(tls_id)
        links.append(link_index)
        kinds.append(kind)
        elems.append(element)
    if not segs:
        return StopLines.empty()
    return StopLines.from_list(segs, tls_ids, links, kinds, elems)
