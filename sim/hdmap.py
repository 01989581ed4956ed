"""The static HD map as flat arrays (no SUMO import here, so the rasterizer and tests can build
maps in code). Built from a SUMO network by `sim.world.sumo_map.load_hdmap`, stored in map.parquet by
`sim.dataset`.

Polygon layers, drawn by the rasterizer large areas first:
  road (non-internal vehicle lanes' surface), junction, walkingarea, sidewalk, crosswalk, bike_lane.
Centrelines: every lane that allows vehicles or bicycles, with direction (vertex order = travel
direction). Stop lines: the end of each TLS-controlled lane and the start of each signalised
crosswalk, with the (tls_id, link_index) of the signal that governs it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

POLYGON_LAYERS = ("road", "junction", "walkingarea", "sidewalk", "crosswalk", "bike_lane")


@dataclasses.dataclass(frozen=True)
class PolygonLayer:
    """P polygons of one layer, vertices concatenated.

    element_ids: (P,) str (object array) SUMO lane / junction / edge ids.
    vertices_m: (V, 2) float64 world frame. offsets: (P+1,) int64; polygon p is
    vertices_m[offsets[p]:offsets[p+1]] (open ring, >= 3 vertices).
    tls_id: (P,) str, '' where unsignalised. link_index: (P,) int32, -1 where unsignalised
    (only crosswalks carry signals; other layers hold ''/-1).
    """

    element_ids: np.ndarray
    vertices_m: np.ndarray
    offsets: np.ndarray
    tls_id: np.ndarray
    link_index: np.ndarray

    @property
    def num(self) -> int:
        return int(self.element_ids.shape[0])

    def polygon(self, p: int) -> np.ndarray:
        """(K, 2) vertices of polygon p."""
        return self.vertices_m[self.offsets[p]:self.offsets[p + 1]]

    @classmethod
    def from_list(cls, ids, polys, tls_id=None, link_index=None) -> "PolygonLayer":
        """Build from a list of ids and a list of (K, 2) arrays."""
        polys = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in polys]
        sizes = np.array([len(p) for p in polys], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        verts = np.concatenate(polys) if polys else np.zeros((0, 2))
        n = len(polys)
        tls = np.array(tls_id if tls_id is not None else [""] * n, dtype=object)
        li = np.array(link_index if link_index is not None else [-1] * n, dtype=np.int32)
        return cls(np.array(list(ids), dtype=object), verts, offsets, tls, li)

    @classmethod
    def empty(cls) -> "PolygonLayer":
        return cls.from_list([], [])


@dataclasses.dataclass(frozen=True)
class Centerlines:
    """L directed lane centrelines, vertices concatenated in travel order.

    lane_ids: (L,) str. vertices_m: (V, 2) float64. offsets: (L+1,) int64.
    allows_vehicle, allows_bicycle: (L,) bool.
    """

    lane_ids: np.ndarray
    vertices_m: np.ndarray
    offsets: np.ndarray
    allows_vehicle: np.ndarray
    allows_bicycle: np.ndarray

    @property
    def num(self) -> int:
        return int(self.lane_ids.shape[0])

    def line(self, i: int) -> np.ndarray:
        return self.vertices_m[self.offsets[i]:self.offsets[i + 1]]

    def segments(self) -> tuple[np.ndarray, np.ndarray]:
        """All consecutive-vertex segments: (S, 2, 2) endpoints and (S,) heading_rad."""
        starts = []
        for i in range(self.num):
            a, b = self.offsets[i], self.offsets[i + 1]
            if b - a >= 2:
                starts.append(np.arange(a, b - 1))
        if not starts:
            return np.zeros((0, 2, 2)), np.zeros(0)
        idx = np.concatenate(starts)
        seg = np.stack([self.vertices_m[idx], self.vertices_m[idx + 1]], axis=1)
        d = seg[:, 1] - seg[:, 0]
        return seg, np.arctan2(d[:, 1], d[:, 0])

    @classmethod
    def from_list(cls, ids, lines, allows_vehicle=None, allows_bicycle=None) -> "Centerlines":
        lines = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in lines]
        sizes = np.array([len(p) for p in lines], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        verts = np.concatenate(lines) if lines else np.zeros((0, 2))
        n = len(lines)
        av = np.array(allows_vehicle if allows_vehicle is not None else [True] * n, dtype=bool)
        ab = np.array(allows_bicycle if allows_bicycle is not None else [True] * n, dtype=bool)
        return cls(np.array(list(ids), dtype=object), verts, offsets, av, ab)


@dataclasses.dataclass(frozen=True)
class StopLines:
    """S signal stop lines.

    xy_m: (S, 2, 2) float64 segment endpoints (across the lane / crosswalk entry).
    tls_id: (S,) str. link_index: (S,) int32 (always >= 0). kind: (S,) '<U9' 'lane' | 'crosswalk'.
    element_id: (S,) str lane id or crossing edge id.
    """

    xy_m: np.ndarray
    tls_id: np.ndarray
    link_index: np.ndarray
    kind: np.ndarray
    element_id: np.ndarray

    @property
    def num(self) -> int:
        return int(self.tls_id.shape[0])

    @property
    def center_m(self) -> np.ndarray:
        """(S, 2) midpoints."""
        return self.xy_m.mean(axis=1)

    @classmethod
    def from_list(cls, segs, tls_ids, link_indices, kinds, element_ids) -> "StopLines":
        xy = np.asarray(segs, dtype=np.float64).reshape(-1, 2, 2)
        return cls(xy, np.array(list(tls_ids), dtype=object),
                   np.array(list(link_indices), dtype=np.int32),
                   np.array(list(kinds), dtype="<U9"), np.array(list(element_ids), dtype=object))

    @classmethod
    def empty(cls) -> "StopLines":
        return cls.from_list([], [], [], [], [])


@dataclasses.dataclass(frozen=True)
class HDMap:
    """Static HD map: polygon layers (keys = POLYGON_LAYERS), centrelines, stop lines."""

    polygons: dict
    centerlines: Centerlines
    stop_lines: StopLines
    name: str = ""

    def layer(self, name: str) -> PolygonLayer:
        return self.polygons.get(name, PolygonLayer.empty())

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) over all vertices."""
        pts = [lay.vertices_m for lay in self.polygons.values()] + [self.centerlines.vertices_m]
        pts = np.concatenate([p for p in pts if len(p)] or [np.zeros((1, 2))])
        return (float(pts[:, 0].min()), float(pts[:, 1].min()),
                float(pts[:, 0].max()), float(pts[:, 1].max()))

    def validate(self) -> None:
        """Raise ValueError on an unknown layer or inconsistent offsets."""
        for name, lay in self.polygons.items():
            if name not in POLYGON_LAYERS:
                raise ValueError(f"HDMap: unknown polygon layer {name!r}")
            if lay.offsets.shape != (lay.num + 1,) or lay.offsets[-1] != len(lay.vertices_m):
                raise ValueError(f"HDMap.{name}: offsets inconsistent with vertices")
