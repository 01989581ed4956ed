"""The closed-loop run's Rerun recorder: a `metrics.closed_loop.run.Recorder` writing one .rrd."""

from __future__ import annotations

import numpy as np

__all__ = ["RerunRecorder"]


class RerunRecorder:
    """Run-loop recorder writing one Rerun .rrd through `sim.rerun.recorder.ClosedLoopRecorder`: static
    map and route, then per tick the ground-truth actors, the tracks, the ego, the planner's
    latest predictions and the ego's acceleration, on the `sim_time` timeline. `label`: the
    predictions' entity name (world/predictions/{label}; the run's `spec_label`), else the
    predictor's own `name`."""

    def __init__(self, path, *, max_rasters: int = 6, raster_every: int = 10,
                 label: str | None = None):
        self.path = str(path)
        self.label = label
        self._rec = None
        self._rasterizer = None
        self.max_rasters = int(max_rasters)
        self.raster_every = int(raster_every)
        self._ticks = 0

    def on_reset(self, env) -> None:
        from sim.rerun.recorder import ClosedLoopRecorder

        from predictor.raster import PAPER, Rasterizer

        self._rec = ClosedLoopRecorder(self.path, env.hdmap, app_id="vru_closed_loop",
                                       max_rasters=self.max_rasters)
        self._rec.log_route(env.route.xy_m)
        self._rasterizer = Rasterizer(env.hdmap, PAPER)
        self._ticks = 0

    def _rasters(self, env, context, ids, xy_now):
        """PAPER rasters of the predicted VRUs nearest the ego (every `raster_every` ticks)."""
        if self._ticks % self.raster_every or not len(ids):
            return None
        tracks = context.tracks
        live = [i for i, a in enumerate(ids) if a in set(tracks.actor_ids)]
        if not live:
            return None
        d = np.linalg.norm(np.asarray(xy_now)[live] - np.asarray(env.ego.xy_m), axis=-1)
        chosen = [ids[live[k]] for k in np.argsort(d)[:self.max_rasters]]
        cols = tracks.index_of(chosen)
        chosen = [a for a, c in zip(chosen, cols) if tracks.valid[-1, c]]
        if not chosen:
            return None
        batch = self._rasterizer.render(tracks, context.signals, chosen)
        return np.array(chosen, dtype=object), batch.images

    def on_tick(self, env, plan_result, planner) -> None:
        from metrics.scoring.palette import predictor_rgb

        preds, rasters = {}, None
        context = env.prediction_context()
        pred = planner.last_prediction
        name = self.label or planner.predictor.name
        if pred is not None and pred.num:
            preds[name] = (pred.actor_ids.astype(object), pred.xy_m)
            rasters = self._rasters(env, context, list(pred.actor_ids), pred.xy_m[:, 0])
        self._ticks += 1
        self._rec.on_tick(env.t_s, env.tick.actors, tracked=context.tracks,
                          ego_xy_m=tuple(env.ego.xy_m), ego_heading_rad=env.ego.heading_rad,
                          planned_speed_mps=env.ego.speed_mps, predictions=preds,
                          prediction_rgb={name: predictor_rgb(name)}, rasters=rasters,
                          scalars={"ego/accel_mps2": plan_result.accel_mps2})

    def close(self) -> None:
        if self._rec is not None:
            self._rec.close()
