"""The raster palette: RGB colour of every layer, lane-direction hues and traffic-signal classes.

Colours are uint8 (R, G, B) triples in image-array order. Lane centrelines carry their direction
as a fully saturated hue (`hue_rgb`); traffic-light markers are coloured by the class of the
SUMO signal character (`signal_class`): 'r', 's' -> red; 'y', 'Y', 'u', 'o' -> yellow;
'g', 'G' -> green; anything else ('O' off, unknown) -> no marker.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "ROAD_RGB",
    "WALK_RGB",
    "CROSSWALK_RGB",
    "CROSSWALK_INACTIVE_RGB",
    "BIKE_LANE_RGB",
    "LANE_CONST_RGB",
    "TL_RGB",
    "OTHER_RGB",
    "TARGET_RGB",
    "AREA_LAYERS",
    "TL_CLASSES",
    "LEARNED_LANE_DIRS",
    "hue_rgb",
    "signal_class",
]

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
# Learned-colour lane channels: lane direction relative to "image up" binned to 4 quadrants.
LEARNED_LANE_DIRS = ("lane_fwd", "lane_left", "lane_back", "lane_right")


def hue_rgb(hue_deg: np.ndarray | float) -> np.ndarray:
    """(..., 3) uint8 RGB of fully saturated, full-value hues given in degrees."""
    h = (np.mod(np.asarray(hue_deg, dtype=np.float64), 360.0) / 60.0)[..., None]
    k = np.mod(np.array([5.0, 3.0, 1.0]) + h, 6.0)
    rgb = 1.0 - np.clip(np.minimum(k, 4.0 - k), 0.0, 1.0)
    return np.round(255.0 * rgb).astype(np.uint8)


def signal_class(state: np.ndarray) -> np.ndarray:
    """(L,) int8 class of SUMO signal chars: 0 red, 1 yellow, 2 green, -1 no marker."""
    return np.array([_SIGNAL_CLASS.get(str(s), -1) for s in state], dtype=np.int8)
