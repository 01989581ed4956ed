"""How to rasterize: `RasterConfig`, the paper's presets and the channel layout they produce.

Sizes in pixels, distances in metres. The PAPER preset is the geometry of Chou et al. 2020:
300 x 300 px at 0.2 m/px (60 m of view), heading up, target centroid 50 px above the bottom edge.
"""

from __future__ import annotations

import dataclasses

from predictor.raster.palette import LEARNED_LANE_DIRS, TL_CLASSES
from sim.types import DT_S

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
    "channel_names",
    "num_channels",
]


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
    radius. min_box_px: every actor box is drawn at least this many pixels long and wide (its
    metric size is enlarged to min_box_px * resolution_m; 0 = true size). min_tl_px: a
    traffic-light marker is drawn at least this many pixels across (radius >= min_tl_px / 2;
    0 = true size). Both exist for small CPU rasters (docs/raster.md, "Small rasters").
    Raises ValueError on inconsistent fields.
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
    min_box_px: float = 0.0
    min_tl_px: float = 0.0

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
        if not (self.min_box_px >= 0 and self.min_tl_px >= 0):
            raise ValueError("RasterConfig: min_box_px and min_tl_px must be >= 0")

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


def training_config(preset: str, size_px: int | None = None, *, min_box_px: float = 0.0,
                    min_tl_px: float = 0.0) -> RasterConfig:
    """The raster config of a training run: preset `preset` (`get_preset`), `scaled` to `size_px`
    (None: the preset's size) with the minimum drawn sizes. Raises KeyError / ValueError."""
    rc = get_preset(preset)
    rc = scaled(rc, int(size_px)) if size_px else rc
    if min_box_px or min_tl_px:
        rc = dataclasses.replace(rc, min_box_px=float(min_box_px), min_tl_px=float(min_tl_px))
    return rc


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
