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

Modules: `config` (RasterConfig, presets, channel layout), `palette` (colours, hues, signal
classes), `transforms` (world <-> pixel), `static_map` (the tiled map, prepared once per map),
`scene` (per-tick actor boxes and signals), `rasterizer` (Rasterizer, RasterBatch), `display`
(colorize). CLI: `python -m predictor.raster --help` (`__main__`). Notes: docs/raster.md.
"""

from predictor.raster.config import (
    LEARNED_COLORS,
    NO_LANE_HEADING,
    NO_ROTATION,
    NO_TRAFFIC_LIGHTS,
    PAPER,
    RASTER_PRESETS,
    RES_0_1,
    RES_0_3,
    RasterConfig,
    channel_names,
    get_preset,
    num_channels,
    scaled,
    training_config,
)
from predictor.raster.display import colorize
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
    signal_class,
)
from predictor.raster.rasterizer import RasterBatch, Rasterizer, rasterize
from predictor.raster.transforms import raster_from_world, world_to_raster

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
    "training_config",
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
]
