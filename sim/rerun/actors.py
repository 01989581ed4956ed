"""Actors of a recording at each tick, in world metres: true boxes (world/actors/gt), tracker
boxes with 1 s trails and velocity arrows (world/actors/tracked), and the ego with its planned
speed (world/ego) and static route (world/ego/route). A box is one strip: centroid, nose, then
the rectangle, so the heading shows."""

from __future__ import annotations

import numpy as np
import rerun as rr

from sim.geometry import BOX_STRIP, box_points
from sim.rerun.recording import R_ACTOR, R_MAP, R_ROUTE, R_TRACK, TRACKED_RGB, TYPE_RGB, set_time
from sim.types import ActorStates, ActorType, Tracks

__all__ = ["box_outlines", "log_actors", "log_tracks", "log_ego", "log_route"]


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
                                  radii=R_ACTOR, labels=[str(a) for a in actors.actor_ids],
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
    rec.log(path, rr.LineStrips2D(list(strips), colors=TRACKED_RGB, radii=R_TRACK,
                                  labels=[str(a) for a in tracks.actor_ids[cols]],
                                  show_labels=False, draw_order=21.0))
    trails = [tracks.xy_m[tracks.valid[:, c], c] for c in cols]
    trails = [t for t in trails if len(t) >= 2]
    if trails:
        rec.log(f"{path}/history", rr.LineStrips2D(trails, colors=TRACKED_RGB, radii=R_MAP,
                                                   draw_order=21.0))
    else:
        rec.log(f"{path}/history", rr.Clear(recursive=False))
    rec.log(f"{path}/velocity", rr.Arrows2D(origins=xy, vectors=tracks.vel_mps[-1, cols],
                                            colors=TRACKED_RGB, radii=R_MAP, draw_order=21.0))


def log_ego(rec: rr.RecordingStream, t_s: float, xy_m, heading_rad: float,
            planned_speed_mps: float, *, length_m: float = 4.5, width_m: float = 1.8) -> None:
    """Log the ego box to world/ego (labelled with its planned speed) and the planned speed
    (m/s) to metrics/ego/planned_speed_mps."""
    set_time(rec, t_s)
    strip = box_outlines(np.reshape(xy_m, (1, 2)), np.array([heading_rad], np.float64),
                         np.array([length_m]), np.array([width_m]))
    rec.log("world/ego", rr.LineStrips2D(list(strip), colors=TYPE_RGB[ActorType.EGO],
                                         radii=R_ACTOR,
                                         labels=[f"ego {planned_speed_mps:.1f} m/s"],
                                         draw_order=25.0))
    rec.log("metrics/ego/planned_speed_mps", rr.Scalars(float(planned_speed_mps)))


def log_route(rec: rr.RecordingStream, xy_m: np.ndarray) -> None:
    """Log the ego route (R, 2) world metres once (static) to world/ego/route."""
    rec.log("world/ego/route", rr.LineStrips2D([np.asarray(xy_m, np.float64).reshape(-1, 2)],
                                               colors=(255, 200, 0, 110), radii=R_ROUTE,
                                               draw_order=6.0), static=True)
