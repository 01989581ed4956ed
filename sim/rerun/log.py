"""Rerun logging: one module of `log_*` functions writing a simulation to an `.rrd` file.

Arrays in, Rerun entities out; nothing here knows of models (imports only numpy, rerun, sim.*):
predictions are logged under the names and in the colours their caller gives.
All time-varying data goes on ONE timeline, `sim_time` (seconds, a duration). The static map is
logged once with `static=True`. Everything is logged in the world frame (SUMO metres, x east,
y north); the entity `world` carries one static `Transform3D(scale=(1, -1, 1))` so that Rerun's
2D view (which draws +y downwards, like an image) shows north up. Values read back from the
file are therefore plain world coordinates.

Entity paths
    world/map/{layer}          road, junction, walkingarea, sidewalk, crosswalk, bike_lane outlines
    world/map/centerlines      lane centrelines (+ world/map/centerlines/arrows: travel direction)
    world/map/stop_lines       signal stop lines (lane ends, crosswalk entries)
    world/actors/gt            true boxes (outline + nose line to the front), coloured by type
    world/actors/tracked       tracker boxes; .../history 1 s trails; .../velocity arrows
    world/predictions/{name}   one 6 s line strip per predicted VRU, one entity per predictor;
                               a multimodal one (`log_modes`) one strip per mode, its opacity
                               following the mode's probability (label "id #m p=0.42")
    world/predictions/{name}/spread  the per-point spread of each mode as a band (outline of
                               mean +- spread across the path), fainter than its mode
    world/future               true future of the predicted VRUs (valid steps only, on top)
    world/ego                  the ego box; world/ego/route its route (static)
    rasters/{actor_id}         the predictor input raster of an actor (RGB, HWC)
    metrics/...                scalars (time series), e.g. metrics/ade_m/cv

The per-tick recorder of a closed-loop run built on these functions is
`sim.rerun.recorder.ClosedLoopRecorder`.

Notes: docs/replay.md.

Length: a little over 400 lines, because every entity of the recording (multimodal predictions
with their spread bands included) is written here, so that its paths and styles have one home.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr
import rerun.blueprint as rrb

from sim.geometry import BOX_STRIP, box_points
from sim.hdmap import POLYGON_LAYERS, HDMap
from sim.types import ActorStates, ActorType, MultiModal, Tracks

__all__ = [
    "TIMELINE",
    "TYPE_RGB",
    "MAP_RGB",
    "new_recording",
    "default_blueprint",
    "view_bounds",
    "set_time",
    "box_outlines",
    "log_map",
    "log_actors",
    "log_tracks",
    "log_predictions",
    "log_modes",
    "mode_alpha",
    "spread_bands",
    "log_future",
    "log_ego",
    "log_route",
    "log_rasters",
    "clear_entities",
    "log_scalar",
    "log_series_style",
    "raster_path",
    "read_recording",
]

TIMELINE = "sim_time"

TYPE_RGB = {ActorType.PEDESTRIAN: (230, 80, 80), ActorType.BICYCLE: (80, 160, 230),
            ActorType.VEHICLE: (200, 200, 200), ActorType.EGO: (255, 200, 0)}
MAP_RGB = {"road": (110, 110, 110), "junction": (110, 110, 110), "walkingarea": (80, 80, 130),
           "sidewalk": (80, 80, 130), "crosswalk": (200, 200, 200), "bike_lane": (130, 60, 130),
           "centerlines": (120, 105, 50), "stop_lines": (200, 50, 50)}
FUTURE_RGB = (255, 255, 0)
TRACKED_RGB = (0, 255, 255)
# Line radii in UI points (negative = independent of zoom), so a 0.5 m pedestrian stays visible.
_R_MAP, _R_LANE, _R_ACTOR, _R_TRACK, _R_PRED, _R_FUTURE, _R_ROUTE = (
    rr.components.Radius.ui_points(r) for r in (0.5, 0.4, 1.5, 1.0, 1.5, 0.75, 3.0))


def raster_path(actor_id: str) -> str:
    """Entity path of an actor's raster: `rasters/{escaped id}` (SUMO ids may hold '/', ' ')."""
    return f"rasters/{rr.escape_entity_path_part(str(actor_id))}"


# ----------------------------------------------------------------------------- recording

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


# ----------------------------------------------------------------------------- geometry

def box_outlines(xy_m: np.ndarray, heading_rad: np.ndarray, length_m: np.ndarray,
                 width_m: np.ndarray) -> np.ndarray:
    """(N, 7, 2) world points of each box drawn as one strip: centroid, front-middle ("nose"),
    then the rectangle, so the heading is visible. Inputs (N, 2), (N,), (N,), (N,) metres/rad."""
    xy_m = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    return box_points(xy_m, np.asarray(heading_rad, np.float64).reshape(-1), length_m, width_m,
                      BOX_STRIP)


def _type_colors(actor_type: np.ndarray) -> np.ndarray:
    return np.array([TYPE_RGB.get(int(t), (255, 255, 255)) for t in actor_type],
                    dtype=np.uint8).reshape(-1, 3)


def _closed(ring: np.ndarray) -> np.ndarray:
    return np.vstack([ring, ring[:1]])


# ----------------------------------------------------------------------------- static map

def log_map(rec: rr.RecordingStream, hdmap: HDMap, *, arrows: bool = True,
            arrow_every_m: float = 15.0) -> None:
    """Log the HD map once (static): polygon outlines per layer, centrelines, stop lines and,
    with `arrows`, travel-direction arrows every ~`arrow_every_m` metres of centreline."""
    for order, name in enumerate(POLYGON_LAYERS):
        lay = hdmap.layer(name)
        if lay.num:
            strips = [_closed(lay.polygon(p)) for p in range(lay.num)]
            rec.log(f"world/map/{name}", rr.LineStrips2D(strips, colors=MAP_RGB[name], radii=_R_MAP,
                                                         draw_order=float(order)), static=True)
    cl = hdmap.centerlines
    if cl.num:
        rec.log("world/map/centerlines",
                rr.LineStrips2D([cl.line(i) for i in range(cl.num)], colors=MAP_RGB["centerlines"],
                                radii=_R_LANE, draw_order=7.0), static=True)
        if arrows:
            origins, vectors = _direction_arrows(hdmap, arrow_every_m)
            if len(origins):
                rec.log("world/map/centerlines/arrows",
                        rr.Arrows2D(origins=origins, vectors=vectors, colors=MAP_RGB["centerlines"],
                                    radii=_R_LANE, draw_order=7.5), static=True)
    sl = hdmap.stop_lines
    if sl.num:
        rec.log("world/map/stop_lines",
                rr.LineStrips2D(list(sl.xy_m), colors=MAP_RGB["stop_lines"], radii=_R_ACTOR,
                                labels=[f"{t}:{i}" for t, i in zip(sl.tls_id, sl.link_index)],
                                show_labels=False, draw_order=8.0), static=True)


def _direction_arrows(hdmap: HDMap, every_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(A, 2) origins and (A, 2) 2-m vectors along centreline segments, about every `every_m`."""
    seg, heading = hdmap.centerlines.segments()
    if not len(seg):
        return np.zeros((0, 2)), np.zeros((0, 2))
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    keep = length >= 2.5
    cum = np.cumsum(np.where(keep, length, 0.0))
    pick = keep & (np.floor(cum / every_m) != np.floor((cum - length) / every_m))
    mid = seg[pick].mean(axis=1)
    vec = 2.0 * np.stack([np.cos(heading[pick]), np.sin(heading[pick])], axis=1)
    return mid - vec / 2, vec


# ----------------------------------------------------------------------------- per tick

def log_actors(rec: rr.RecordingStream, t_s: float, actors: ActorStates, *,
               path: str = "world/actors/gt") -> None:
    """Log actor boxes at sim_time `t_s` (s) as outline strips labelled with their ids and
    coloured by ActorType. Raises ValueError if the ActorStates shapes disagree."""
    actors.validate()
    set_time(rec, t_s)
    if actors.num == 0:
        rec.log(path, rr.Clear(recursive=False))
        return
    strips = box_outlines(actors.xy_m, actors.heading_rad, actors.length_m, actors.width_m)
    rec.log(path, rr.LineStrips2D(list(strips), colors=_type_colors(actors.actor_type),
                                  radii=_R_ACTOR, labels=[str(a) for a in actors.actor_ids],
                                  show_labels=False, draw_order=20.0))


def log_tracks(rec: rr.RecordingStream, t_s: float, tracks: Tracks, *,
               path: str = "world/actors/tracked") -> None:
    """Log the tracker's estimates at the window's last tick: boxes (path), 1 s trails of the
    valid history (path/history) and velocity arrows 1 s long (path/velocity).
    Raises ValueError if the Tracks shapes disagree."""
    tracks.validate()
    set_time(rec, t_s)
    now = tracks.valid[-1] if tracks.num_ticks else np.zeros(0, bool)
    cols = np.flatnonzero(now)
    if not len(cols):
        rec.log(path, rr.Clear(recursive=True))
        return
    xy, hdg = tracks.xy_m[-1, cols], tracks.heading_rad[-1, cols]
    strips = box_outlines(xy, hdg, tracks.length_m[cols], tracks.width_m[cols])
    rec.log(path, rr.LineStrips2D(list(strips), colors=TRACKED_RGB, radii=_R_TRACK,
                                  labels=[str(a) for a in tracks.actor_ids[cols]],
                                  show_labels=False, draw_order=21.0))
    trails = [tracks.xy_m[tracks.valid[:, c], c] for c in cols]
    trails = [t for t in trails if len(t) >= 2]
    if trails:
        rec.log(f"{path}/history", rr.LineStrips2D(trails, colors=TRACKED_RGB, radii=_R_MAP,
                                                   draw_order=21.0))
    else:
        rec.log(f"{path}/history", rr.Clear(recursive=False))
    rec.log(f"{path}/velocity", rr.Arrows2D(origins=xy, vectors=tracks.vel_mps[-1, cols],
                                            colors=TRACKED_RGB, radii=_R_MAP, draw_order=21.0))


def log_predictions(rec: rr.RecordingStream, t_s: float, predictor_name: str, actor_ids,
                    xy_m: np.ndarray, *, rgb: tuple[int, int, int],
                    start_xy_m: np.ndarray | None = None) -> None:
    """Log one predictor's trajectories to world/predictions/{predictor_name} in colour `rgb`
    (0..255): one strip per actor through its (H, 2) world points; `start_xy_m` (K, 2), when
    given, is prepended so the strip starts at the actor. Raises ValueError if xy_m is not
    (K, H, 2) for K ids."""
    ids = [str(a) for a in actor_ids]
    xy_m = np.asarray(xy_m, dtype=np.float64)
    if xy_m.ndim != 3 or xy_m.shape[0] != len(ids) or xy_m.shape[2] != 2:
        raise ValueError(f"log_predictions({predictor_name}): xy_m shape {xy_m.shape}, "
                         f"expected ({len(ids)}, H, 2)")
    set_time(rec, t_s)
    path = f"world/predictions/{rr.escape_entity_path_part(predictor_name)}"
    if not ids:
        rec.log(path, rr.Clear(recursive=False))
        return
    if start_xy_m is not None:
        xy_m = np.concatenate([np.asarray(start_xy_m, np.float64).reshape(-1, 1, 2), xy_m], axis=1)
    rec.log(path, rr.LineStrips2D(list(xy_m), colors=tuple(rgb), radii=_R_PRED,
                                  labels=ids, show_labels=False, draw_order=30.0))


def mode_alpha(prob) -> np.ndarray:
    """Opacity (0..255 uint8) of modes of probability `prob`: 40 + 215 p, so a certain mode is
    opaque and an unlikely one faint but still visible; monotone in p."""
    p = np.clip(np.asarray(prob, dtype=np.float64), 0.0, 1.0)
    return np.round(40.0 + 215.0 * p).astype(np.uint8)


def spread_bands(xy_m: np.ndarray, spread_m: np.ndarray) -> np.ndarray:
    """(N, 2H + 1, 2) closed outlines of bands mean +- spread across each path: the left edge
    forward, the right edge back, closed. xy_m (N, H, 2) world metres, spread_m (N, H) metres.
    The across direction at a point is the normal of the path's local direction (central
    differences; (0, 1) where the path stands still)."""
    xy_m = np.asarray(xy_m, dtype=np.float64)
    spread_m = np.asarray(spread_m, dtype=np.float64)
    if xy_m.ndim != 3 or spread_m.shape != xy_m.shape[:2] or xy_m.shape[1] < 2:
        raise ValueError(f"spread_bands: xy_m {xy_m.shape} must be (N, H>=2, 2) and spread_m "
                         f"{spread_m.shape} (N, H)")
    d = np.gradient(xy_m, axis=1)  # (N, H, 2)
    n = np.linalg.norm(d, axis=-1, keepdims=True)
    normal = np.where(n > 1e-9, np.stack([-d[..., 1], d[..., 0]], -1) / np.maximum(n, 1e-9),
                      np.array([0.0, 1.0]))
    left = xy_m + normal * spread_m[..., None]
    right = xy_m - normal * spread_m[..., None]
    return np.concatenate([left, right[:, ::-1], left[:, :1]], axis=1)


def log_modes(rec: rr.RecordingStream, t_s: float, predictor_name: str, actor_ids,
              modes: MultiModal, *, rgb: tuple[int, int, int],
              start_xy_m: np.ndarray | None = None) -> None:
    """Log a multimodal prediction to world/predictions/{predictor_name}: one strip per (actor,
    mode) in colour `rgb` with opacity `mode_alpha(prob)`, labelled "id #m p=0.42"; with spreads,
    their bands (`spread_bands`, mean +- spread) to .../spread at a third of the mode's opacity
    (cleared when there are none). `start_xy_m` (K, 2) as in `log_predictions`. Raises
    ValueError if `modes` is malformed or not about len(actor_ids) actors."""
    ids = [str(a) for a in actor_ids]
    modes.validate()
    if modes.num != len(ids):
        raise ValueError(f"log_modes({predictor_name}): {modes.num} predictions for {len(ids)} ids")
    set_time(rec, t_s)
    path = f"world/predictions/{rr.escape_entity_path_part(predictor_name)}"
    k, m = modes.prob.shape
    if not ids:
        rec.log(path, rr.Clear(recursive=True))
        return
    xy = modes.xy_m.reshape(k * m, -1, 2)
    if start_xy_m is not None:
        start = np.repeat(np.asarray(start_xy_m, np.float64).reshape(-1, 2), m, axis=0)
        xy = np.concatenate([start[:, None], xy], axis=1)
    alpha = mode_alpha(modes.prob.reshape(-1))
    rgba = np.concatenate([np.tile(np.asarray(rgb, np.uint8), (k * m, 1)), alpha[:, None]], 1)
    labels = [f"{a} #{j} p={modes.prob[i, j]:.2f}" for i, a in enumerate(ids) for j in range(m)]
    rec.log(path, rr.LineStrips2D(list(xy), colors=rgba, radii=_R_PRED, labels=labels,
                                  show_labels=False, draw_order=30.0))
    if modes.spread_m is None:
        rec.log(f"{path}/spread", rr.Clear(recursive=False))
        return
    bands = spread_bands(modes.xy_m.reshape(k * m, -1, 2), modes.spread_m.reshape(k * m, -1))
    band_rgba = rgba.copy()
    band_rgba[:, 3] = (alpha.astype(np.int64) // 3).astype(np.uint8)
    rec.log(f"{path}/spread", rr.LineStrips2D(list(bands), colors=band_rgba, radii=_R_FUTURE,
                                              labels=labels, show_labels=False, draw_order=29.0))


def log_future(rec: rr.RecordingStream, t_s: float, actor_ids, xy_m: np.ndarray,
               valid: np.ndarray, *, path: str = "world/future") -> None:
    """Log the true future (K, H, 2) world metres, drawing only the `valid` (K, H) steps; actors
    with fewer than two valid steps are left out. Raises ValueError on mismatched shapes."""
    ids = [str(a) for a in actor_ids]
    xy_m, valid = np.asarray(xy_m, np.float64), np.asarray(valid, bool)
    if xy_m.shape[:1] != (len(ids),) or valid.shape != xy_m.shape[:2]:
        raise ValueError(f"log_future: xy_m {xy_m.shape} / valid {valid.shape} for {len(ids)} ids")
    set_time(rec, t_s)
    keep = [(a, xy_m[k, valid[k]]) for k, a in enumerate(ids) if valid[k].sum() >= 2]
    if not keep:
        rec.log(path, rr.Clear(recursive=False))
        return
    rec.log(path, rr.LineStrips2D([s for _, s in keep], colors=FUTURE_RGB, radii=_R_FUTURE,
                                  labels=[a for a, _ in keep], show_labels=False, draw_order=31.0))


def log_ego(rec: rr.RecordingStream, t_s: float, xy_m, heading_rad: float,
            planned_speed_mps: float, *, length_m: float = 4.5, width_m: float = 1.8) -> None:
    """Log the ego box to world/ego (labelled with its planned speed) and the planned speed
    (m/s) to metrics/ego/planned_speed_mps."""
    set_time(rec, t_s)
    strip = box_outlines(np.reshape(xy_m, (1, 2)), np.array([heading_rad], np.float64),
                         np.array([length_m]), np.array([width_m]))
    rec.log("world/ego", rr.LineStrips2D(list(strip), colors=TYPE_RGB[ActorType.EGO],
                                         radii=_R_ACTOR,
                                         labels=[f"ego {planned_speed_mps:.1f} m/s"],
                                         draw_order=25.0))
    rec.log("metrics/ego/planned_speed_mps", rr.Scalars(float(planned_speed_mps)))


def log_route(rec: rr.RecordingStream, xy_m: np.ndarray) -> None:
    """Log the ego route (R, 2) world metres once (static) to world/ego/route."""
    rec.log("world/ego/route", rr.LineStrips2D([np.asarray(xy_m, np.float64).reshape(-1, 2)],
                                               colors=(255, 200, 0, 110), radii=_R_ROUTE,
                                               draw_order=6.0), static=True)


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
