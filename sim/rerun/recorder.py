"""A per-tick Rerun recorder for closed-loop runs, built on the `sim.rerun` `log_*` functions.

Closed-loop API (`ClosedLoopRecorder`), for a runner that calls it once per tick:

    rec = ClosedLoopRecorder(path, hdmap, app_id="vru_closed_loop")   # writes path (.rrd)
    rec.log_route(route_xy_m)                                          # optional, static
    for each tick:
        rec.on_tick(t_s, actors,                     # ActorStates, ground truth
                    tracked=tracks,                  # Tracks window or None
                    ego_xy_m=(x, y), ego_heading_rad=h, planned_speed_mps=v,
                    predictions={"fmnet": (ids, xy_m)},   # (K,) ids, (K, 60, 2) world xy
                    prediction_rgb={"fmnet": (0, 230, 120)},  # a colour per predictions name
                    rasters=(ids, images),           # optional, (N, 3, n, n) uint8
                    scalars={"ego/accel_mps2": a})   # logged under metrics/
    rec.close()                                      # or use it as a context manager

Notes: docs/replay.md.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim.hdmap import HDMap
from sim.rerun.actors import log_actors, log_ego, log_route, log_tracks
from sim.rerun.predictions import log_predictions
from sim.rerun.recording import (clear_entities, default_blueprint, log_rasters, log_scalar,
                                 new_recording, raster_path)
from sim.rerun.static_map import log_map
from sim.types import ActorStates, Tracks

__all__ = ["ClosedLoopRecorder"]


class ClosedLoopRecorder:
    """Per-tick recorder for a closed-loop run (API in the module docstring).

    Writes `path` (.rrd) with the map logged once. Rasters of actors that are no longer passed
    are cleared; on close the blueprint is re-sent with the raster ids seen (first `max_rasters`).
    Raises FileNotFoundError if the folder of `path` does not exist.
    """

    def __init__(self, path: str | Path, hdmap: HDMap, *, app_id: str = "vru_closed_loop",
                 max_rasters: int = 6):
        self.path = Path(path)
        self._bounds = hdmap.bounds_m
        self._max_rasters = max_rasters
        self.rec = new_recording(app_id, path=self.path,
                                 blueprint=default_blueprint(bounds_m=self._bounds))
        log_map(self.rec, hdmap)
        self._raster_ids: list[str] = []
        self._shown: set[str] = set()
        self._closed = False

    def log_route(self, xy_m: np.ndarray) -> None:
        """Log the ego route (R, 2) world metres once."""
        log_route(self.rec, xy_m)

    def on_tick(self, t_s: float, actors: ActorStates, tracked: Tracks | None = None, *,
                ego_xy_m=None, ego_heading_rad: float = 0.0,
                planned_speed_mps: float = float("nan"),
                predictions: dict | None = None, prediction_rgb: dict | None = None,
                rasters: tuple | None = None, scalars: dict | None = None) -> None:
        """Log one tick at sim_time `t_s` (s). predictions: {name: (ids (K,), xy_m (K, H, 2))},
        drawn in prediction_rgb[name] (0..255 RGB; KeyError if a name has none); rasters:
        (ids (N,), images (N, 3, n, n) uint8); scalars: {path under metrics/: value}."""
        log_actors(self.rec, t_s, actors)
        if tracked is not None:
            log_tracks(self.rec, t_s, tracked)
        if ego_xy_m is not None:
            log_ego(self.rec, t_s, ego_xy_m, ego_heading_rad, planned_speed_mps)
        for name, (ids, xy) in (predictions or {}).items():
            log_predictions(self.rec, t_s, name, ids, xy, rgb=(prediction_rgb or {})[name])
        if rasters is not None:
            self._log_rasters(t_s, *rasters)
        for path, value in (scalars or {}).items():
            log_scalar(self.rec, t_s, path, value)

    def _log_rasters(self, t_s: float, ids, images) -> None:
        ids = [str(a) for a in ids]
        log_rasters(self.rec, t_s, ids, images)
        gone = self._shown - set(ids)
        clear_entities(self.rec, t_s, [raster_path(a) for a in sorted(gone)])
        self._shown = set(ids)
        self._raster_ids.extend(a for a in ids if a not in self._raster_ids)

    def close(self) -> None:
        """Send the final blueprint and flush the file (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.rec.send_blueprint(default_blueprint(self._raster_ids, max_rasters=self._max_rasters,
                                                  bounds_m=self._bounds))
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self) -> "ClosedLoopRecorder":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
