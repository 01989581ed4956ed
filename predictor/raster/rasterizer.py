"""`Rasterizer`: draws the bird's-eye rasters of many targets at one tick on one HD map.

Layers are painted one over another, large areas first and fine detail last (see the package
docstring); the RGB canvas is drawn with cv2 in fixed-point pixels and split into channels, the
learned-colour images are drawn channel by channel. Lane segments are grouped by hue bin into one
cv2.polylines call per bin.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np

from predictor.raster.config import PAPER, RasterConfig, channel_names, num_channels
from predictor.raster.palette import (
    AREA_LAYERS,
    BIKE_LANE_RGB,
    CROSSWALK_INACTIVE_RGB,
    CROSSWALK_RGB,
    LANE_CONST_RGB,
    LEARNED_LANE_DIRS,
    OTHER_RGB,
    ROAD_RGB,
    TARGET_RGB,
    TL_CLASSES,
    TL_RGB,
    WALK_RGB,
    hue_rgb,
)
from predictor.raster.scene import TickScene
from predictor.raster.static_map import StaticMap
from predictor.raster.transforms import (
    FIXED_ONE,
    SHIFT,
    apply_fixed,
    raster_from_world,
    world_to_raster,
)
from sim.hdmap import HDMap
from sim.types import SignalStates, Tracks, wrap_angle

__all__ = ["RasterBatch", "Rasterizer", "rasterize"]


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
        stop_r = max(config.tl_radius_m, config.min_tl_px / 2.0 * config.resolution_m)
        self.static = StaticMap.build(hdmap, max(10.0, config.field_of_view_m / 4), groups, stop_r)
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
        scene = TickScene.build(tracks, signals, cfg, self.static)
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
        fixed = mat[:2] * FIXED_ONE  # (2, 3) world -> fixed-point pixel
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

    def _draw_crosswalks(self, out, fixed, aabb, scene: TickScene) -> None:
        """Crosswalk polygons: one fill for the normal, one for the inactive (green) ones."""
        polys, bbox, _, _ = self.static.crosswalks
        vis = np.flatnonzero(_overlaps(bbox, aabb)).tolist() if len(polys) else []
        if not vis:
            return
        inactive = (scene.cw_inactive & self.config.traffic_lights).tolist()
        rings = [apply_fixed(polys[p], fixed) for p in vis]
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
        seg = apply_fixed(seg_m, fixed)  # (M, 2, 2)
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

    def _draw_lights(self, out, fixed, aabb, scene: TickScene) -> None:
        """Filled circles at the lane stop lines, coloured by signal class."""
        vis = np.flatnonzero(_overlaps(self.static.stop_box_m, aabb) & (scene.stop_class >= 0))
        if not len(vis):
            return
        cfg = self.config
        radius_px = max(cfg.tl_radius_m / cfg.resolution_m, cfg.min_tl_px / 2.0)
        radius = int(round(radius_px * FIXED_ONE))
        centres = apply_fixed(self.static.stop_center_m[vis], fixed).tolist()
        for cls, (cx, cy) in zip(scene.stop_class[vis].tolist(), centres):
            idx, colour = self._paints[f"tl_{TL_CLASSES[cls]}"]
            img = self._canvas if idx < 0 else out[idx]
            cv2.circle(img, (cx, cy), radius, colour, -1, cv2.LINE_8, SHIFT)

    def _draw_actors(self, out, fixed, near, target_col: int, scene: TickScene,
                     paints) -> None:
        """Others' boxes oldest tick first, then the target's; near (Th, A) bool. Boxes that
        may overlap another of their tick are filled one by one (an even-odd fill of several
        overlapping boxes would leave holes)."""
        others = near.copy()
        others[:, target_col] = False
        plain = others & ~scene.crowded
        counts = plain.sum(axis=1).tolist()
        boxes = apply_fixed(scene.corners_m[plain], fixed)  # (M, 4, 2) tick-major
        crowd_t, crowd_a = np.nonzero(others & scene.crowded)
        crowd = apply_fixed(scene.corners_m[crowd_t, crowd_a], fixed)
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
        mine = apply_fixed(scene.corners_m[:, target_col], fixed)  # (Th, 4, 2)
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
