"""`python -m metrics.replay`: write a Rerun recording (.rrd) of one generated shard with every
predictor's output, for looking at predictions against the truth.

Per tick of the chosen frame range: true boxes (world/actors/gt), tracked estimates
(world/actors/tracked), the ego if the shard has one (world/ego). Every `--every` frames: each
predictor's 6 s trajectories for the VRUs tracked within `--radius` metres of the focus
(world/predictions/{name}), their true future (world/future), the rasters of the
`--max-rasters` VRUs nearest the focus (rasters/{id}) and, per predictor, ADE / FDE over the
predictions whose 6 s future is complete and the predict latency (metrics/...). The focus is the
ego when the shard has one, else the centre of the map. Open the file with `rerun PATH.rrd`.

Bad input (unknown shard, bad predictor spec, unknown raster preset, missing or unwritable --rrd
place, frame range outside the shard) is reported as one line with exit status 2, before anything is
written. Notes: docs/replay.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import numpy as np

from sim.common.errors import describe, one_line
from sim.common.outputs import OutputError, atomic_path, check_out_file
from sim.types import ActorStates, ActorType

__all__ = ["ReplayConfig", "ReplayError", "replay", "build_parser", "main"]


class ReplayError(ValueError):
    """Bad replay input; printed as one line by the CLI."""


@dataclasses.dataclass(frozen=True)
class ReplayConfig:
    """What to replay. frames: ticks to log from start_frame (None = to the end of the shard);
    every: frames between prediction ticks; radius_m: VRUs predicted within this distance of the
    focus (<= 0: all); max_rasters: rasters logged per prediction tick."""

    data_dir: Path
    shard: str
    rrd: Path
    predictors: tuple[str, ...] = ("cv", "ukf")
    start_frame: int | None = None
    frames: int | None = None
    every: int = 10
    radius_m: float = 50.0
    raster_preset: str = "paper"
    max_rasters: int = 6

    def __post_init__(self):
        if self.every < 1:
            raise ReplayError(f"--every: {self.every} < 1")
        if not math.isfinite(self.radius_m):
            raise ReplayError(f"--radius must be a finite number of metres (<= 0: every VRU), "
                              f"got {self.radius_m}")
        if self.frames is not None and self.frames < 1:
            raise ReplayError(f"--frames: {self.frames} < 1")
        if self.max_rasters < 0:
            raise ReplayError(f"--max-rasters: {self.max_rasters} < 0")
        if not self.predictors:
            raise ReplayError("--predictors: give at least one predictor")


# ----------------------------------------------------------------------------- input checks

def _make_predictors(specs) -> dict:
    """{entity name: predictor} (`predictor.predictors.make_predictors`: the name is the spec's
    label, its NAME or LABEL of "LABEL@SPEC", a label given twice is refused); raises
    ReplayError (one line)."""
    from predictor.predictors import PredictorSpecError, make_predictors

    try:
        return make_predictors(specs)
    except PredictorSpecError as e:
        raise ReplayError(f"--predictors: {e}") from None


def _open_shard(cfg: ReplayConfig):
    from sim.dataset import ShardError, open_shard

    try:
        return open_shard(cfg.data_dir, cfg.shard)
    except ShardError as e:
        raise ReplayError(f"--shard: {e}") from None


def _frame_range(cfg: ReplayConfig, shard) -> np.ndarray:
    frames = shard.frames
    if not len(frames):
        raise ReplayError(f"--shard {cfg.shard}: no frames")
    start = int(frames[0]) if cfg.start_frame is None else int(cfg.start_frame)
    if not frames[0] <= start <= frames[-1]:
        raise ReplayError(f"--start-frame: {start} outside the shard's frames "
                          f"{frames[0]}..{frames[-1]}")
    sel = frames[frames >= start]
    return sel[:cfg.frames] if cfg.frames is not None else sel


def _check_inputs(cfg: ReplayConfig):
    """Everything that can be wrong, checked before the .rrd is created."""
    from predictor.raster import Rasterizer, get_preset

    try:
        preset = get_preset(cfg.raster_preset)
    except KeyError as e:
        raise ReplayError(f"--raster-preset: {e.args[0]}") from None
    if not Path(cfg.rrd).parent.is_dir():
        raise ReplayError(f"--rrd: folder {Path(cfg.rrd).parent} does not exist")
    try:
        check_out_file(cfg.rrd, "--rrd")  # a folder in the way, an unwritable place
    except OutputError as e:
        raise ReplayError(str(e)) from None
    from predictor.predictors import bind_truth
    from predictor.baselines.oracle import ShardFuture

    predictors = _make_predictors(cfg.predictors)  # every spec checked before the shard is read
    shard = _open_shard(cfg)
    predictors = bind_truth(predictors, ShardFuture(shard))  # an oracle answers from its truth
    frames = _frame_range(cfg, shard)
    return predictors, shard, frames, Rasterizer(shard.hdmap, preset)


# ----------------------------------------------------------------------------- per frame

def _focus_xy(gt: ActorStates, hdmap) -> np.ndarray:
    """The ego's position if present, else the map centre: (2,) world metres."""
    ego = np.flatnonzero(gt.actor_type == ActorType.EGO)
    if len(ego):
        return gt.xy_m[ego[0]]
    x0, y0, x1, y1 = hdmap.bounds_m
    return np.array([(x0 + x1) / 2, (y0 + y1) / 2])


def _vrus_near(tracks, focus_xy: np.ndarray, radius_m: float) -> tuple[list, np.ndarray]:
    """Ids of VRUs tracked now within radius_m of the focus (all if radius_m <= 0), nearest
    first, and their (K,) distances."""
    now = tracks.valid[-1] & tracks.is_vru
    cols = np.flatnonzero(now)
    dist = np.linalg.norm(tracks.xy_m[-1, cols] - focus_xy, axis=1)
    if radius_m > 0:
        cols, dist = cols[dist <= radius_m], dist[dist <= radius_m]
    order = np.argsort(dist, kind="stable")
    return list(tracks.actor_ids[cols[order]]), dist[order]


def _score(pred: np.ndarray, gt: np.ndarray, valid: np.ndarray) -> tuple[float, float, int]:
    """Mean ADE and FDE (m, `metrics.scoring.displacement`) over the predictions whose future is
    complete, and their count (nan, nan, 0 when none is)."""
    from metrics.scoring.displacement import ade, fde

    e_ade, full = ade(pred, gt, valid)
    if not full.any():
        return float("nan"), float("nan"), 0
    e_fde, _ = fde(pred, gt, valid)
    return float(e_ade[full].mean()), float(e_fde[full].mean()), int(full.sum())


def _predict(name: str, predictor, ctx, ids: list):
    """`predict_modes` of one predictor; its failure becomes a ReplayError naming its label."""
    from sim.types import predict_modes

    try:
        return predict_modes(predictor, ctx, ids)  # M = 1 for a unimodal predictor
    except Exception as e:  # a user's predictor may raise anything
        raise ReplayError(f"predictor {name!r} failed in predict: {describe(e)}") from e


def _predict_tick(rec, t_s, frame, ctx, shard, predictors, ids, stats) -> None:
    from metrics.scoring.palette import predictor_rgb
    import sim.rerun as rp

    cols = ctx.tracks.index_of(ids)
    now_xy = ctx.tracks.xy_m[-1, cols]  # (K, 2)
    gt, valid = shard.future(frame, ids)  # (K, 60, 2), (K, 60)
    rp.log_future(rec, t_s, ids, np.concatenate([now_xy[:, None], gt], 1),
                  np.concatenate([np.ones((len(ids), 1), bool), valid], 1))
    for name, p in predictors.items():
        t0 = time.perf_counter()
        modes = _predict(name, p, ctx, ids)
        latency_s = time.perf_counter() - t0
        pred = modes.most_likely_xy_m  # (K, 60, 2): the scores below are the paper's
        if modes.num_modes > 1 or modes.spread_m is not None:
            rp.log_modes(rec, t_s, name, ids, modes, rgb=predictor_rgb(name), start_xy_m=now_xy)
        else:
            rp.log_predictions(rec, t_s, name, ids, pred, rgb=predictor_rgb(name),
                               start_xy_m=now_xy)
        ade, fde, n = _score(pred, gt, valid)
        rp.log_scalar(rec, t_s, f"ade_m/{name}", ade)
        rp.log_scalar(rec, t_s, f"fde_m/{name}", fde)
        rp.log_scalar(rec, t_s, f"latency_ms/{name}", latency_s * 1e3)
        s = stats.setdefault(name, {"ade_sum": 0.0, "fde_sum": 0.0, "n": 0})
        if n:
            s["ade_sum"] += ade * n
            s["fde_sum"] += fde * n
            s["n"] += n


# ----------------------------------------------------------------------------- driver

def _record(path: Path, cfg: ReplayConfig, predictors: dict, shard, frames, rasterizer, bounds,
            progress: bool) -> tuple[list, int, dict]:
    """Log the shard's frames into a recording at `path`; (raster ids, prediction ticks, stats)."""
    from tqdm import tqdm

    from metrics.scoring.palette import predictor_rgb
    import sim.rerun as rp

    rec = rp.new_recording("vru_replay", path=path,
                           blueprint=rp.default_blueprint(bounds_m=bounds))
    rp.log_map(rec, shard.hdmap)
    for name in predictors:
        rgb = np.array(predictor_rgb(name))
        for key, label, shade in (("ade_m", "ADE", 1.0), ("fde_m", "FDE", 0.55),
                                  ("latency_ms", "latency ms", 1.0)):
            rp.log_series_style(rec, f"{key}/{name}", name=f"{label} {name}",
                                color=tuple(int(v) for v in rgb * shade))
    rp.log_series_style(rec, "scene/vrus_in_radius", name="VRUs in radius")
    stats: dict = {}
    raster_ids: list[str] = []
    shown: set[str] = set()
    ticks = 0
    for i, frame in enumerate(tqdm(frames, desc=f"replay {shard.name}", unit="frame",
                                   disable=not progress)):
        frame, t_s = int(frame), shard.time_of(int(frame))
        gt = shard.ground_truth(frame)
        rp.log_actors(rec, t_s, gt)
        ctx = shard.context(frame)
        rp.log_tracks(rec, t_s, ctx.tracks)
        ego = np.flatnonzero(gt.actor_type == ActorType.EGO)
        if len(ego):
            e = int(ego[0])
            rp.log_ego(rec, t_s, gt.xy_m[e], gt.heading_rad[e], gt.speed_mps[e],
                       length_m=gt.length_m[e], width_m=gt.width_m[e])
        focus = _focus_xy(gt, shard.hdmap)
        ids, _ = _vrus_near(ctx.tracks, focus, cfg.radius_m)
        rp.log_scalar(rec, t_s, "scene/vrus_in_radius", len(ids))
        if i % cfg.every or not ids:
            continue
        ticks += 1
        _predict_tick(rec, t_s, frame, ctx, shard, predictors, ids, stats)
        chosen = ids[:cfg.max_rasters]
        if chosen:
            batch = rasterizer.render(ctx.tracks, ctx.signals, chosen)
            rp.log_rasters(rec, t_s, chosen, batch.images)
            raster_ids.extend(a for a in chosen if a not in raster_ids)
        rp.clear_entities(rec, t_s, [rp.raster_path(a) for a in sorted(shown - set(chosen))])
        shown = set(chosen)
    rec.send_blueprint(rp.default_blueprint(raster_ids, max_rasters=max(cfg.max_rasters, 1),
                                            bounds_m=bounds))
    rec.flush()
    rec.disconnect()
    return raster_ids, ticks, stats


def replay(cfg: ReplayConfig, *, progress: bool = True) -> dict:
    """Write cfg.rrd. Returns {"rrd", "frames", "prediction_ticks", "raster_ids", "scores":
    {name: {"ade_m", "fde_m", "n"}}}. Raises ReplayError on bad input (before writing)."""
    import sim.rerun as rp

    predictors, shard, frames, rasterizer = _check_inputs(cfg)
    first = shard.ground_truth(int(frames[0]))
    bounds = (rp.view_bounds(_focus_xy(first, shard.hdmap), 1.2 * cfg.radius_m)
              if cfg.radius_m > 0 else shard.hdmap.bounds_m)
    with atomic_path(cfg.rrd) as tmp:  # a killed replay leaves no half .rrd behind
        raster_ids, ticks, stats = _record(tmp, cfg, predictors, shard, frames, rasterizer,
                                           bounds, progress)
    scores = {name: {"ade_m": s["ade_sum"] / s["n"] if s["n"] else float("nan"),
                     "fde_m": s["fde_sum"] / s["n"] if s["n"] else float("nan"), "n": s["n"]}
              for name, s in stats.items()}
    return {"rrd": str(cfg.rrd), "frames": int(len(frames)), "prediction_ticks": ticks,
            "raster_ids": raster_ids, "scores": scores}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.replay",
        description="Write a Rerun recording (.rrd) of a generated shard: map, true and tracked "
                    "actors, every predictor's VRU trajectories, the true future, rasters and "
                    "ADE/FDE/latency time series. Open it with `rerun PATH.rrd`.",
        epilog="Example: python -m metrics.replay --data data/urban --shard urban_grid_s000 "
               "--predictors cv ukf fmnet=runs/fmnet --rrd out/replay.rrd --frames 300",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="dataset folder (sim.generate --out)")
    p.add_argument("--shard", required=True, help="shard folder name, e.g. urban_grid_s000")
    p.add_argument("--predictors", nargs="+", default=["cv", "ukf"],
                   help="predictor specs: cv, ukf, oracle, fmnet=RUN_DIR, social_lstm=RUN_DIR, "
                        "MODULE:FACTORY[=ARG]; LABEL@SPEC names one LABEL (its entity "
                        "world/predictions/LABEL)")
    p.add_argument("--rrd", type=Path, required=True, help="output .rrd file (folder must exist)")
    p.add_argument("--start-frame", type=int, default=None, help="first frame (default: first)")
    p.add_argument("--frames", type=int, default=None, help="frames to log (default: all)")
    p.add_argument("--every", type=int, default=10, help="predict every K-th logged frame")
    p.add_argument("--radius", type=float, default=50.0,
                   help="predict VRUs within this many metres of the focus (a finite number; "
                        "<= 0: all)")
    p.add_argument("--raster-preset", default="paper", help="predictor.raster preset name")
    p.add_argument("--max-rasters", type=int, default=6, help="rasters per prediction tick")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = ReplayConfig(data_dir=args.data, shard=args.shard, rrd=args.rrd,
                           predictors=tuple(args.predictors), start_frame=args.start_frame,
                           frames=args.frames, every=args.every, radius_m=args.radius,
                           raster_preset=args.raster_preset, max_rasters=args.max_rasters)
        out = replay(cfg, progress=not args.no_progress)
    except ReplayError as e:
        print(f"metrics.replay: {one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:  # the disk filled up or the place vanished while recording
        print(f"metrics.replay: --rrd {args.rrd}: cannot write ({e.strerror or e})", file=sys.stderr)
        return 1
    print(f"wrote {out['rrd']}: {out['frames']} frames, {out['prediction_ticks']} prediction "
          f"ticks, {len(out['raster_ids'])} raster actors")
    for name, s in out["scores"].items():
        print(f"  {name:<12} ADE {s['ade_m']:.2f} m  FDE {s['fde_m']:.2f} m  (n={s['n']})")
    print(f"open with: rerun {out['rrd']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
