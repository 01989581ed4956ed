"""The static HD map of a recording, logged once (`static=True`): polygon outlines per layer
(world/map/{layer}), lane centrelines with travel-direction arrows (world/map/centerlines,
.../arrows) and signal stop lines (world/map/stop_lines), in world metres."""

from __future__ import annotations

import numpy as np
import rerun as rr

from sim.hdmap import POLYGON_LAYERS, HDMap
from sim.rerun.recording import MAP_RGB, R_ACTOR, R_LANE, R_MAP

__all__ = ["log_map"]


def _closed(ring: np.ndarray) -> np.ndarray:
    return np.vstack([ring, ring[:1]])


def log_map(rec: rr.RecordingStream, hdmap: HDMap, *, arrows: bool = True,
            arrow_every_m: float = 15.0) -> None:
    """Log the HD map once (static): polygon outlines per layer, centrelines, stop lines and,
    with `arrows`, travel-direction arrows every ~`arrow_every_m` metres of centreline."""
    for order, name in enumerate(POLYGON_LAYERS):
        lay = hdmap.layer(name)
        if lay.num:
            strips = [_closed(lay.polygon(p)) for p in range(lay.num)]
            rec.log(f"world/map/{name}", rr.LineStrips2D(strips, colors=MAP_RGB[name], radii=R_MAP,
                                                         draw_order=float(order)), static=True)
    cl = hdmap.centerlines
    if cl.num:
        rec.log("world/map/centerlines",
                rr.LineStrips2D([cl.line(i) for i in range(cl.num)], colors=MAP_RGB["centerlines"],
                                radii=R_LANE, draw_order=7.0), static=True)
        if arrows:
            origins, vectors = _direction_arrows(hdmap, arrow_every_m)
            if len(origins):
                rec.log("world/map/centerlines/arrows",
                        rr.Arrows2D(origins=origins, vectors=vectors, colors=MAP_RGB["centerlines"],
                                    radii=R_LANE, draw_order=7.5), static=True)
    sl = hdmap.stop_lines
    if sl.num:
        rec.log("world/map/stop_lines",
                rr.LineStrips2D(list(sl.xy_m), colors=MAP_RGB["stop_lines"], radii=R_ACTOR,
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
