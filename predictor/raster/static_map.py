"""The static map prepared once per HD map for fast per-target drawing.

The area layers are unioned and clipped to square tiles (one union per tile and group of
layers, so an even-odd fill of many rings in a single cv2.fillPoly call paints their union); lane
centreline segments are cut to tile size and sorted by tile; crosswalk polygons and lane stop
lines keep their signal (tls id, link index). Per target only the tiles under the raster are
gathered (`Grid.slices`), transformed with one matrix product and drawn.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import shapely

from predictor.raster.transforms import apply_fixed
from sim.hdmap import HDMap

__all__ = ["StaticMap"]


def _polygons_of(geom) -> list:
    """Polygon parts of any shapely geometry (collections flattened, lines/points dropped)."""
    out = []
    for part in shapely.get_parts(geom):
        tid = shapely.get_type_id(part)
        if tid == 3 and not part.is_empty and part.area > 0:
            out.append(part)
        elif tid in (6, 7):
            out.extend(_polygons_of(part))
    return out


@dataclasses.dataclass(frozen=True)
class Grid:
    """Square tiles of side tile_m from origin_m, row-major: tile = row * ncols + col."""

    origin_m: tuple[float, float]
    tile_m: float
    ncols: int
    nrows: int

    @classmethod
    def covering(cls, bounds_m, tile_m: float) -> "Grid":
        x0, y0, x1, y1 = bounds_m
        return cls((x0, y0), tile_m, max(1, int(math.ceil((x1 - x0) / tile_m + 1e-9))),
                   max(1, int(math.ceil((y1 - y0) / tile_m + 1e-9))))

    @property
    def num(self) -> int:
        return self.ncols * self.nrows

    def boxes(self) -> np.ndarray:
        """(num,) shapely boxes of the tiles."""
        r, c = np.divmod(np.arange(self.num), self.ncols)
        x = self.origin_m[0] + c * self.tile_m
        y = self.origin_m[1] + r * self.tile_m
        return shapely.box(x, y, x + self.tile_m, y + self.tile_m)

    def tile_of(self, xy_m: np.ndarray) -> np.ndarray:
        """(K,) tile index of points (K, 2), clipped into the grid."""
        c = np.clip(((xy_m[:, 0] - self.origin_m[0]) // self.tile_m).astype(np.int64),
                    0, self.ncols - 1)
        r = np.clip(((xy_m[:, 1] - self.origin_m[1]) // self.tile_m).astype(np.int64),
                    0, self.nrows - 1)
        return r * self.ncols + c

    def slices(self, aabb_m, margin: int = 0) -> list[tuple[int, int]]:
        """Row-wise [start, stop) tile ranges under the box (xmin, ymin, xmax, ymax)."""
        ox, oy = self.origin_m
        c0 = max(int((aabb_m[0] - ox) // self.tile_m) - margin, 0)
        c1 = min(int((aabb_m[2] - ox) // self.tile_m) + margin, self.ncols - 1)
        r0 = max(int((aabb_m[1] - oy) // self.tile_m) - margin, 0)
        r1 = min(int((aabb_m[3] - oy) // self.tile_m) + margin, self.nrows - 1)
        return [(r * self.ncols + c0, r * self.ncols + c1 + 1) for r in range(r0, r1 + 1)
                if c0 <= c1]


@dataclasses.dataclass(frozen=True)
class TiledRings:
    """The union of one polygon layer, clipped to tiles. Within a tile the rings (exteriors and
    holes) of the union's parts, so one even-odd cv2.fillPoly of any set of tiles paints the
    union. verts_m (V, 2); ring_off (R+1,); tile_ring_off (tiles+1,)."""

    verts_m: np.ndarray
    ring_off: np.ndarray
    tile_ring_off: np.ndarray

    @classmethod
    def build(cls, layers, grid: Grid) -> "TiledRings":
        """Union of the polygons of all `layers` (PolygonLayer list), tiled on `grid`."""
        polys = [shapely.Polygon(lay.polygon(p)) for lay in layers for p in range(lay.num)
                 if len(lay.polygon(p)) >= 3]
        rings_by_tile = [[] for _ in range(grid.num)]
        if polys:
            geoms = shapely.make_valid(np.array(polys, dtype=object))
            boxes = grid.boxes()
            tile_idx, geom_idx = shapely.STRtree(geoms).query(boxes, predicate="intersects")
            clipped = shapely.intersection(geoms[geom_idx], boxes[tile_idx])
            for t in np.unique(tile_idx):
                union = shapely.union_all(clipped[tile_idx == t])
                for poly in _polygons_of(union):
                    for ring in [poly.exterior, *poly.interiors]:
                        rings_by_tile[t].append(shapely.get_coordinates(ring)[:-1])
        sizes = [len(r) for rs in rings_by_tile for r in rs]
        verts = np.concatenate([r for rs in rings_by_tile for r in rs] or [np.zeros((0, 2))])
        per_tile = np.array([len(rs) for rs in rings_by_tile], np.int64)
        return cls(verts, np.concatenate([[0], np.cumsum(sizes, dtype=np.int64)]),
                   np.concatenate([[0], np.cumsum(per_tile)]))

    def rings_px(self, slices, fixed_from_world: np.ndarray) -> list[np.ndarray]:
        """Rings of the tiles in `slices` as int32 fixed-point pixel arrays."""
        chunks, cuts, base = [], [], 0
        for t0, t1 in slices:
            r0, r1 = self.tile_ring_off[t0], self.tile_ring_off[t1]
            if r1 == r0:
                continue
            v0, v1 = self.ring_off[r0], self.ring_off[r1]
            chunks.append(self.verts_m[v0:v1])
            cuts.append(self.ring_off[r0 + 1:r1 + 1] - v0 + base)
            base += v1 - v0
        if not chunks:
            return []
        pts = apply_fixed(np.concatenate(chunks), fixed_from_world)
        ends = np.concatenate(cuts).tolist()
        return [pts[a:b] for a, b in zip([0] + ends[:-1], ends)]



def _split_segments(seg_m: np.ndarray, heading: np.ndarray, max_len_m: float):
    """Cut segments (S, 2, 2) into pieces no longer than max_len_m (headings repeat)."""
    d = seg_m[:, 1] - seg_m[:, 0]
    k = np.maximum(1, np.ceil(np.hypot(d[:, 0], d[:, 1]) / max_len_m)).astype(np.int64)
    src = np.repeat(np.arange(len(seg_m)), k)
    j = np.arange(len(src)) - np.repeat(np.cumsum(k) - k, k)
    f0, f1 = (j / k[src])[:, None], ((j + 1) / k[src])[:, None]
    a = seg_m[src, 0] + f0 * d[src]
    b = seg_m[src, 0] + f1 * d[src]
    return np.stack([a, b], axis=1), heading[src]


@dataclasses.dataclass(frozen=True)
class StaticMap:
    """Everything about the map the per-target drawing needs, in tile order.

    grid; areas: {group name: TiledRings} of the unions of area-layer groups;
    crosswalks: (verts list (P,) of (K, 2) arrays, bbox_m (P, 4), tls_id (P,), link_index (P,));
    lane_seg_m (S, 2, 2) tile-sorted with lane_heading_rad (S,), tile_seg_off (tiles+1,);
    stop_center_m (L, 2), stop_tls (L,), stop_link (L,), stop_box_m (L, 4) (marker bounds)
    for lane stop lines.
    """

    grid: Grid
    areas: dict
    crosswalks: tuple
    lane_seg_m: np.ndarray
    lane_heading_rad: np.ndarray
    tile_seg_off: np.ndarray
    stop_center_m: np.ndarray
    stop_tls: np.ndarray
    stop_link: np.ndarray
    stop_box_m: np.ndarray

    @classmethod
    def build(cls, hdmap: HDMap, tile_m: float, groups, stop_r: float) -> "StaticMap":
        """Prepare `hdmap` with tiles of side tile_m metres; `groups` ((name, (layer, ...)),
        ...) names the area layers unioned into one drawing each; stop_r is the marker radius
        in metres."""
        grid = Grid.covering(hdmap.bounds_m, tile_m)
        areas = {name: TiledRings.build([hdmap.layer(x) for x in layers], grid)
                 for name, layers in groups}
        cw = hdmap.layer("crosswalk")
        cw_polys = [cw.polygon(p) for p in range(cw.num)]
        cw_bbox = np.array([[*p.min(0), *p.max(0)] for p in cw_polys]).reshape(-1, 4)
        seg, head = hdmap.centerlines.segments()
        seg, head = _split_segments(seg, head, tile_m)
        order = np.argsort(grid.tile_of(seg.mean(axis=1)), kind="stable")
        counts = np.bincount(grid.tile_of(seg.mean(axis=1)), minlength=grid.num)
        sl = hdmap.stop_lines
        lane = sl.kind == "lane"
        return cls(grid, areas, (cw_polys, cw_bbox, cw.tls_id, cw.link_index),
                   seg[order], head[order], np.concatenate([[0], np.cumsum(counts)]),
                   sl.center_m[lane].reshape(-1, 2), sl.tls_id[lane], sl.link_index[lane],
                   np.concatenate([sl.center_m[lane] - stop_r, sl.center_m[lane] + stop_r],
                                  axis=1).reshape(-1, 4))

    def segments_in(self, slices) -> tuple[np.ndarray, np.ndarray]:
        """Lane segments (M, 2, 2) and headings (M,) of the tiles in `slices`."""
        parts = [(self.tile_seg_off[a], self.tile_seg_off[b]) for a, b in slices]
        parts = [(a, b) for a, b in parts if b > a]
        if not parts:
            return np.zeros((0, 2, 2)), np.zeros(0)
        idx = np.concatenate([np.arange(a, b) for a, b in parts])
        return self.lane_seg_m[idx], self.lane_heading_rad[idx]
