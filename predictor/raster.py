"""Bird's-eye rasters of the scene around each target actor (Chou et al. 2020, Sec. III-B;
Djuric et al. WACV 2020).

Layers are painted one over another, large areas first and fine detail last: road surface
(road + junction), sidewalks and walking areas, crosswalks, bike lanes, lane centrelines,
traffic-light markers, the other actors' boxes and finally the target's box (red). The past
`history_s` of every actor's box is drawn with brightness fading towards the past.

Geometry (PAPER preset): n x n = 300 x 300 pixels, 0.2 m/px, heading up, target centroid at
pixel (w=150, h=50) counted from the bottom-left, i.e. column 150, row n-1-50 = 249 counted from
the TOP. `raster_from_world` matrices are homogeneous (3, 3) float64 maps from world metres
(x east, y north) to pixel (col, row), row measured from the top of the image, with integer
values at pixel centres (OpenCV's drawing convention).

Colours. Lane centrelines carry their direction as a hue (HSV with S = V = max): hue in degrees
= lane direction relative to "image up" measured counter-clockwise, so with rotation a lane
parallel to the target's heading is red (0 deg), one to its left chartreuse (90 deg), an
opposite one cyan (180 deg); in north-up rasters (rotate=False) the hue is relative to north.
Hues are quantised to `lane_hue_bins` bins. Traffic-light markers are filled circles at the
centre of each signalised lane's stop line, coloured by the SUMO signal character:
'r', 's' -> red; 'y', 'Y', 'u', 'o' -> yellow; 'g', 'G' -> green; 'O' (off, unsignalised) and
links missing from the SignalStates -> no marker. A crosswalk whose pedestrian signal is red
('r' or 's': the crosswalk is "inactive") is painted green instead of the crosswalk grey.

Learned colours (`learned_colors=True`) paint each layer into its own binary channel (255 where
present) instead; `channel_names(config)` lists them. The actor channels hold the history
brightness (0..255) instead of a plain 255. `colorize` turns such images into the RGB palette
for display.

Speed: the static map is clipped to square tiles once per map (one union per tile and layer, so
an even-odd fill of many rings in a single cv2.fillPoly call gives their union); per target only
the tiles under the raster are gathered, transformed with one matrix product and drawn with
sub-pixel `shift`; lane segments are grouped by hue bin into one cv2.polylines call per bin.

CLI: `python -m predictor.raster --help` (predictor/raster_cli.py). Notes: docs/raster.md.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

import shapely
from sim.geometry import box_corners
from sim.hdmap import HDMap
from sim.types import DT_S, SignalStates, Tracks, wrap_angle

__all__ = [
    "RasterConfig",
    "PAPER",
    "RES_0_1",
    "RES_0_3",
    "NO_ROTATION",
    "NO_LANE_HEADING",
    "NO_TRAFFIC_LIGHTS",
    "LEARNED_COLORS",
    "RASTER_PRESETS",
    "get_preset",
    "scaled",
    "num_channels",
    "channel_names",
    "RasterBatch",
    "Rasterizer",
    "rasterize",
    "raster_from_world",
    "world_to_raster",
    "colorize",
    "hue_rgb",
    "signal_class",
]

# RGB palette (uint8 triples, R, G, B order in the image arrays).
ROAD_RGB = (60, 60, 60)
WALK_RGB = (105, 105, 130)
CROSSWALK_RGB = (175, 175, 175)
CROSSWALK_INACTIVE_RGB = (0, 150, 0)
BIKE_LANE_RGB = (130, 60, 130)
LANE_CONST_RGB = (255, 0, 255)
TL_RGB = {"red": (255, 0, 0), "yellow": (255, 255, 0), "green": (0, 255, 0)}
OTHER_RGB = (255, 255, 255)
TARGET_RGB = (255, 0, 0)

# Area layers in painting order: (HDMap layer, RGB colour). Crosswalks are drawn per polygon.
AREA_LAYERS = (("road", ROAD_RGB), ("junction", ROAD_RGB),
               ("walkingarea", WALK_RGB), ("sidewalk", WALK_RGB))
TL_CLASSES = ("red", "yellow", "green")
_SIGNAL_CLASS = {"r": 0, "s": 0, "y": 1, "Y": 1, "u": 1, "o": 1, "g": 2, "G": 2}
LEARNED_LANE_DIRS = ("lane_fwd", "lane_left", "lane_back", "lane_right")


@dataclasses.dataclass(frozen=True)
class RasterConfig:
    """How to rasterize. Sizes in pixels, distances in metres.

    size_px: raster side n (square). resolution_m: metres per pixel.
    rotate: heading up (True) or north up (False). target_px: (w, h) of the target centroid in
    pixels measured from the bottom-left corner. lane_heading: hue-coded lane direction (else one
    colour). traffic_lights: signal markers and inactive-crosswalk colouring. learned_colors:
    one binary channel per layer instead of RGB. history_s: seconds of past boxes drawn;
    history_min_brightness: brightness of the oldest past box (the current one is 1).
    lane_thickness_px: centreline width. lane_hue_bins: hue quantisation. tl_radius_m: marker
    radius. Raises ValueError on inconsistent fields.
    """

    size_px: int = 300
    resolution_m: float = 0.2
    rotate: bool = True
    lane_heading: bool = True
    traffic_lights: bool = True
    learned_colors: bool = False
    target_px: tuple[int, int] = (150, 50)
    history_s: float = 1.0
    history_min_brightness: float = 0.3
    lane_thickness_px: int = 1
    lane_hue_bins: int = 60
    tl_radius_m: float = 1.0

    def __post_init__(self):
        if self.size_px < 8:
            raise ValueError(f"RasterConfig.size_px: {self.size_px} < 8")
        if not self.resolution_m > 0:
            raise ValueError(f"RasterConfig.resolution_m: {self.resolution_m} must be > 0")
        w, h = self.target_px
        if not (0 <= w < self.size_px and 0 <= h < self.size_px):
            raise ValueError(f"RasterConfig.target_px: {self.target_px} outside the "
                             f"{self.size_px} px raster")
        if self.history_s < 0:
            raise ValueError(f"RasterConfig.history_s: {self.history_s} < 0")
        if not 0.0 <= self.history_min_brightness <= 1.0:
            raise ValueError("RasterConfig.history_min_brightness: must lie in [0, 1]")
        if not 1 <= self.lane_hue_bins <= 360:
            raise ValueError("RasterConfig.lane_hue_bins: must lie in [1, 360]")
        if self.lane_thickness_px < 1 or self.tl_radius_m <= 0:
            raise ValueError("RasterConfig: lane_thickness_px >= 1 and tl_radius_m > 0 needed")

    @property
    def field_of_view_m(self) -> float:
        """Side of the square raster in metres."""
        return self.size_px * self.resolution_m

    @property
    def history_ticks(self) -> int:
        """Past ticks drawn besides the current one."""
        return int(round(self.history_s / DT_S))


PAPER = RasterConfig()
RES_0_1 = dataclasses.replace(PAPER, resolution_m=0.1)
RES_0_3 = dataclasses.replace(PAPER, resolution_m=0.3)
NO_ROTATION = dataclasses.replace(PAPER, rotate=False, target_px=(150, 150))
NO_LANE_HEADING = dataclasses.replace(PAPER, lane_heading=False)
NO_TRAFFIC_LIGHTS = dataclasses.replace(PAPER, traffic_lights=False)
LEARNED_COLORS = dataclasses.replace(PAPER, learned_colors=True)

RASTER_PRESETS: dict[str, RasterConfig] = {
    "PAPER": PAPER,
    "RES_0_1": RES_0_1,
    "RES_0_3": RES_0_3,
    "NO_ROTATION": NO_ROTATION,
    "NO_LANE_HEADING": NO_LANE_HEADING,
    "NO_TRAFFIC_LIGHTS": NO_TRAFFIC_LIGHTS,
    "LEARNED_COLORS": LEARNED_COLORS,
}


def get_preset(name: str) -> RasterConfig:
    """The preset called `name` (case-insensitive); raises KeyError naming the valid ones."""
    try:
        return RASTER_PRESETS[name.upper()]
    except KeyError:
        raise KeyError(f"unknown raster preset {name!r} (valid: {', '.join(RASTER_PRESETS)})") \
            from None


def scaled(config: RasterConfig, size_px: int) -> RasterConfig:
    """`config` resized to `size_px` keeping its metric field of view (the resolution changes
    by size_px / config.size_px) and the target's relative position. `dataclasses.replace(config,
    size_px=...)` instead keeps the resolution and shrinks the field of view."""
    f = size_px / config.size_px
    w, h = config.target_px
    target = (min(int(round(w * f)), size_px - 1), min(int(round(h * f)), size_px - 1))
    return dataclasses.replace(config, size_px=size_px, resolution_m=config.resolution_m / f,
                               target_px=target)


def channel_names(config: RasterConfig) -> tuple[str, ...]:
    """Channel names of the images `config` produces: ('r', 'g', 'b') or the learned layers."""
    if not config.learned_colors:
        return ("r", "g", "b")
    names = ["road", "junction", "walkingarea", "sidewalk", "crosswalk"]
    if config.traffic_lights:
        names.append("crosswalk_inactive")
    names.append("bike_lane")
    names.extend(LEARNED_LANE_DIRS if config.lane_heading else ("lane",))
    if config.traffic_lights:
        names.extend(f"tl_{c}" for c in TL_CLASSES)
    names.extend(("actors", "target"))
    return tuple(names)


def num_channels(config: RasterConfig) -> int:
    """C of the (N, C, n, n) images `config` produces."""
    return len(channel_names(config))


def hue_rgb(hue_deg: np.ndarray | float) -> np.ndarray:
    """(..., 3) uint8 RGB of fully saturated, full-value hues given in degrees."""
    h = (np.mod(np.asarray(hue_deg, dtype=np.float64), 360.0) / 60.0)[..., None]
    k = np.mod(np.array([5.0, 3.0, 1.0]) + h, 6.0)
    rgb = 1.0 - np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return np.round(255.0 * rgb).astype(np.uint8)


def signal_class(state: np.ndarray) -> np.ndarray:
    """(L,) int8 class of SUMO signal chars: 0 red, 1 yellow, 2 green, -1 no marker."""
    return np.array([_SIGNAL_CLASS.get(str(s), -1) for s in state], dtype=np.int8)


def raster_from_world(xy_m: np.ndarray, heading_rad: np.ndarray,
                      config: RasterConfig) -> np.ndarray:
    """(N, 3, 3) float64 homogeneous world-metres -> pixel (col, row from top) transforms for
    targets at `xy_m` (N, 2) with `heading_rad` (N,); heading maps to "up" when config.rotate,
    else north is up."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    ref = np.asarray(heading_rad, dtype=np.float64).reshape(-1)
    if not config.rotate:
        ref = np.full(len(xy), math.pi / 2)
    s, c = np.sin(ref) / config.resolution_m, np.cos(ref) / config.resolution_m
    col0 = float(config.target_px[0])
    row0 = float(config.size_px - 1 - config.target_px[1])
    m = np.zeros((len(xy), 3, 3))
    m[:, 0, 0], m[:, 0, 1] = s, -c
    m[:, 1, 0], m[:, 1, 1] = -c, -s
    m[:, 0, 2] = col0 - (s * xy[:, 0] - c * xy[:, 1])
    m[:, 1, 2] = row0 + (c * xy[:, 0] + s * xy[:, 1])
    m[:, 2, 2] = 1.0
    return m


def world_to_raster(points: np.ndarray, raster_from_world: np.ndarray) -> np.ndarray:
    """Map world points (metres) to pixel (col, row from top), float64.

    points (..., 2) with one (3, 3) matrix, or (N, ..., 2) with (N, 3, 3) matrices (one per
    raster). Raises ValueError on mismatched shapes."""
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(raster_from_world, dtype=np.float64)
    if p.shape[-1] != 2 or m.shape[-2:] != (3, 3) or m.ndim not in (2, 3):
        raise ValueError(f"world_to_raster: points {p.shape} / matrices {m.shape} invalid")
    if m.ndim == 2:
        return p @ m[:2, :2].T + m[:2, 2]
    if p.ndim < 2 or p.shape[0] != m.shape[0]:
        raise ValueError(f"world_to_raster: {m.shape[0]} matrices but points {p.shape}")
    flat = p.reshape(p.shape[0], -1, 2)
    out = np.einsum("nij,nkj->nki", m[:, :2, :2], flat) + m[:, None, :2, 2]
    return out.reshape(p.shape)


@dataclasses.dataclass(frozen=True)
class RasterBatch:
    """Rasters of N targets at one tick.

    images: (N, C, n, n) uint8, C = num_channels(config), row 0 at the top.
    raster_from_world: (N, 3, 3) float64 world metres -> pixel (col, row from top).
    actor_ids: (N,) str (object array) the targets, in order.
    """

    images: np.ndarray
    raster_from_world: np.ndarray
    actor_ids: np.ndarray

    @property
    def num(self) -> int:
        return int(self.images.shape[0])

    def validate(self) -> None:
        """Raise ValueError if shapes disagree."""
        n = self.num
        if self.images.ndim != 4 or self.images.dtype != np.uint8:
            raise ValueError(f"RasterBatch.images: {self.images.shape} {self.images.dtype}")
        if self.raster_from_world.shape != (n, 3, 3) or self.actor_ids.shape != (n,):
            raise ValueError("RasterBatch: raster_from_world / actor_ids disagree with images")


# ---------------------------------------------------------------------------------------------
# Static map, prepared once per map: tiles of unioned area rings, lane segments, signals.

SHIFT = 4  # cv2 sub-pixel bits: fixed-point pixel = round(pixel * 16)
_ONE = float(1 << SHIFT)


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
class _Grid:
    """Square tiles of side tile_m from origin_m, row-major: tile = row * ncols + col."""

    origin_m: tuple[float, float]
    tile_m: float
    ncols: int
    nrows: int

    @classmethod
    def covering(cls, bounds_m, tile_m: float) -> "_Grid":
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
class _TiledRings:
    """The union of one polygon layer, clipped to tiles. Within a tile the rings (exteriors and
    holes) of the union's parts, so one even-odd cv2.fillPoly of any set of tiles paints the
    union. verts_m (V, 2); ring_off (R+1,); tile_ring_off (tiles+1,)."""

    verts_m: np.ndarray
    ring_off: np.ndarray
    tile_ring_off: np.ndarray

    @classmethod
    def build(cls, layers, grid: _Grid) -> "_TiledRings":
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
        pts = _apply_fixed(np.concatenate(chunks), fixed_from_world)
        ends = np.concatenate(cuts).tolist()
        return [pts[a:b] for a, b in zip([0] + ends[:-1], ends)]


def _apply_fixed(points_m: np.ndarray, fixed_from_world: np.ndarray) -> np.ndarray:
    """World points (..., 2) -> int32 fixed-point pixels via a (2, 3) fixed-point affine."""
    return np.rint(points_m @ fixed_from_world[:, :2].T + fixed_from_world[:, 2]).astype(np.int32)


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

    grid; areas: {group name: _TiledRings} of the unions of area-layer groups;
    crosswalks: (verts list (P,) of (K, 2) arrays, bbox_m (P, 4), tls_id (P,), link_index (P,));
    lane_seg_m (S, 2, 2) tile-sorted with lane_heading_rad (S,), tile_seg_off (tiles+1,);
    stop_center_m (L, 2), stop_tls (L,), stop_link (L,), stop_box_m (L, 4) (marker bounds)
    for lane stop lines.
    """

    grid: _Grid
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
        grid = _Grid.covering(hdmap.bounds_m, tile_m)
        areas = {name: _TiledRings.build([hdmap.layer(x) for x in layers], grid)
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


# ---------------------------------------------------------------------------------------------
# Per-tick state shared by all targets of one render call.

@dataclasses.dataclass(frozen=True)
class _TickScene:
    """Th history ticks (oldest first) x N actors: box corners_m (Th, N, 4, 2), valid (Th, N),
    crowded (Th, N) (box may overlap another box of that tick: filled one by one),
    brightness (Th,) in [0, 1], radius_m (N,) half box diagonal; signals resolved for the
    crosswalks (cw_inactive (P,) bool) and lane stop lines (stop_class (L,) int8)."""

    xy_m: np.ndarray
    corners_m: np.ndarray
    valid: np.ndarray
    crowded: np.ndarray
    brightness: np.ndarray
    radius_m: np.ndarray
    cw_inactive: np.ndarray
    stop_class: np.ndarray

    @classmethod
    def build(cls, tracks: Tracks, signals: SignalStates, config: RasterConfig,
              static: StaticMap) -> "_TickScene":
        th = min(tracks.num_ticks, config.history_ticks + 1)
        xy, valid = tracks.xy_m[-th:], tracks.valid[-th:]
        head = tracks.heading_rad[-th:]
        half = np.stack([tracks.length_m, tracks.width_m], axis=-1) / 2.0  # (N, 2)
        corners = box_corners(xy, head, tracks.length_m, tracks.width_m)  # (Th, N, 4, 2)
        radius = np.hypot(half[:, 0], half[:, 1])
        crowded = _crowded(xy, valid, radius)
        b = config.history_min_brightness
        bright = b + (1.0 - b) * np.arange(th) / (th - 1) if th > 1 else np.ones(1)
        _, _, cw_tls, cw_link = static.crosswalks
        cw_state = _signal_states(signals, cw_tls, cw_link)
        st_state = _signal_states(signals, static.stop_tls, static.stop_link)
        return cls(xy, corners, valid, crowded, bright, radius,
                   signal_class(cw_state) == 0, signal_class(st_state))

    def near(self, view_corners_m: np.ndarray) -> np.ndarray:
        """(K, Th, N) bool: valid boxes that may touch each of K views given by their world
        corners (K, 4, 2)."""
        centre = view_corners_m.mean(axis=1)  # (K, 2)
        reach = np.sqrt(((view_corners_m - centre[:, None]) ** 2).sum(-1)).max(axis=1)
        d2 = ((self.xy_m[None] - centre[:, None, None]) ** 2).sum(-1)  # (K, Th, N)
        lim = reach[:, None, None] + self.radius_m[None, None]
        return (d2 < lim * lim) & self.valid[None]


def _crowded(xy: np.ndarray, valid: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(Th, N) bool: the box may overlap another valid box of the same tick. Pairs are culled
    exactly: two boxes can meet at some tick only if their current distance is below the sum of
    their radii plus how far each strayed from its current position over the window."""
    th, n = valid.shape
    crowded = np.zeros((th, n), dtype=bool)
    if n < 2:
        return crowded
    stray = np.where(valid, np.linalg.norm(xy - xy[-1:], axis=-1), 0.0).max(axis=0)  # (N,)
    reach = radius[:, None] + radius[None] + stray[:, None] + stray[None]
    d2 = ((xy[-1, :, None] - xy[-1, None]) ** 2).sum(-1)
    i, j = np.nonzero(np.triu(d2 < reach * reach, 1))
    if len(i) == 0:
        return crowded
    d = np.linalg.norm(xy[:, i] - xy[:, j], axis=-1)  # (Th, P)
    hit = (d < (radius[i] + radius[j])[None]) & valid[:, i] & valid[:, j]
    for k in range(th):
        crowded[k, i[hit[k]]] = True
        crowded[k, j[hit[k]]] = True
    return crowded


def _signal_states(signals: SignalStates, tls_ids: np.ndarray, links: np.ndarray) -> np.ndarray:
    """State char for each (tls_id, link) pair, 'O' (off / unknown) where the signals lack it."""
    if len(tls_ids) == 0:
        return np.zeros(0, dtype="<U1")
    if len(signals.tls_id) == 0:
        return np.full(len(tls_ids), "O", dtype="<U1")
    keys = np.char.add(np.char.add(signals.tls_id.astype(str), "|"),
                       signals.link_index.astype(str))
    want = np.char.add(np.char.add(np.asarray(tls_ids).astype(str), "|"),
                       np.asarray(links).astype(str))
    order = np.argsort(keys)
    pos = np.clip(np.searchsorted(keys[order], want), 0, len(keys) - 1)
    found = keys[order][pos] == want
    return np.where(found, signals.state.astype("<U1")[order][pos], "O")


class Rasterizer:
    """Rasterizes targets on one HD map; the map is prepared (tiled) once, in the constructor.

    Rasterizer(hdmap, config); render(tracks, signals, target_ids) -> RasterBatch. One instance
    reuses a scratch canvas: share it between processes (DataLoader workers), not threads.
    """

    def __init__(self, hdmap: HDMap, config: RasterConfig = PAPER):
        self.config = config
        self.hdmap = hdmap
        learned = config.learned_colors
        if learned:  # one channel per layer
            self._area_groups = tuple((name, (name,), ROAD_RGB) for name, _ in AREA_LAYERS)
        else:  # layers of one colour are unioned and drawn together
            self._area_groups = (("road", ("road", "junction"), ROAD_RGB),
                                 ("walk", ("walkingarea", "sidewalk"), WALK_RGB))
        groups = [(g, layers) for g, layers, _ in self._area_groups] + [("bike_lane",
                                                                         ("bike_lane",))]
        self.static = StaticMap.build(hdmap, max(10.0, config.field_of_view_m / 4), groups,
                                      config.tl_radius_m)
        self._channels = {name: i for i, name in enumerate(channel_names(config))}
        if not config.lane_heading:
            bins = 1
        else:
            bins = len(LEARNED_LANE_DIRS) if learned else config.lane_hue_bins
        self._lane_bins = bins
        lane_rgb = (hue_rgb(np.arange(bins) * 360.0 / bins) if config.lane_heading
                    else np.array([LANE_CONST_RGB], np.uint8))
        lane_names = LEARNED_LANE_DIRS if config.lane_heading else ("lane",)
        self._lane_paint = [self._paint(lane_names[b] if learned else "", lane_rgb[b])
                            for b in range(bins)]
        self._paints = {name: self._paint(name, rgb) for name, rgb in (
            ("crosswalk", CROSSWALK_RGB), ("crosswalk_inactive", CROSSWALK_INACTIVE_RGB),
            *((f"tl_{c}", TL_RGB[c]) for c in TL_CLASSES))
            if not learned or name in self._channels}
        self._canvas = np.zeros((config.size_px, config.size_px, 3), np.uint8)
        n = config.size_px
        self._corners_px = np.array([[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5],
                                     [-0.5, n - 0.5]])

    def render(self, tracks: Tracks, signals: SignalStates, target_ids) -> RasterBatch:
        """Rasterize each target at the current tick (tracks index -1), many targets at once.

        Returns RasterBatch with images (N, C, n, n) uint8. Raises KeyError for an id not in
        `tracks` and ValueError for a target without a track at the current tick."""
        ids = np.array(list(target_ids), dtype=object)
        cols = tracks.index_of(ids)
        bad = ~tracks.valid[-1, cols]
        if bad.any():
            raise ValueError(f"target {ids[bad][0]!r} has no track at the current tick")
        cfg = self.config
        heading = wrap_angle(tracks.heading_rad[-1, cols]).reshape(-1)
        mats = raster_from_world(tracks.xy_m[-1, cols], heading, cfg)
        ref = heading if cfg.rotate else np.full(len(cols), math.pi / 2)
        images = np.zeros((len(cols), num_channels(cfg), cfg.size_px, cfg.size_px), np.uint8)
        scene = _TickScene.build(tracks, signals, cfg, self.static)
        corners_m = world_to_raster(np.broadcast_to(self._corners_px, (len(cols), 4, 2)),
                                    np.linalg.inv(mats)) if len(cols) else np.zeros((0, 4, 2))
        near = scene.near(corners_m)  # (N, Th, A)
        paints = [[self._paint(who, rgb, b) for b in scene.brightness]
                  for who, rgb in (("actors", OTHER_RGB), ("target", TARGET_RGB))]
        for i in range(len(cols)):
            self._draw(images[i], mats[i], corners_m[i], float(ref[i]), int(cols[i]),
                       near[i], scene, paints)
        return RasterBatch(images, mats, ids)

    # -- per-target drawing -------------------------------------------------------------------

    def _paint(self, channel: str, rgb, scale: float = 1.0) -> tuple[int, object]:
        """(channel index or -1 for the RGB canvas, colour) painting layer `channel`."""
        if self.config.learned_colors:
            return self._channels[channel], int(round(255 * scale))
        return -1, tuple(int(round(float(v) * scale)) for v in rgb)

    def _img(self, out: np.ndarray, paint) -> np.ndarray:
        return self._canvas if paint[0] < 0 else out[paint[0]]

    def _draw(self, out, mat, corners_m, ref_rad, target_col, near, scene, paints) -> None:
        fixed = mat[:2] * _ONE  # (2, 3) world -> fixed-point pixel
        aabb = (*corners_m.min(axis=0), *corners_m.max(axis=0))
        if not self.config.learned_colors:
            self._canvas[:] = 0
        slices = self.static.grid.slices(aabb)
        for group, _, rgb in self._area_groups:
            self._fill(out, self._paint(group, rgb),
                       self.static.areas[group].rings_px(slices, fixed))
        self._draw_crosswalks(out, fixed, aabb, scene)
        self._fill(out, self._paint("bike_lane", BIKE_LANE_RGB),
                   self.static.areas["bike_lane"].rings_px(slices, fixed))
        self._draw_lanes(out, fixed, ref_rad, self.static.grid.slices(aabb, margin=1))
        if self.config.traffic_lights:
            self._draw_lights(out, fixed, aabb, scene)
        self._draw_actors(out, fixed, near, target_col, scene, paints)
        if not self.config.learned_colors:
            cv2.split(self._canvas, [out[0], out[1], out[2]])

    def _fill(self, out, paint, rings: list) -> None:
        if rings:
            cv2.fillPoly(self._img(out, paint), rings, paint[1], cv2.LINE_8, SHIFT)

    def _draw_crosswalks(self, out, fixed, aabb, scene: _TickScene) -> None:
        """Crosswalk polygons: one fill for the normal, one for the inactive (green) ones."""
        polys, bbox, _, _ = self.static.crosswalks
        vis = np.flatnonzero(_overlaps(bbox, aabb)).tolist() if len(polys) else []
        if not vis:
            return
        inactive = (scene.cw_inactive & self.config.traffic_lights).tolist()
        rings = [_apply_fixed(polys[p], fixed) for p in vis]
        red = [r for r, p in zip(rings, vis) if inactive[p]]
        if self.config.learned_colors:
            self._fill(out, self._paints["crosswalk"], rings)
        else:
            self._fill(out, self._paints["crosswalk"],
                       [r for r, p in zip(rings, vis) if not inactive[p]])
        self._fill(out, self._paints["crosswalk_inactive"], red)

    def _draw_lanes(self, out, fixed, ref_rad: float, slices) -> None:
        """Centreline segments, one cv2.polylines call per (hue) bin."""
        seg_m, head = self.static.segments_in(slices)
        if not len(seg_m):
            return
        seg = _apply_fixed(seg_m, fixed)  # (M, 2, 2)
        nb = self._lane_bins
        rel = np.mod(head - ref_rad, 2.0 * math.pi)
        bins = np.floor(rel * (nb / (2.0 * math.pi)) + 0.5).astype(np.int64) % nb
        order = np.argsort(bins, kind="stable")
        counts = np.bincount(bins, minlength=nb)
        ends = np.cumsum(counts).tolist()
        seg = seg[order]
        thick = self.config.lane_thickness_px
        for b in np.flatnonzero(counts).tolist():
            idx, colour = self._lane_paint[b]
            img = self._canvas if idx < 0 else out[idx]
            cv2.polylines(img, seg[ends[b] - counts[b]:ends[b]], False, colour, thick,
                          cv2.LINE_8, SHIFT)

    def _draw_lights(self, out, fixed, aabb, scene: _TickScene) -> None:
        """Filled circles at the lane stop lines, coloured by signal class."""
        vis = np.flatnonzero(_overlaps(self.static.stop_box_m, aabb) & (scene.stop_class >= 0))
        if not len(vis):
            return
        radius = int(round(self.config.tl_radius_m / self.config.resolution_m * _ONE))
        centres = _apply_fixed(self.static.stop_center_m[vis], fixed).tolist()
        for cls, (cx, cy) in zip(scene.stop_class[vis].tolist(), centres):
            idx, colour = self._paints[f"tl_{TL_CLASSES[cls]}"]
            img = self._canvas if idx < 0 else out[idx]
            cv2.circle(img, (cx, cy), radius, colour, -1, cv2.LINE_8, SHIFT)

    def _draw_actors(self, out, fixed, near, target_col: int, scene: _TickScene,
                     paints) -> None:
        """Others' boxes oldest tick first, then the target's; near (Th, A) bool. Boxes that
        may overlap another of their tick are filled one by one (an even-odd fill of several
        overlapping boxes would leave holes)."""
        others = near.copy()
        others[:, target_col] = False
        plain = others & ~scene.crowded
        counts = plain.sum(axis=1).tolist()
        boxes = _apply_fixed(scene.corners_m[plain], fixed)  # (M, 4, 2) tick-major
        crowd_t, crowd_a = np.nonzero(others & scene.crowded)
        crowd = _apply_fixed(scene.corners_m[crowd_t, crowd_a], fixed)
        start, c = 0, 0
        crowd_t = crowd_t.tolist()
        for k, n in enumerate(counts):
            idx, colour = paints[0][k]
            img = self._canvas if idx < 0 else out[idx]
            if n:
                cv2.fillPoly(img, boxes[start:start + n], colour, cv2.LINE_8, SHIFT)
                start += n
            while c < len(crowd_t) and crowd_t[c] == k:
                cv2.fillConvexPoly(img, crowd[c], colour, cv2.LINE_8, SHIFT)
                c += 1
        mine = _apply_fixed(scene.corners_m[:, target_col], fixed)  # (Th, 4, 2)
        for k in np.flatnonzero(near[:, target_col]).tolist():
            idx, colour = paints[1][k]
            img = self._canvas if idx < 0 else out[idx]
            cv2.fillConvexPoly(img, mine[k], colour, cv2.LINE_8, SHIFT)


def _overlaps(bbox_m: np.ndarray, aabb) -> np.ndarray:
    """(P,) bool: boxes (P, 4) xmin, ymin, xmax, ymax overlapping the box `aabb`."""
    return ((bbox_m[:, 0] <= aabb[2]) & (bbox_m[:, 2] >= aabb[0])
            & (bbox_m[:, 1] <= aabb[3]) & (bbox_m[:, 3] >= aabb[1]))


def rasterize(hdmap: HDMap, tracks: Tracks, signals: SignalStates, target_ids,
              config: RasterConfig = PAPER) -> RasterBatch:
    """One-shot `Rasterizer(hdmap, config).render(...)`; build a Rasterizer to reuse the map."""
    return Rasterizer(hdmap, config).render(tracks, signals, target_ids)


def colorize(images: np.ndarray, config: RasterConfig) -> np.ndarray:
    """(N, C, n, n) rasters -> (N, n, n, 3) uint8 RGB for display. Learned-colour channels are
    painted in channel order with the RGB palette (lane directions at their bin's hue)."""
    if not config.learned_colors:
        return np.ascontiguousarray(images.transpose(0, 2, 3, 1))
    palette = _learned_palette(config)
    out = np.zeros(images.shape[:1] + images.shape[2:] + (3,), np.uint8)
    for c, name in enumerate(channel_names(config)):
        plane = images[:, c]
        mask = plane > 0
        colour = np.asarray(palette[name], np.float64)
        if name in ("actors", "target"):
            out[mask] = np.round(plane[mask, None] / 255.0 * colour).astype(np.uint8)
        else:
            out[mask] = colour.astype(np.uint8)
    return out


def _learned_palette(config: RasterConfig) -> dict[str, tuple]:
    pal = {"road": ROAD_RGB, "junction": ROAD_RGB, "walkingarea": WALK_RGB,
           "sidewalk": WALK_RGB, "crosswalk": CROSSWALK_RGB,
           "crosswalk_inactive": CROSSWALK_INACTIVE_RGB, "bike_lane": BIKE_LANE_RGB,
           "lane": LANE_CONST_RGB, "actors": OTHER_RGB, "target": TARGET_RGB}
    for k, name in enumerate(LEARNED_LANE_DIRS):
        pal[name] = tuple(int(v) for v in hue_rgb(90.0 * k))
    for name in TL_CLASSES:
        pal[f"tl_{name}"] = TL_RGB[name]
    return pal


if __name__ == "__main__":  # python -m predictor.raster
    import sys

    from predictor.raster_cli import main

    sys.exit(main())
