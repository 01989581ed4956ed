"""Plain-XML network input of a scenario (`[network.plain]`, generator = "netconvert"): nodes,
edges, pedestrian crossings and lane connections, checked (unique ids, known references) and
written to plain-XML files by sim.scenario.netbuild. Lengths in metres, speeds in m/s.

Every failure raises `sim.common.checked.CheckedError` (= `sim.scenario.spec.ScenarioError`) with
one line naming the dotted field, e.g. ``edges[2].to_node: unknown node 'Q'``.
"""

import dataclasses

from sim.common.checked import Checked, CheckedError, spec

__all__ = ["ConnectionSpec", "CrossingSpec", "EdgeSpec", "NodeSpec", "PlainSpec"]


@dataclasses.dataclass(frozen=True)
class NodeSpec(Checked):
    """A plain-XML node (netconvert) at (x_m, y_m). `type` is a SUMO node type; "" takes the
    network default (traffic_light when network.traffic_lights = "all", else netconvert's)."""

    id: str
    x_m: float = spec(finite=True)
    y_m: float = spec(finite=True)
    type: str = spec("", choices=(
        "", "priority", "traffic_light", "right_before_left", "allway_stop", "priority_stop",
        "traffic_light_right_on_red", "dead_end", "unregulated"))


@dataclasses.dataclass(frozen=True)
class EdgeSpec(Checked):
    """A plain-XML edge from node `from_node` to `to_node`; lanes=0 means network.lanes."""

    id: str
    from_node: str
    to_node: str
    lanes: int = spec(0, ge=0, le=8)
    speed_mps: float = spec(0.0, ge=0, le=70)  # 0 = network.speed_mps


@dataclasses.dataclass(frozen=True)
class CrossingSpec(Checked):
    """A pedestrian crossing at `node` across `edges`; priority=True makes an unsignalised
    crossing a zebra (vehicles yield)."""

    node: str
    edges: tuple[str, ...]
    priority: bool = False
    width_m: float = spec(4.0, gt=0, le=20)


@dataclasses.dataclass(frozen=True)
class ConnectionSpec(Checked):
    """An explicit lane-to-lane connection (optional; netconvert guesses the rest)."""

    from_edge: str
    to_edge: str
    from_lane: int = spec(0, ge=0, le=16)
    to_lane: int = spec(0, ge=0, le=16)


def _unique_ids(ids: list[str], field: str) -> set[str]:
    seen: set[str] = set()
    for i, x in enumerate(ids):
        if x in seen:
            raise CheckedError(f"duplicate id {x!r}", field=f"{field}[{i}].id")
        seen.add(x)
    return seen


@dataclasses.dataclass(frozen=True)
class PlainSpec(Checked):
    """Plain-XML input for generator = "netconvert": nodes, edges, crossings, connections."""

    nodes: tuple[NodeSpec, ...] = ()
    edges: tuple[EdgeSpec, ...] = ()
    crossings: tuple[CrossingSpec, ...] = ()
    connections: tuple[ConnectionSpec, ...] = ()

    @property
    def empty(self) -> bool:
        return not (self.nodes or self.edges or self.crossings or self.connections)

    def _cross_check(self):
        node_ids = _unique_ids([n.id for n in self.nodes], "nodes")
        edge_ids = _unique_ids([e.id for e in self.edges], "edges")
        for i, e in enumerate(self.edges):
            _known(node_ids, "node", e.from_node, f"edges[{i}].from_node")
            _known(node_ids, "node", e.to_node, f"edges[{i}].to_node")
        for i, c in enumerate(self.crossings):
            _known(node_ids, "node", c.node, f"crossings[{i}].node")
            if not c.edges:
                raise CheckedError("must name at least one edge", field=f"crossings[{i}].edges")
            for e in c.edges:
                _known(edge_ids, "edge", e, f"crossings[{i}].edges")
        for i, c in enumerate(self.connections):
            _known(edge_ids, "edge", c.from_edge, f"connections[{i}].from_edge")
            _known(edge_ids, "edge", c.to_edge, f"connections[{i}].to_edge")


def _known(ids: set[str], kind: str, value: str, field: str) -> None:
    if value not in ids:
        raise CheckedError(f"unknown {kind} {value!r}", field=field)
