"""Display of rasters: learned-colour channel stacks painted with the RGB palette."""

from __future__ import annotations

import numpy as np

from predictor.raster.config import RasterConfig, channel_names
from predictor.raster.palette import (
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

__all__ = ["colorize"]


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
