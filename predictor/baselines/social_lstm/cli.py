"""Training CLI (`python -m predictor.baselines.social_lstm`) on dataset shards (`--data`: windows
of the train / val seeds, `sim.dataset.split_shards`, the HARNESS config) or on text scenes
(`--scenes DIR`: DIR/train/*.txt, DIR/val/*.txt, DIR/test/*.txt as in the ETH/UCY download, the
ETH_UCY config; the test scenes are scored against constant velocity); `train.train_windows`,
and RUN_DIR/model.pt, config.json, metrics.jsonl (and test.json for scenes). Shard defaults
reproduce the runs made before bucketing and validation selection existed (padded batches,
constant lr, last epoch kept)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from predictor.baselines.social_lstm.api import format_scores, score_windows_with_cv
from predictor.baselines.social_lstm.checkpoint import save_checkpoint
from predictor.baselines.social_lstm.config import ETH_UCY, HARNESS, LR_SCHEDULES, TrainConfig
from predictor.baselines.social_lstm.model import new_model
from predictor.baselines.social_lstm.scenes import load_scene_folder
from predictor.baselines.social_lstm.train import train_windows
from predictor.baselines.social_lstm.windows import windows_from_scenes, windows_from_shards
from sim.common.seeds import parse_seeds
from sim.types import ActorType

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m predictor.baselines.social_lstm",
        description="Train the Social-LSTM baseline on dataset shards (tracked 1 s history + "
                    "ground-truth 6 s future of pedestrians and bicyclists; all actors are "
                    "neighbours), or on text scenes of 'frame agent x y' rows (--scenes). Writes "
                    "RUN_DIR/model.pt, config.json and metrics.jsonl (and test.json).")
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--data", type=Path, help="dataset folder of shards (made by sim.generate)")
    src.add_argument("--scenes", type=Path,
                     help="folder of text scenes laid out as the ETH/UCY download: "
                          "SCENES/train/*.txt trains, SCENES/val/*.txt validates, "
                          "SCENES/test/*.txt is scored against constant velocity (ETH_UCY "
                          "config: 8 observed + 12 predicted frames)")
    p.add_argument("--train-seeds", "--split-seeds", dest="train_seeds", nargs="+",
                   help="with --data (required): scenario seeds of the training shards "
                        "(meta.json 'seed'), e.g. 0 1 2 or 0..2 (--split-seeds: deprecated alias)")
    p.add_argument("--val-seeds", nargs="+", default=[],
                   help="seeds of validation shards: ADE/FDE logged after every epoch")
    p.add_argument("--out", required=True, type=Path, help="run folder to create")
    p.add_argument("--epochs", type=int, default=10, help="training epochs (default 10)")
    p.add_argument("--batch-size", type=int, default=64, help="windows per batch (default 64)")
    p.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate (default 3e-3)")
    p.add_argument("--lr-schedule", choices=LR_SCHEDULES, default="constant",
                   help="per-epoch schedule: constant (default), cosine (down to lr / 100), "
                        "plateau (halve after 2 epochs without a better validation ADE; needs "
                        "--val-seeds), thirds (x0.3 after each third of --epochs)")
    p.add_argument("--stride", type=int, default=None,
                   help="sample every STRIDE-th frame (default 5 for shards, 1 for scenes)")
    p.add_argument("--max-windows", type=int, default=None,
                   help="random subset of training windows kept (default 20000 for shards, all "
                        "for scenes)")
    p.add_argument("--val-max-windows", type=int, default=None,
                   help="seeded subset of validation windows, fixed for the run (default all; "
                        "validating on all 46k windows of one 300 s shard takes longer than an "
                        "epoch of 10k training windows)")
    p.add_argument("--types", default="pedestrian,bicycle",
                   help="target actor types, comma-separated (default pedestrian,bicycle)")
    p.add_argument("--teacher-forcing", action="store_true",
                   help="train as the paper (true inputs throughout) instead of feeding the mean "
                        "back over the predicted steps as at inference")
    p.add_argument("--bucket", action="store_true",
                   help="batch windows by agent count without padding (faster; off by default "
                        "so that earlier runs reproduce)")
    p.add_argument("--keep-best", action="store_true",
                   help="save the epoch with the lowest validation ADE (needs --val-seeds) "
                        "instead of the last")
    p.add_argument("--patience", type=int, default=None,
                   help="stop after PATIENCE epochs without a better validation ADE")
    p.add_argument("--seed", type=int, default=0, help="seed of init, subset and shuffling")
    p.add_argument("--test-scenarios", nargs="*", default=[],
                   help="scenarios held out whole (never trained or validated on)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run already in OUT (without it an existing run, of this "
                        "tool or of predictor.train, is refused before any work)")
    return p


_RUN_MARKERS = ("model.pt", "metrics.jsonl", "config.json", "run.json", "last.pt", "best.pt")


def _splits(data: Path, train_seeds: list[int], val_seeds: list[int], held_out: tuple):
    """`split_shards` over the shards of the train and val seeds. Raises ValueError when no
    training shard is left."""
    from sim.dataset import list_shards, shard_meta, split_shards

    wanted = set(train_seeds) | set(val_seeds)
    shards = [p for p in list_shards(data) if int(shard_meta(p)["seed"]) in wanted]
    if not any(int(shard_meta(p)["seed"]) in set(train_seeds)
               and shard_meta(p)["scenario"] not in set(held_out) for p in shards):
        text = next(data.glob("*.txt"), None) or next(data.glob("*/*.txt"), None)
        hint = (f"; {text} looks like a text scene: train on text scenes with --scenes DIR "
                f"(DIR/train/*.txt, DIR/val/*.txt, DIR/test/*.txt)") if text else ""
        raise ValueError(f"{data}: no shard has a meta.json seed in {sorted(set(train_seeds))} "
                         f"outside the held-out scenarios {sorted(held_out)}{hint}")
    return split_shards(shards, val_seeds=val_seeds, test_scenarios=held_out)


def _settings(args: argparse.Namespace, *, has_val: bool, val_flag: str) -> TrainConfig:
    if args.epochs < 1 or args.batch_size < 1 or args.stride < 1 or (
            args.max_windows is not None and args.max_windows < 1) or (
            args.val_max_windows is not None and args.val_max_windows < 1):
        raise ValueError("--epochs, --batch-size, --stride, --max-windows and --val-max-windows "
                         "must be >= 1")
    if not has_val and (args.keep_best or args.patience is not None
                        or args.lr_schedule == "plateau"):
        raise ValueError(f"--keep-best, --patience and --lr-schedule plateau need {val_flag}")
    try:
        return TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                           lr_schedule=args.lr_schedule, teacher_forcing=args.teacher_forcing,
                           bucket=args.bucket, patience=args.patience, keep_best=args.keep_best)
    except ValueError as e:
        raise ValueError(f"{e} (check --lr and --patience)") from None


def _run(args: argparse.Namespace) -> tuple[str, dict]:
    """Train on shards or scenes; returns ("best" | "last", the kept epoch's log)."""
    return _run_scenes(args) if args.scenes is not None else _run_shards(args)


def _run_shards(args: argparse.Namespace) -> tuple[str, dict]:
    if args.train_seeds is None:
        raise ValueError("--data needs --train-seeds")
    args.stride = 5 if args.stride is None else args.stride
    args.max_windows = 20000 if args.max_windows is None else args.max_windows
    config = HARNESS
    settings = _settings(args, has_val=bool(args.val_seeds), val_flag="--val-seeds")
    args.train_seeds = parse_seeds(args.train_seeds, flag="--train-seeds")
    args.val_seeds = parse_seeds(args.val_seeds, flag="--val-seeds") if args.val_seeds else []
    types = tuple(ActorType.from_label(t.strip()) for t in args.types.split(",") if t.strip())
    overlap = set(args.train_seeds) & set(args.val_seeds)
    if overlap:
        raise ValueError(f"--train-seeds and --val-seeds overlap: {sorted(overlap)}")
    splits = _splits(args.data, args.train_seeds, args.val_seeds, tuple(args.test_scenarios))
    _check_out(args)
    train = windows_from_shards(splits.train, config, actor_types=types, stride=args.stride,
                                max_windows=args.max_windows, seed=args.seed, progress=True)
    if len(train) == 0:
        raise ValueError(f"{args.data}: the training shards hold no samples of types {args.types}")
    val = (windows_from_shards(splits.val, config, actor_types=types, stride=args.stride,
                               max_windows=args.val_max_windows, seed=args.seed, progress=True)
           if args.val_seeds else None)
    result, which, _ = _train_and_write(args, config, settings, train, val, {})
    return which, result.history[result.best_epoch - 1]


def _check_out(args: argparse.Namespace) -> None:
    from sim.common.outputs import check_run_dir

    check_run_dir(args.out, resume=False, overwrite=args.overwrite, can_resume=False,
                  markers=_RUN_MARKERS)


def _train_and_write(args, config, settings: TrainConfig, train, val, counts: dict):
    """Train; write config.json (with `counts`), metrics.jsonl and model.pt. Returns
    (FitResult, "best" | "last", the run's settings as plain values)."""
    args.out.mkdir(parents=True, exist_ok=True)
    settings_json = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    summary = {"model": dataclasses.asdict(config), "train": settings_json, **counts,
               "train_windows": len(train)}  # the windows trained on (after --max-windows)
    (args.out / "config.json").write_text(json.dumps(summary, indent=2))
    log_path = args.out / "metrics.jsonl"
    log_path.write_text("")

    def on_epoch(log: dict) -> None:
        with log_path.open("a") as f:
            f.write(json.dumps(log) + "\n")
        tqdm.write(json.dumps(log))

    result = train_windows(new_model(config, seed=args.seed), train, settings, seed=args.seed,
                           val=val, progress=True, on_epoch=on_epoch)
    save_checkpoint(result.model, args.out / "model.pt",
                    extra={"config": settings_json, "best_epoch": result.best_epoch})
    which = "best" if settings.keep_best and val is not None and len(val) else "last"
    return result, which, settings_json


SCENE_SPLITS = ("train", "val", "test")
_SHARD_ONLY = ("train_seeds", "val_seeds", "test_scenarios", "val_max_windows")


def scene_splits(root: Path) -> dict:
    """{split: [Scene, ...]} of root/train/*.txt (required), root/val/*.txt and root/test/*.txt
    (each used when its folder exists). Raises FileNotFoundError / ValueError naming the
    folder and the layout expected."""
    layout = (f"--scenes expects {root}/train/*.txt, {root}/val/*.txt and {root}/test/*.txt "
              f"(the layout of the ETH/UCY download, one folder per held-out set)")
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such scenes folder ({layout})")
    if not (root / "train").is_dir() or not any((root / "train").glob("*.txt")):
        raise ValueError(f"{root / 'train'}: no *.txt scene files ({layout})")
    return {split: load_scene_folder(root / split) for split in SCENE_SPLITS
            if (root / split).is_dir()}


def _run_scenes(args: argparse.Namespace) -> tuple[str, dict]:
    given = [f"--{k.replace('_', '-')}" for k in _SHARD_ONLY if getattr(args, k)]
    if given or args.types != "pedestrian,bicycle":
        raise ValueError(f"{', '.join(given) or '--types'}: options of --data, not of --scenes")
    args.stride = 1 if args.stride is None else args.stride
    scenes = scene_splits(args.scenes)
    settings = _settings(args, has_val="val" in scenes, val_flag=f"{args.scenes}/val/*.txt")
    _check_out(args)
    config = ETH_UCY
    windows = {k: windows_from_scenes(v, config, stride=args.stride) for k, v in scenes.items()}
    counts = {f"{k}_scenes": [s.name for s in v] for k, v in scenes.items()}
    counts.update({f"{k}_windows": len(w) for k, w in windows.items()})
    print("windows: " + ", ".join(f"{k} {len(w):,} ({len(scenes[k])} scenes)"
                                  for k, w in windows.items()), file=sys.stderr)
    if len(windows["train"]) == 0:
        raise ValueError(f"{args.scenes / 'train'}: no agent is present for {config.seq_len} "
                         f"consecutive frames")
    train = windows["train"]
    if args.max_windows is not None and len(train) > args.max_windows:
        keep = np.random.default_rng(args.seed).choice(len(train), args.max_windows, replace=False)
        train = train.take(np.sort(keep))
    result, which, _ = _train_and_write(args, config, settings, train, windows.get("val"), counts)
    test = windows.get("test")
    if test is not None and len(test):
        scores = score_windows_with_cv(result.model, test)
        (args.out / "test.json").write_text(json.dumps(scores, indent=2))
        print(format_scores(scores, "test"))
    return which, result.history[result.best_epoch - 1]


def main(argv=None) -> int:
    """CLI entry; bad input prints one line to stderr and returns 2."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = _parser().parse_args(argv)
    if "--split-seeds" in argv:
        print("social_lstm: warning: --split-seeds is deprecated, use --train-seeds",
              file=sys.stderr)
    from sim.dataset import ShardError

    try:
        which, kept = _run(args)
    except (ValueError, ShardError, OSError) as e:
        print(f"social_lstm: error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out / 'model.pt'} ({which} epoch: {json.dumps(kept)})")
    return 0
