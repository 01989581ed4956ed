"""The ego vehicle's route: chosen automatically from a SUMO network, as a polyline with arc length.

`pick_ego_route(net_file)` looks at every (source, sink) pair of passenger dead-end edges, takes
SUMO's shortest path between them and keeps the route that, never driving a junction twice where possible, passes the most signalised junctions
with pedestrian crossings on the ego's way (then the most crossings, then the longest; ties broken
by the edge ids), preferring routes with fewer lane changes at equal junction counts, so the
choice is deterministic. The route follows one lane sequence linked by
connections (lane changes only where the route forces them), so `EgoRoute.xy_m` is the path SUMO drives, internal
junction lanes included, on routes without lane changes. Where the route changes lanes SUMO's
lane-change model decides where the ego changes, and the ego can be up to a lane or more off the
polyline for a while (urban_grid: 4.7 m; `EgoState.route_offset_m`, run metric
`ego_route_offset_max_m`). Signal stop points hold the (tls_id, link_index) of every connection
the ego uses at a signalised junction, located at the end of the approach lane.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sim.geometry import project_to_segments

__all__ = ["EgoRoute", "RouteError", "pick_ego_route", "route_from_edges"]

EGO_VCLASS = "passenger"
_MAX_ENDPOINTS = 40  # sources and sinks considered each (sorted by id): bounds the search on big nets


class RouteError(RuntimeError):
    """No drivable ego route exists in the network (or the given edges are not connected)."""


@dataclasses.dataclass(frozen=True)
class EgoRoute:
    """The ego's path.

    edges: SUMO edge ids in order. lanes: (E,) lane ids driven on those edges (lane index = the
    ego's fixed lane). xy_m: (P, 2) float64 polyline, world frame, travel order (internal lanes
    included). s_m: (P,) float64 cumulative arc length (s_m[0] = 0). speed_limit_mps: (P-1,)
    float64 speed limit of each segment. stop_s_m: (S,) float64 arc length of each signal stop
    line; stop_tls_id: (S,) str; stop_link_index: (S,) int32. crossing_s_m: (C,) float64 arc
    length where the route crosses a pedestrian crossing. signalised_junctions: count.
    lane_changes: lane changes SUMO must make (the polyline follows the lane changed into).
    """

    edges: tuple
    lanes: tuple
    xy_m: np.ndarray
    s_m: np.ndarray
    speed_limit_mps: np.ndarray
    stop_s_m: np.ndarray
    stop_tls_id: np.ndarray
    stop_link_index: np.ndarray
    crossing_s_m: np.ndarray
    signalised_junctions: int = 0
    lane_changes: int = 0

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    @property
    def depart_lane(self) -> int:
        """Lane index of the ego on its first edge."""
        return int(str(self.lanes[0]).rsplit("_", 1)[1])

    def point_at(self, s_m) -> np.ndarray:
        """(..., 2) positions at arc lengths s_m (clamped to the route)."""
        s = np.clip(np.asarray(s_m, dtype=np.float64), 0.0, self.length_m)
        return np.stack([np.interp(s, self.s_m, self.xy_m[:, 0]),
                         np.interp(s, self.s_m, self.xy_m[:, 1])], axis=-1)

    def speed_limit_at(self, s_m: float) -> float:
        """Speed limit (m/s) of the segment holding arc length s_m."""
        i = int(np.clip(np.searchsorted(self.s_m, s_m, side="right") - 1, 0,
                        len(self.speed_limit_mps) - 1))
        return float(self.speed_limit_mps[i])

    def project(self, xy_m, s_min_m: float = -np.inf,
                s_max_m: float = np.inf) -> tuple[np.ndarray, np.ndarray]:
        """Project points (N, 2) onto the route segments overlapping [s_min_m, s_max_m].

        Returns (s_m (N,), lateral_m (N,)): arc length of the nearest point and signed lateral
        offset (left of travel direction positive). Points are matched only to segments in the
        window, so a route that doubles back is not confused.
        """
        p = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        lo = max(int(np.searchsorted(self.s_m, s_min_m, side="right")) - 1, 0)
        hi = min(int(np.searchsorted(self.s_m, s_max_m, side="left")) + 1, len(self.s_m))
        a, b = self.xy_m[lo:hi - 1], self.xy_m[lo + 1:hi]  # (G, 2) segments
        if len(a) == 0:
            a, b, lo = self.xy_m[-2:-1], self.xy_m[-1:], len(self.s_m) - 2
        g, along, dist, left = project_to_segments(a, b, p)
        return self.s_m[lo + g] + along, np.sign(left) * dist


def _direction(edge, at_start: bool) -> np.ndarray:
    shape = np.asarray(edge.getShape(), dtype=np.float64)
    d = shape[1] - shape[0] if at_start else shape[-1] - shape[-2]
    return d / max(float(np.linalg.norm(d)), 1e-9)


def _dead_ends(net, outgoing: bool) -> list:
    """Passenger edges starting (outgoing=True) / ending at a dead end: a node whose other
    passenger edges all turn back (a U-turn at the end of an arm), or that has none."""
    out = []
    for e in net.getEdges():
        if e.getFunction() or not e.allows(EGO_VCLASS):
            continue
        node = e.getFromNode() if outgoing else e.getToNode()
        others = [o for o in (node.getIncoming() if outgoing else node.getOutgoing())
                  if not o.getFunction() and o.allows(EGO_VCLASS)]
        mine = _direction(e, at_start=outgoing)
        if all(float(mine @ _direction(o, at_start=not outgoing)) < -0.5 for o in others):
            out.append(e)
    return sorted(out, key=lambda e: e.getID())[:_MAX_ENDPOINTS]


def _lane_sequence(edges) -> tuple[list, list, int]:
    """(one lane per edge, the connection taken from each lane but the last, number of lane
    changes): connected lanes with the fewest lane changes
    (ties: lowest lane index). A lane change on edge i means the ego drives edge i's chosen lane
    only after changing into it; SUMO's lane-change model does that. Raises RouteError."""
    inf = 1 << 30
    usable = [[ln for ln in e.getLanes() if ln.allows(EGO_VCLASS)] for e in edges]
    cost = [dict.fromkeys(usable[-1], 0)]  # built backwards: cost[0] belongs to the last edge
    for i in range(len(edges) - 2, -1, -1):
        nxt = cost[0]
        via = {ln: min((nxt[c.getToLane()] for c in ln.getOutgoing() if c.getToLane() in nxt),
                       default=inf) for ln in usable[i]}
        best = min(via.values(), default=inf)
        if best >= inf:
            raise RouteError(f"no lane of edge {edges[i].getID()} connects to {edges[i + 1].getID()}")
        cost.insert(0, {ln: min(v, best + 1) for ln, v in via.items()})
    lanes, used, changes = [min(cost[0], key=lambda ln: (cost[0][ln], ln.getIndex()))], [], 0
    for i in range(len(edges) - 1):
        nxt = cost[i + 1]
        conns = [c for c in lanes[i].getOutgoing() if c.getToLane() in nxt]
        if not conns or min(nxt[c.getToLane()] for c in conns) > cost[i][lanes[i]]:
            lanes[i] = min((ln for ln in usable[i] if any(
                c.getToLane() in nxt for c in ln.getOutgoing())),
                key=lambda ln: (min(nxt[c.getToLane()] for c in ln.getOutgoing()
                                    if c.getToLane() in nxt), ln.getIndex()))
            changes += 1
            conns = [c for c in lanes[i].getOutgoing() if c.getToLane() in nxt]
        c = min(conns, key=lambda c: (nxt[c.getToLane()], c.getToLane().getIndex()))
        used.append(c)
        lanes.append(c.getToLane())
    return lanes, used, changes


def _crossings_by_node(net) -> dict:
    """{node id: [set of edge ids crossed by each pedestrian crossing at that node]}."""
    out: dict = {}
    for e in net.getEdges(withInternal=True):
        if e.getFunction() == "crossing":
            crossed = {x.getID() if hasattr(x, "getID") else str(x) for x in e.getCrossingEdges()}
            out.setdefault(e.getFromNode().getID(), []).append(crossed)
    return out


def _crossings_passed(crossings: dict, node, e_in, e_out) -> int:
    """Crossings at `node` across the ego's incoming or outgoing edge."""
    ids = {e_in.getID(), e_out.getID()}
    return sum(bool(c & ids) for c in crossings.get(node.getID(), ()))


def _score(crossings: dict, path) -> tuple[int, int, float]:
    """(signalised junctions with crossings on the way, crossings, length_m) of a path."""
    sig = cross = 0
    for e_in, e_out in zip(path[:-1], path[1:]):
        node = e_in.getToNode()
        c = _crossings_passed(crossings, node, e_in, e_out)
        cross += c
        sig += int(c > 0 and node.getType().startswith("traffic_light"))
    return sig, cross, float(sum(e.getLength() for e in path))


def _read_net(net_file):
    import sumolib

    if not Path(net_file).is_file():
        raise RouteError(f"{net_file}: network file not found")
    return sumolib.net.readNet(str(net_file), withInternal=True, withPedestrianConnections=True)


def pick_ego_route(net_file: str | Path) -> EgoRoute:
    """The deterministic ego route of a network (see module docstring). Raises RouteError."""
    net = _read_net(net_file)
    best, best_key, crossings = None, None, _crossings_by_node(net)
    for a in _dead_ends(net, outgoing=True):
        for b in _dead_ends(net, outgoing=False):
            if a is b or a.getToNode() is b.getFromNode() and a.getFromNode() is b.getToNode():
                continue
            path, _ = net.getShortestPath(a, b, vClass=EGO_VCLASS)
            if not path or len(path) < 2:
                continue
            try:
                changes = _lane_sequence(path)[2]
            except RouteError:
                continue
            sig, cross, length = _score(crossings, path)
            nodes = [e.getToNode().getID() for e in path]
            simple = int(len(set(nodes)) == len(nodes))  # never drives a junction twice
            key = (simple, sig, cross, -changes, length, tuple(e.getID() for e in path))
            if best_key is None or key[:5] > best_key[:5] or (
                    key[:5] == best_key[:5] and key[5] < best_key[5]):
                best, best_key = path, key
    if best is None:
        raise RouteError(f"{net_file}: no route between dead-end passenger edges")
    return _build_route(net, best)


def route_from_edges(net_file: str | Path, edge_ids) -> EgoRoute:
    """An EgoRoute along the given edge ids. Raises RouteError if unknown or unconnected."""
    net = _read_net(net_file)
    try:
        edges = [net.getEdge(e) for e in edge_ids]
    except KeyError as e:
        raise RouteError(f"{net_file}: unknown edge {e}") from None
    return _build_route(net, edges)


def _append(pts: list, lims: list, shape, speed: float) -> None:
    for p in shape:
        p = (float(p[0]), float(p[1]))
        if pts and np.hypot(p[0] - pts[-1][0], p[1] - pts[-1][1]) < 1e-3:
            continue
        if pts:
            lims.append(speed)
        pts.append(p)


def _build_route(net, edges) -> EgoRoute:
    lanes, used, changes = _lane_sequence(edges)
    crossings = _crossings_by_node(net)
    pts, lims, stops, crossing_s = [], [], [], []
    for i, lane in enumerate(lanes):
        _append(pts, lims, lane.getShape(), lane.getSpeed())
        if i + 1 == len(lanes):
            break
        conn = used[i]
        s_end = _arc(pts)[-1]
        if conn.getTLSID() and conn.getTLLinkIndex() >= 0:
            stops.append((s_end, conn.getTLSID(), conn.getTLLinkIndex()))
        if _crossings_passed(crossings, edges[i].getToNode(), edges[i], edges[i + 1]):
            crossing_s.append(s_end)
        via = conn.getViaLaneID()
        while via:
            vlane = net.getLane(via)
            _append(pts, lims, vlane.getShape(), vlane.getSpeed())
            nxt = [c for c in vlane.getOutgoing() if c.getViaLaneID()]
            via = nxt[0].getViaLaneID() if nxt else ""
    xy = np.array(pts, dtype=np.float64)
    if len(xy) < 2:
        raise RouteError("ego route has fewer than two distinct points")
    sig = sum(1 for e in edges[:-1] if e.getToNode().getType().startswith("traffic_light"))
    return EgoRoute(tuple(e.getID() for e in edges), tuple(ln.getID() for ln in lanes), xy,
                    _arc(pts), np.array(lims, dtype=np.float64),
                    np.array([s for s, _, _ in stops], dtype=np.float64),
                    np.array([t for _, t, _ in stops], dtype=object),
                    np.array([k for _, _, k in stops], dtype=np.int32),
                    np.array(crossing_s, dtype=np.float64), sig, changes)


def _arc(pts) -> np.ndarray:
    xy = np.asarray(pts, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
