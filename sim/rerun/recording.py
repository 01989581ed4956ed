"""The recording itself: the stream and its file, the viewer layout, the one timeline, the colours
and line radii every entity uses, and the entities that are not map, actors or predictions
(rasters, scalar time series, clears), plus reading a file back.

All time-varying data goes on ONE timeline, `sim_time` (seconds, a duration). The entity `world`
carries one static `Transform3D(scale=(1, -1, 1))` so that Rerun's 2D view (which draws +y
downwards, like an image) shows north up; values read back are plain world coordinates.
Entity paths: the `sim.rerun` package docstring.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from sim.types import ActorType

__all__ = ["TIMELINE", "TYPE_RGB", "MAP_RGB", "FUTURE_RGB", "TRACKED_RGB", "raster_path",
           "default_blueprint", "view_bounds", "new_recording", "set_time", "log_rasters",
           "log_series_style", "clear_entities", "log_scalar", "read_recording"]

TIMELINE = "sim_time"

TYPE_RGB = {ActorType.PEDESTRIAN: (230, 80, 80), ActorType.BICYCLE: (80, 160, 230),
            ActorType.VEHICLE: (200, 200, 200), ActorType.EGO: (255, 200, 0)}
MAP_RGB = {"road": (110, 110, 110), "junction": (110, 110, 110), "walkingarea": (80, 80, 130),
           "sidewalk": (80, 80, 130), "crosswalk": (200, 200, 200), "bike_lane": (130, 60, 130),
           "centerlines": (120, 105, 50), "stop_lines": (200, 50, 50)}
FUTURE_RGB = (255, 255, 0)
TRACKED_RGB = (0, 255, 255)
# Line radii (R_*) in UI points (negative = independent of zoom), so that a 0.5 m pedestrian
# stays visible.
R_MAP, R_LANE, R_ACTOR, R_TRACK, R_PRED, R_FUTURE, R_ROUTE = (
    rr.components.Radius.ui_points(r) for r in (0.5, 0.4, 1.5, 1.0, 1.5, 0.75, 3.0))


def raster_path(actor_id: str) -> str:
    """Entity path of an actor's raster: `rasters/{escaped id}` (SUMO ids may hold '/', ' ')."""
    return f"rasters/{rr.escape_entity_path_part(str(actor_id))}"


def default_blueprint(raster_ids=(), *, max_rasters: int = 6,
                      bounds_m: tuple[float, float, float, float] | None = None) -> rrb.Blueprint:
    """Viewer layout: the top view of `world` (left); on the right a grid of raster views (one
    per id, at most `max_rasters`; a single `rasters` view when none are given), a plot of the
    displacement errors (metrics/ade_m, metrics/fde_m) and one of the other metrics.

    bounds_m: optional (xmin, ymin, xmax, ymax) world metres the top view opens on.
    """
    bounds = None
    if bounds_m is not None:
        x0, y0, x1, y1 = bounds_m
        bounds = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])  # y flipped by `world`
    top = rrb.Spatial2DView(name="top view", origin="/", contents="/world/**", visual_bounds=bounds,
                            background=(25, 25, 30))
    ids = list(dict.fromkeys(str(i) for i in raster_ids))[:max_rasters]
    raster_views = [rrb.Spatial2DView(name=i, origin=raster_path(i)) for i in ids] or \
        [rrb.Spatial2DView(name="rasters", origin="rasters")]
    errors = rrb.TimeSeriesView(name="ADE / FDE (m)", origin="metrics",
                                contents=["+ $origin/ade_m/**", "+ $origin/fde_m/**"])
    other = rrb.TimeSeriesView(name="metrics", origin="metrics", contents=[
        "+ $origin/**", "- $origin/ade_m/**", "- $origin/fde_m/**"])
    right = rrb.Vertical(rrb.Grid(*raster_views, name="rasters"), errors, other,
                         row_shares=[3, 2, 2])
    return rrb.Blueprint(rrb.Horizontal(top, right, column_shares=[3, 2]),
                         rrb.TimePanel(timeline=TIMELINE),
                         rrb.BlueprintPanel(state="collapsed"),
                         rrb.SelectionPanel(state="collapsed"))


def view_bounds(center_xy_m, radius_m: float) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of a square of half-side radius_m around a (2,) world point."""
    x, y = (float(v) for v in np.reshape(center_xy_m, 2))
    return (x - radius_m, y - radius_m, x + radius_m, y + radius_m)


def new_recording(app_id: str, *, path: str | Path,
                  blueprint: rrb.Blueprint | None = None) -> rr.RecordingStream:
    """A recording stream saving to `path` (an .rrd file) with `blueprint` (default_blueprint())
    as its default layout, and the static y-flip of `world` logged.

    Raises FileNotFoundError if the folder of `path` does not exist.
    """
    path = Path(path)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{path}: folder {path.parent} does not exist")
    rec = rr.RecordingStream(app_id)
    rec.set_log_time_enabled(False)  # `sim_time` is the only timeline
    rec.set_log_tick_enabled(False)
    rec.save(path, default_blueprint=blueprint if blueprint is not None else default_blueprint())
    rec.log("world", rr.Transform3D(scale=[1.0, -1.0, 1.0]), static=True)
    return rec


def set_time(rec: rr.RecordingStream, t_s: float) -> None:
    """Set the `sim_time` timeline (seconds) for the next log calls."""
    rec.set_time(TIMELINE, duration=float(t_s))


def log_rasters(rec: rr.RecordingStream, t_s: float, actor_ids, images: np.ndarray) -> None:
    """Log each actor's raster to rasters/{id} as an RGB image (the (N, 3, n, n) uint8 CHW input
    becomes HWC). Raises ValueError if images is not (N, 3, H, W) uint8 for N ids."""
    ids = [str(a) for a in actor_ids]
    images = np.asarray(images)
    if images.ndim != 4 or images.shape[:2] != (len(ids), 3) or images.dtype != np.uint8:
        raise ValueError(f"log_rasters: images {images.shape} {images.dtype}, "
                         f"expected ({len(ids)}, 3, n, n) uint8")
    set_time(rec, t_s)
    for a, img in zip(ids, images):
        rec.log(raster_path(a), rr.Image(np.ascontiguousarray(img.transpose(1, 2, 0))))


def log_series_style(rec: rr.RecordingStream, path: str, *, name: str,
                     color: tuple[int, int, int] | None = None) -> None:
    """Name (and colour) the time series at metrics/`path` once (static), so plot legends read
    e.g. "ADE cv" instead of the last path component."""
    path = path if path.startswith("metrics/") else f"metrics/{path.lstrip('/')}"
    rec.log(path, rr.SeriesLines(names=name, colors=color), static=True)


def clear_entities(rec: rr.RecordingStream, t_s: float, paths) -> None:
    """Clear the given entity paths from `t_s` on (e.g. rasters of actors that left the focus)."""
    set_time(rec, t_s)
    for p in paths:
        rec.log(p, rr.Clear(recursive=False))


def log_scalar(rec: rr.RecordingStream, t_s: float, path: str, value: float) -> None:
    """Log one scalar time-series value under metrics/ (`path` may include the prefix).
    NaN values are skipped (a gap in the plot, not a point)."""
    value = float(value)
    if not np.isfinite(value):
        return
    set_time(rec, t_s)
    path = path if path.startswith("metrics/") else f"metrics/{path.lstrip('/')}"
    rec.log(path, rr.Scalars(value))


def read_recording(path: str | Path) -> dict[str, list]:
    """Read the first recording of an .rrd back: {entity path ("/world/actors/gt"): [one
    pyarrow.RecordBatch per chunk, columns such as "sim_time", "LineStrips2D:strips"]}.
    Raises ValueError (from rerun) if the file is missing or holds no recording."""
    out: dict[str, list] = {}
    for chunk in rr.chunk.RrdReader(str(path)).stream().to_chunks():
        out.setdefault(chunk.entity_path, []).append(chunk.to_record_batch())
    return out
