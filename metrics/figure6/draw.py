"""Outputs of `metrics.figure6.run`: the PNG, the Rerun recording and the markdown report.

PNG (2 x 2): top, the raster of the drawn case `before` frames before the red onset and at the
onset (cropped to the paths), drawn with the full model's raster config at DISPLAY_PX px (the
same 60 m view the models see at 64 px; traffic lights as the full model sees them), with the
full model's and the no-TL model's 6-s predictions and the true future (a dot every second); bottom, the distance from the
current position (m) against the prediction time (s) for the three, with the bicyclist's distance
to the stop line dashed. Titles give the simulation time, the time from the red onset and the
state of the case's signal.

.rrd (`sim.rerun`): the map, and every frame from 1 s before the "before" panel to 3 s after
the onset the true and tracked actors within RRD_RADIUS_M of the bicyclist; every `every` frames
the two predictions of the bicyclist (world/predictions/fmnet_full, world/predictions/
fmnet_no_tl), its true future, both models' input rasters (rasters/"ID full", rasters/"ID
no-TL") and time series of the signal class (metrics/signal/class: 0 red, 1 yellow, 2 green)
and of the 6-s displacements.

Every file is written through `sim.common.outputs.atomic_path`: never half-written.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from sim.types import DT_S

__all__ = ["DISPLAY_PX", "FULL_RGB", "NO_TL_RGB", "TRUTH_RGB", "draw_png", "write_rrd",
           "write_markdown", "stop_distance_m"]

DISPLAY_PX = 256
RRD_RADIUS_M = 45.0  # actors logged within this distance of the bicyclist at the onset
FULL_RGB = (0, 224, 255)
NO_TL_RGB = (255, 80, 216)
TRUTH_RGB = (255, 255, 255)
_CLASS_NAME = {0: "red", 1: "yellow", 2: "green", -1: "none"}


def _signal_class(shard, frame: int, tls_id: str, link_index: int) -> int:
    from predictor.raster.palette import signal_class

    sig = shard.signals_at(int(frame))
    hit = np.flatnonzero((sig.tls_id == tls_id) & (sig.link_index == link_index))
    return int(signal_class(sig.state[hit[:1]])[0]) if len(hit) else -1


def stop_distance_m(shard, lane_id: str, xy_m: np.ndarray) -> float:
    """Distance (m) along the approach of lane `lane_id` from true position (2,) to its end."""
    from metrics.figure6.red_onset import approach_line, lane_position

    lanes = list(shard.hdmap.centerlines.lane_ids)
    line = approach_line(shard.hdmap, lanes.index(lane_id), 120.0)
    return float(lane_position(line, np.reshape(xy_m, (1, 2)))[1][0])


def _panel(shard, s, k: int, frame: int, full, no_tl) -> dict:
    """Everything one column of the figure needs at `frame` for case k."""
    from predictor.raster import Rasterizer, colorize, scaled

    a = s.actor_id[k]
    ctx = shard.context(frame)
    cfg = scaled(full.raster_config, DISPLAY_PX)
    batch = Rasterizer(shard.hdmap, cfg).render(ctx.tracks, ctx.signals, [a])
    gt, _ = shard.future(frame, [a])
    truth = shard.ground_truth(frame)
    gt_now = truth.xy_m[list(truth.actor_ids).index(a)]
    now = ctx.tracks.xy_m[-1, ctx.tracks.index_of([a])[0]]
    return {"frame": frame, "rgb": colorize(batch.images, cfg)[0], "mat": batch.raster_from_world[0],
            "now": now, "gt_now": gt_now, "truth": gt[0], "full": full.predict(ctx, [a])[0],
            "no_tl": no_tl.predict(ctx, [a])[0],
            "signal": _signal_class(shard, frame, s.tls_id[k], int(s.link_index[k])),
            "stop_m": stop_distance_m(shard, s.lane_id[k], gt_now)}


def _crop(p: dict, *, margin_px: float = 18.0, min_px: float = 140.0):
    """((col0, col1), (row0, row1)) of a square window of the display raster around the three
    paths and the bicyclist, at least `min_px` wide, inside the image."""
    from predictor.raster import world_to_raster

    pts = world_to_raster(np.vstack([p["now"][None], p["truth"], p["full"], p["no_tl"]]), p["mat"])
    lo, hi = pts.min(axis=0) - margin_px, pts.max(axis=0) + margin_px
    side = min(max(float((hi - lo).max()), min_px), DISPLAY_PX - 1.0)
    mid = np.clip((lo + hi) / 2, side / 2, DISPLAY_PX - 1 - side / 2)
    return (mid[0] - side / 2, mid[0] + side / 2), (mid[1] - side / 2, mid[1] + side / 2)


def draw_png(path: Path, shard, s, k: int, before: int, full, no_tl) -> None:
    """Write the 2 x 2 figure of case k of CaseScores `s` (module docstring) to `path`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from predictor.raster import world_to_raster
    from sim.common.outputs import atomic_path

    onset = int(s.frame[k])
    panels = [_panel(shard, s, k, onset - before, full, no_tl), _panel(shard, s, k, onset, full, no_tl)]
    from matplotlib import patheffects

    fig, axes = plt.subplots(2, 2, figsize=(10, 9.5), gridspec_kw={"height_ratios": [3, 1.4]},
                             layout="constrained")
    def outline(width: float) -> list:
        return [patheffects.withStroke(linewidth=width + 1.4, foreground="black")]
    t_h = np.arange(1, 61) * DT_S
    lines = (("truth", TRUTH_RGB, "truth"), ("full", FULL_RGB, "full model (traffic lights)"),
             ("no_tl", NO_TL_RGB, "no-traffic-light model"))
    for col, p in enumerate(panels):
        ax = axes[0, col]
        ax.imshow(p["rgb"], interpolation="nearest")
        for key, rgb, label in lines:
            origin = p["gt_now"] if key == "truth" else p["now"]
            px = world_to_raster(np.vstack([origin, p[key]]), p["mat"])
            c = np.array(rgb) / 255.0
            lw = 5.0 if key == "truth" else 1.6  # the truth wide, under both predictions
            ax.plot(px[:, 0], px[:, 1], "-", color=c, lw=lw, label=label, path_effects=outline(lw))
            ax.plot(px[10::10, 0], px[10::10, 1], "o", color=c, ms=4, mec="black", mew=0.8)
        rel = (p["frame"] - onset) * DT_S
        ax.set_title(f"{'before' if col == 0 else 'after'} the change: t = "
                     f"{shard.time_of(p['frame']):.1f} s ({rel:+.1f} s from red onset)\n"
                     f"signal {s.tls_id[k]}:{int(s.link_index[k])} "
                     f"{_CLASS_NAME[p['signal']]}, {p['stop_m']:.1f} m to the stop line",
                     fontsize=9.5)
        ax.set_xticks([])
        ax.set_yticks([])
        (c0, c1), (r0, r1) = _crop(p)
        ax.set_xlim(c0, c1)
        ax.set_ylim(r1, r0)
        if col == 0:
            ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
        ax2 = axes[1, col]
        for key, rgb, label in lines:
            origin = p["gt_now"] if key == "truth" else p["now"]
            c = np.array(rgb) / 255.0 * (0.75 if key == "truth" else 1.0)
            ax2.plot(t_h, np.linalg.norm(p[key] - origin, axis=1), color=c, lw=2, label=label)
        ax2.axhline(p["stop_m"], color="0.4", ls="--", lw=1, label="stop line")
        ax2.set_title("distance from the current position", fontsize=9.5)
        ax2.set_xlabel("prediction time (s)")
        ax2.set_ylabel("distance from now (m)")
        ax2.set_xlim(0, 6)
        ax2.grid(alpha=0.3)
        if col == 0:
            ax2.legend(fontsize=7.5, loc="upper left")
    fig.suptitle(f"Figure 6: bicyclist {s.actor_id[k]} ({s.shard[k]}) approaching a signal that "
                 "turns red", fontsize=11)
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, metadata={"Software": None})
    plt.close(fig)


def write_rrd(path: Path, shard, s, k: int, before: int, full, no_tl, *, every: int = 5) -> None:
    """Write the Rerun recording of case k (module docstring) to `path`."""
    from predictor.raster import Rasterizer
    import sim.rerun as rp
    from sim.common.outputs import atomic_path

    rasterizers = {"fmnet_full": Rasterizer(shard.hdmap, full.raster_config),
                   "fmnet_no_tl": Rasterizer(shard.hdmap, no_tl.raster_config)}
    a, onset = s.actor_id[k], int(s.frame[k])
    frames = [f for f in range(onset - before - 10, onset + 31) if f in set(shard.frames.tolist())]
    ids = [f"{a} full", f"{a} no-TL"]
    bounds = rp.view_bounds(s.gt_now_xy_m[k], RRD_RADIUS_M)
    with atomic_path(path) as tmp:
        rec = rp.new_recording("vru_figure6", path=tmp,
                               blueprint=rp.default_blueprint(ids, bounds_m=bounds))
        rp.log_map(rec, shard.hdmap)
        for name, rgb in (("full", FULL_RGB), ("no_tl", NO_TL_RGB), ("truth", TRUTH_RGB)):
            rp.log_series_style(rec, f"travel_6s_m/{name}", name=f"6-s displacement {name}",
                                color=rgb)
        rp.log_series_style(rec, "signal/class", name="signal (0 red, 1 yellow, 2 green)")
        for f in frames:
            t_s = shard.time_of(f)
            ctx = shard.context(f)
            gt_all = shard.ground_truth(f)
            rp.log_actors(rec, t_s, gt_all.select(
                np.linalg.norm(gt_all.xy_m - s.gt_now_xy_m[k], axis=1) <= RRD_RADIUS_M))
            rp.log_tracks(rec, t_s, _tracks_near(ctx.tracks, s.gt_now_xy_m[k], RRD_RADIUS_M))
            rp.log_scalar(rec, t_s, "signal/class",
                          _signal_class(shard, f, s.tls_id[k], int(s.link_index[k])))
            tr = ctx.tracks
            if (f - onset) % every or a not in set(tr.actor_ids.tolist()):
                continue
            col = int(tr.index_of([a])[0])
            gt, valid = shard.future(f, [a])
            if not (tr.valid[:, col].all() and valid.all()):
                continue
            now = tr.xy_m[-1, col][None]
            rp.log_future(rec, t_s, [a], np.concatenate([now[:, None], gt], 1),
                          np.ones((1, 61), bool))
            images = []
            for name, model, rgb in (("fmnet_full", full, FULL_RGB), ("fmnet_no_tl", no_tl, NO_TL_RGB)):
                pred = model.predict(ctx, [a])
                rp.log_predictions(rec, t_s, name, [a], pred, rgb=rgb, start_xy_m=now)
                rp.log_scalar(rec, t_s, f"travel_6s_m/{name[6:]}", np.linalg.norm(pred[0, -1] - now[0]))
                images.append(rasterizers[name].render(tr, ctx.signals, [a]).images)
            rp.log_scalar(rec, t_s, "travel_6s_m/truth", np.linalg.norm(gt[0, -1] - now[0]))
            rp.log_rasters(rec, t_s, ids, np.concatenate(images))
        rec.flush()
        rec.disconnect()


def _tracks_near(tracks, center_xy_m, radius_m: float):
    """The Tracks of the actors whose current track lies within radius_m of center (2,)."""
    import dataclasses

    keep = tracks.valid[-1] & (np.linalg.norm(tracks.xy_m[-1] - center_xy_m, axis=1) <= radius_m)
    per_actor = {"actor_ids", "actor_type", "length_m", "width_m"}
    return dataclasses.replace(tracks, **{
        f.name: (getattr(tracks, f.name)[keep] if f.name in per_actor else getattr(tracks, f.name)[:, keep])
        for f in dataclasses.fields(tracks) if f.name != "t_s"})


def _fmt(v: float) -> str:
    return "–" if not math.isfinite(v) else f"{v:.2f}"


def _ci(t) -> str:
    m, lo, hi = t
    if not math.isfinite(m):
        return "–"
    return f"{m:+.2f} [{lo:+.2f}, {hi:+.2f}]" if math.isfinite(lo) else f"{m:+.2f} (too few)"


def _run_line(model) -> str:
    run = json.loads((Path(model.checkpoint_path).parent / "run.json").read_text())
    c = run.get("config", {})
    return (f"`{Path(model.checkpoint_path).parent}`: raster `{c.get('raster')}` at "
            f"{c.get('raster_size')} px, {c.get('iterations')} iterations of batch "
            f"{c.get('batch')}, lr {c.get('lr')}, seed {c.get('seed')}, trained on "
            f"{', '.join(r['shard'] for r in run.get('splits', {}).get('train', []))} "
            f"(git {str(run.get('git_revision', '?'))[:7]})")


def _generate_line(shards, data_dir) -> str:
    by_scen: dict = {}
    for sh in shards:
        by_scen.setdefault((sh.meta.get("scenario"), sh.meta.get("duration_s")), []).append(
            str(sh.meta.get("seed")))
    return "\n".join(f"python -m sim.generate --scenario {scen} --seeds {' '.join(seeds)} "
                     f"--duration {dur:g} --out {data_dir}" for (scen, dur), seeds in by_scen.items())


def write_markdown(path: Path, cfg, summary: dict, s, k: int, shards, full, no_tl, *,
                   command: str, sentences: dict, stop_speed_mps: float,
                   min_actors: int) -> None:
    """Write the report: commands, scale, the table over all cases and the `sentences`
    {"ADE": .., "FDE": ..} computed from the intervals (`metrics.figure6.scores.interval_sentence`)."""
    from metrics.figure6.scores import paper_verdict
    from sim.common.outputs import write_text_atomic

    allr = summary["all"]
    rows = ["| cases | n (bicyclists) | distance to the line (m) | truth 6-s displacement (m) | "
            "full model (m) | no-TL model (m) | full model, light shown green (m) | "
            "full: red - green (m) [95 %] | ADE full / no-TL (m) | ADE full - no-TL (m) [95 %] | "
            "FDE full - no-TL (m) [95 %] |", "|" + " --- |" * 11]
    for name, r in summary.items():
        rows.append(f"| {name} | {r['n']} ({r['actors']}) | {_fmt(r['distance_m'])} | "
                    f"{_fmt(r['travel_gt_m'])} | {_fmt(r['travel_full_m'])} | "
                    f"{_fmt(r['travel_no_tl_m'])} | {_fmt(r['travel_full_green_m'])} | "
                    f"{_ci(r['d_red_green_m'])} | {_fmt(r['ade_full_m'])} / "
                    f"{_fmt(r['ade_no_tl_m'])} | {_ci(r['d_ade_m'])} | {_ci(r['d_fde_m'])} |")
    crit = ("the largest mean distance between the two models' 6-s predictions at the red onset "
            f"({s.gap_m[k]:.2f} m)" if cfg.pick == "largest-difference"
            else f"drawn at random (`--pick random --seed {cfg.seed}`)")
    durations = sorted({float(sh.meta.get("duration_s", float("nan"))) for sh in shards})
    text = f"""# Figure 6: a bicyclist approaching a signal that turns red

Written by `metrics.figure6` (the paper's Figure 6: the full model against the model trained
without traffic lights). Regenerate with (`make figure6` runs the same for the committed files;
the models are re-made by `make models`, models/README.md):

```bash
{_generate_line(shards, cfg.data_dir)}
{command}
```

![figure 6](../figures/{Path(cfg.png).name})

Recording: [`{Path(cfg.rrd).name}`](../figures/{Path(cfg.rrd).name}) (`rerun {Path(cfg.rrd).name}`):
the frames from {cfg.before_s + 1:g} s before to 3 s after the red onset.

**Scale**: {len(shards)} held-out shard(s) of {', '.join(f'{d:g}' for d in durations)} s each, never used in
training ({', '.join(sh.name for sh in shards)}); {allr['n']} cases of {allr['actors']} bicyclists. A case is a bicyclist
(true position within 2 m of a signal-controlled bicycle lane's centreline, heading within 45 deg
of it, speed >= 1 m/s, at most {cfg.max_distance_m:g} m before the stop line along the lane) at the first tick its
lane's signal (the stop line's TLS link, the one the raster draws) is red after green or yellow,
tracked for the 1 s history and with 6 s of ground truth (`metrics.figure6.red_onset`). Both models
predict every case at that tick. "6-s displacement" is the distance from the position now to
the position 6 s later (the truth from the true position, each model from the tracked one).
"Light shown green" is the full model on the same input with every link of the case's traffic
light that turned red at that tick set to green in its raster (the light as if it had not
changed): the difference red - green says whether, and how much, the model reads the light.

Models:
- full: {_run_line(full)}
- no traffic lights: {_run_line(no_tl)}

{chr(10).join(rows)}

Paired differences are per case on the same cases, with 95 % intervals bootstrapped over
bicyclists (`metrics.scoring.displacement.cluster_bootstrap_ci`, seed {cfg.seed}; none for fewer than
{min_actors} bicyclists: "too few"). "Truth stops within
6 s": its true speed (from consecutive true positions) drops below {stop_speed_mps:g} m/s.

{chr(10).join(f"- {name}: {text}" for name, text in sentences.items())}

(The sentences are computed from the intervals by `metrics.figure6.scores.interval_sentence`.)

Verdict (`metrics.figure6.scores.paper_verdict`): {paper_verdict(summary)}

Drawn case ({crit}): {s.actor_id[k]} in {s.shard[k]}, red onset at frame {int(s.frame[k])}
(t = {(int(s.frame[k]) + 1) * DT_S:.1f} s), signal {s.tls_id[k]}:{int(s.link_index[k])}, lane
{s.lane_id[k]}, {s.distance_m[k]:.1f} m before the stop line; "before" panel {cfg.before_s:g} s
earlier. Its 6-s displacement at the onset: truth {s.travel_gt_m[k]:.1f} m, full model
{s.travel_full_m[k]:.1f} m, no-TL model {s.travel_no_tl_m[k]:.1f} m.
"""
    write_text_atomic(path, text)

