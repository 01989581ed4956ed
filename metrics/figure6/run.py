"""`python -m metrics.figure6`: the paper's Figure 6 in the harness. A bicyclist approaches a
stop line whose signal turns red; the full bicycle FMNet (raster with traffic lights) and the
same model trained without traffic lights (`--raster no_traffic_lights`) predict its next 6 s
before and after the change.

1. Cases (`metrics.figure6.red_onset.find_red_onset_cases`): every (red onset, bicyclist approaching
   that stop line) of the given shards.
2. Both models predict every case at its red-onset frame (the first red tick: the full model's
   raster shows red); per case the 6-s displacement ("how far it travels": distance from the
   position now to the position at +6 s) of each prediction and of the truth, and each model's
   ADE / FDE against the truth.
3. Over ALL cases: mean displacements (with n), and the paired difference full - no-TL of ADE
   and FDE with a 95 % interval bootstrapped over actors (`metrics.scoring.displacement.
   cluster_bootstrap_ci`); the sentence about it is computed from the interval. Also split by
   whether the true bicyclist stops within the 6 s (its speed drops below 0.5 m/s).
4. One case is drawn (`metrics.figure6.draw`): by default the one where the two models'
   predictions at the red onset differ most (mean distance between the two 6-s trajectories),
   among the cases tracked `--before-s` earlier too; `--pick random` draws one with `--seed`.
   PNG (rasters before / after with both predictions and the truth; displacement vs time),
   .rrd (the frames around the change) and a markdown report with the commands.

Bad input (missing folder / shard / model, a model of another actor type, a full model without
traffic lights or a no-TL model with them, no case found, an unwritable output) is one line on
stderr with exit status 2, before anything is written.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path

import numpy as np

from metrics.figure6.scores import (MIN_ACTORS_FOR_INTERVAL, STOP_SPEED_MPS, CaseScores,
                                    concat_scores, interval_sentence, score_cases, summarize)
from sim.types import DT_S

__all__ = ["Figure6Config", "Figure6Error", "pick_case", "run", "build_parser", "main"]


class Figure6Error(ValueError):
    """Bad figure6 input; printed as one line by the CLI."""


@dataclasses.dataclass(frozen=True)
class Figure6Config:
    """What to compute and where to write it. shards: shard names under data_dir (() = all);
    full / no_tl: predictor.train runs (bicycle models); before_s: seconds before the red onset
    of the "before" panel; max_distance_m: approach window of the case finder; pick:
    "largest-difference" or "random" (with seed, which also seeds the bootstrap); rrd_every:
    frames between predictions in the .rrd; md: the report (None: not written)."""

    data_dir: Path
    png: Path
    rrd: Path
    md: Path | None = None
    shards: tuple[str, ...] = ()
    full: Path = Path("models/fmnet_bicycle")
    no_tl: Path = Path("models/ablations/fmnet_bicycle_no_tl")
    before_s: float = 4.0
    max_distance_m: float = 50.0
    pick: str = "largest-difference"
    seed: int = 0
    rrd_every: int = 5

    def __post_init__(self):
        if self.pick not in ("largest-difference", "random"):
            raise Figure6Error(f"--pick: {self.pick!r} (valid: largest-difference, random)")
        if not 0.1 <= self.before_s <= 10.0:
            raise Figure6Error(f"--before-s: {self.before_s} outside [0.1, 10]")
        if not self.max_distance_m > 0:
            raise Figure6Error(f"--max-distance: {self.max_distance_m} must be > 0")
        if self.rrd_every < 1:
            raise Figure6Error(f"--rrd-every: {self.rrd_every} < 1")


def _load_model(path: Path, flag: str, *, traffic_lights: bool):
    from predictor.fmnet_predictor import RasterNetPredictor
    from predictor.models.checkpoint import CheckpointError

    try:
        p = RasterNetPredictor(path, device="cpu")
    except (FileNotFoundError, ValueError, KeyError, CheckpointError) as e:
        raise Figure6Error(f"{flag} {path}: {e}") from None
    if p.actor_type != "bicycle":
        raise Figure6Error(f"{flag} {path}: a {p.actor_type} model, expected a bicycle model")
    if bool(p.raster_config.traffic_lights) != traffic_lights:
        have = "with" if p.raster_config.traffic_lights else "without"
        raise Figure6Error(f"{flag} {path}: trained {have} traffic lights in its raster")
    return p


def _open_shards(cfg: Figure6Config) -> list:
    from sim.dataset import Shard, ShardError, list_shards

    try:
        paths = list_shards(cfg.data_dir)
    except ShardError as e:
        raise Figure6Error(f"--data: {e}") from None
    if cfg.shards:
        have = {p.name: p for p in paths}
        missing = [s for s in cfg.shards if s not in have]
        if missing:
            raise Figure6Error(f"--shards: no shard {missing[0]!r} in {cfg.data_dir} (have: "
                               f"{', '.join(sorted(have)) or 'none'})")
        paths = [have[s] for s in cfg.shards]
    if not paths:
        raise Figure6Error(f"--data {cfg.data_dir}: no shards")
    try:
        return [Shard.open(p) for p in paths]
    except ShardError as e:
        raise Figure6Error(f"--data: {e}") from None


def pick_case(s: CaseScores, ok: np.ndarray, *, pick: str, seed: int) -> int:
    """Index of the drawn case among those with `ok` (C,) True: the largest `gap_m` (ties: the
    first), or one drawn with numpy's default_rng(seed). Raises Figure6Error if none is ok."""
    idx = np.flatnonzero(ok)
    if not len(idx):
        raise Figure6Error(f"no case is tracked with full history and future at --before-s "
                           f"before its red onset (of {s.num} cases)")
    if pick == "random":
        return int(idx[np.random.default_rng(seed).integers(len(idx))])
    return int(idx[np.argmax(s.gap_m[idx])])


def _before_ok(shards: dict, s: CaseScores, before: int) -> np.ndarray:
    """(C,) True where the case's bicyclist is a full sample `before` frames before its onset."""
    ok = np.zeros(s.num, bool)
    for k in range(s.num):
        shard, frame, a = shards[s.shard[k]], int(s.frame[k]) - before, s.actor_id[k]
        tracks = shard.context(frame).tracks
        if a in set(tracks.actor_ids.tolist()):
            col = int(tracks.index_of([a])[0])
            ok[k] = bool(tracks.valid[:, col].all() and shard.future(frame, [a])[1].all())
    return ok


def _check_outputs(cfg: Figure6Config) -> None:
    from sim.common.outputs import OutputError, check_out_file

    if cfg.rrd is not None:  # before anything is drawn: the .rrd is written last
        try:
            import rerun  # noqa: F401
        except ImportError:
            raise Figure6Error("--rrd needs rerun-sdk (pip install rerun-sdk)") from None
    for path, flag in ((cfg.png, "--png"), (cfg.rrd, "--rrd"), (cfg.md, "--md")):
        if path is not None:
            try:
                check_out_file(path, flag)
            except OutputError as e:
                raise Figure6Error(str(e)) from None


def run(cfg: Figure6Config, *, command: str = "", progress: bool = True) -> dict:
    """Find, score, summarize, draw and write (module docstring). Returns {"summary", "scores",
    "drawn": index, "before_frames"}. Raises Figure6Error on bad input, before writing."""
    from tqdm import tqdm

    from metrics.figure6.draw import draw_png, write_markdown, write_rrd
    from metrics.figure6.red_onset import find_red_onset_cases

    _check_outputs(cfg)
    full = _load_model(cfg.full, "--full", traffic_lights=True)
    no_tl = _load_model(cfg.no_tl, "--no-tl", traffic_lights=False)
    shards = _open_shards(cfg)
    scores = []
    for shard in tqdm(shards, desc="figure6 shards", unit="shard", disable=not progress):
        cases = find_red_onset_cases(shard, max_distance_m=cfg.max_distance_m)
        if cases.num:
            scores.append(score_cases(shard, cases, full, no_tl))
    if not scores:
        raise Figure6Error(f"--data {cfg.data_dir}: no bicyclist approaching a stop line at a "
                           f"red onset in {len(shards)} shard(s)")
    s = concat_scores(scores)
    by_name = {sh.name: sh for sh in shards}
    before = int(round(cfg.before_s / DT_S))
    k = pick_case(s, _before_ok(by_name, s, before), pick=cfg.pick, seed=cfg.seed)
    summary = summarize(s, seed=cfg.seed)
    shard = by_name[s.shard[k]]
    draw_png(cfg.png, shard, s, k, before, full, no_tl)
    write_rrd(cfg.rrd, shard, s, k, before, full, no_tl, every=cfg.rrd_every)
    if cfg.md is not None:
        allr = summary["all"]
        sentences = {m.upper(): interval_sentence(m.upper(), *allr[f"d_{m}_m"]) for m in ("ade", "fde")}
        sentences["the light"] = interval_sentence(
            "The full model's predicted 6-s displacement", *allr["d_red_green_m"],
            a="the true input (light red)",
            b="the same input with the light shown green")
        write_markdown(cfg.md, cfg, summary, s, k, shards, full, no_tl, command=command,
                       sentences=sentences, stop_speed_mps=STOP_SPEED_MPS,
                       min_actors=MIN_ACTORS_FOR_INTERVAL)
    return {"summary": summary, "scores": s, "drawn": k, "before_frames": before}


def build_parser() -> argparse.ArgumentParser:
    class _Formatter(argparse.RawDescriptionHelpFormatter, argparse.ArgumentDefaultsHelpFormatter):
        pass

    p = argparse.ArgumentParser(
        prog="python -m metrics.figure6", description="T" + __doc__.split(": t", 1)[1],
        epilog="Example (docs/results/figure6.md): python -m metrics.figure6 --data "
               "out/fig6_data --png docs/figures/figure6.png --rrd docs/figures/figure6.rrd "
               "--md docs/results/figure6.md",
        formatter_class=_Formatter)
    p.add_argument("--data", type=Path, required=True, help="dataset folder (sim.generate --out) "
                   "of shards never used in training")
    p.add_argument("--shards", nargs="*", default=[], help="shard names (none given: every shard of --data)")
    p.add_argument("--full", type=Path, default=Figure6Config.full,
                   help="bicycle FMNet run trained with traffic lights (raster paper)")
    p.add_argument("--no-tl", type=Path, default=Figure6Config.no_tl,
                   help="the same recipe trained with --raster no_traffic_lights")
    p.add_argument("--png", type=Path, required=True, help="figure to write")
    p.add_argument("--rrd", type=Path, required=True, help="Rerun recording to write")
    p.add_argument("--md", type=Path, default=None, help="markdown report to write")
    p.add_argument("--before-s", type=float, default=4.0,
                   help="the 'before' panel: this many seconds before the red onset")
    p.add_argument("--max-distance", type=float, default=50.0,
                   help="cases: bicyclists at most this far (m, along the lane) from the line")
    p.add_argument("--pick", default="largest-difference",
                   choices=["largest-difference", "random"],
                   help="drawn case: where the two predictions differ most at the red onset, "
                        "or a random one (--seed)")
    p.add_argument("--seed", type=int, default=0, help="seed of --pick random and the bootstrap")
    p.add_argument("--rrd-every", type=int, default=5, help="frames between predictions in the .rrd")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def _print_summary(summary: dict) -> None:
    for name, r in summary.items():
        d = r["d_ade_m"]
        if not np.isfinite(d[0]):
            print(f"{name}: n=0")
            continue
        print(f"{name}: n={r['n']} cases of {r['actors']} bicyclists; 6-s displacement truth "
              f"{r['travel_gt_m']:.2f} m, full {r['travel_full_m']:.2f} m, no-TL "
              f"{r['travel_no_tl_m']:.2f} m (full, light shown green "
              f"{r['travel_full_green_m']:.2f} m); ADE full - no-TL {d[0]:+.2f} m "
              + (f"[{d[1]:+.2f}, {d[2]:+.2f}]" if np.isfinite(d[1]) else "(too few for an interval)"))


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    command = "python -m metrics.figure6 " + shlex.join(sys.argv[1:] if argv is None else argv)
    try:
        cfg = Figure6Config(data_dir=args.data, png=args.png, rrd=args.rrd, md=args.md,
                            shards=tuple(args.shards), full=args.full, no_tl=args.no_tl,
                            before_s=args.before_s, max_distance_m=args.max_distance,
                            pick=args.pick, seed=args.seed, rrd_every=args.rrd_every)
        out = run(cfg, command=command, progress=not args.no_progress)
    except Figure6Error as e:
        print(f"metrics.figure6: {e}", file=sys.stderr)
        return 2
    s, k = out["scores"], out["drawn"]
    _print_summary(out["summary"])
    print(f"drawn: {s.shard[k]} frame {int(s.frame[k])} {s.actor_id[k]}; wrote {args.png}, "
          f"{args.rrd}" + (f", {args.md}" if args.md else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
