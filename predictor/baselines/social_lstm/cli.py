"""Training CLI on dataset shards (`python -m predictor.baselines.social_lstm`): windows of the
train / val seeds (`sim.dataset.split_shards`), `train.train_windows`, and RUN_DIR/model.pt,
config.json, metrics.jsonl. Defaults reproduce the runs made before bucketing and validation
selection existed (padded batches, constant lr, last epoch kept)."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from tqdm import tqdm

from predictor.baselines.social_lstm.checkpoint import save_checkpoint
from predictor.baselines.social_lstm.config import HARNESS, LR_SCHEDULES, TrainConfig
from predictor.baselines.social_lstm.model import new_model
from predictor.baselines.social_lstm.train import train_windows
from predictor.baselines.social_lstm.windows import windows_from_shards
from sim.common.seeds import parse_seeds
from sim.types import ActorType

__all__ = ["main"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m predictor.baselines.social_lstm",
        description="Train the Social-LSTM baseline on dataset shards (tracked 1 s history + "
                    "ground-truth 6 s future of pedestrians and bicyclists; all actors are "
                    "neighbours). Writes RUN_DIR/model.pt, config.json and metrics.jsonl.")
    p.add_argument("--data", required=True, type=Path,
                   help="dataset folder of shards (made by sim.generate)")
    p.add_argument("--train-seeds", "--split-seeds", dest="train_seeds", required=True, nargs="+",
                   help="scenario seeds of the training shards (meta.json 'seed'), e.g. 0 1 2 or "
                        "0..2 (--split-seeds: deprecated alias)")
    p.add_argument("--val-seeds", nargs="+", default=[],
                   help="seeds of validation shards: ADE/FDE logged after every epoch")
    p.add_argument("--out", required=True, type=Path, help="run folder to create")
    p.add_argument("--epochs", type=int, default=10, help="training epochs (default 10)")
    p.add_argument("--batch-size", type=int, default=64, help="windows per batch (default 64)")
    p.add_argument("--lr", type=float, default=3e-3, help="Adam learning rate (default 3e-3)")
    p.add_argument("--lr-schedule", choices=LR_SCHEDULES, default="constant",
                   help="per-epoch schedule: constant (default), cosine, plateau (needs "
                        "--val-seeds)")
    p.add_argument("--stride", type=int, default=5, help="sample every STRIDE-th frame (default 5)")
    p.add_argument("--max-windows", type=int, default=20000,
                   help="random subset of training windows kept (default 20000)")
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
        raise ValueError(f"{data}: no shard has a meta.json seed in {sorted(set(train_seeds))} "
                         f"outside the held-out scenarios {sorted(held_out)}")
    return split_shards(shards, val_seeds=val_seeds, test_scenarios=held_out)


def _settings(args: argparse.Namespace) -> TrainConfig:
    if args.epochs < 1 or args.batch_size < 1 or args.stride < 1:
        raise ValueError("--epochs, --batch-size and --stride must be >= 1")
    if not args.val_seeds and (args.keep_best or args.patience is not None
                               or args.lr_schedule == "plateau"):
        raise ValueError("--keep-best, --patience and --lr-schedule plateau need --val-seeds")
    try:
        return TrainConfig(epochs=args.epochs, batch_size=args.batch_size, lr=args.lr,
                           lr_schedule=args.lr_schedule, teacher_forcing=args.teacher_forcing,
                           bucket=args.bucket, patience=args.patience, keep_best=args.keep_best)
    except ValueError as e:
        raise ValueError(f"{e} (check --lr and --patience)") from None


def _run(args: argparse.Namespace) -> tuple[str, dict]:
    from sim.common.outputs import check_run_dir

    config, settings = HARNESS, _settings(args)
    args.train_seeds = parse_seeds(args.train_seeds, flag="--train-seeds")
    args.val_seeds = parse_seeds(args.val_seeds, flag="--val-seeds") if args.val_seeds else []
    types = tuple(ActorType.from_label(t.strip()) for t in args.types.split(",") if t.strip())
    overlap = set(args.train_seeds) & set(args.val_seeds)
    if overlap:
        raise ValueError(f"--train-seeds and --val-seeds overlap: {sorted(overlap)}")
    splits = _splits(args.data, args.train_seeds, args.val_seeds, tuple(args.test_scenarios))
    check_run_dir(args.out, resume=False, overwrite=args.overwrite, can_resume=False,
                  markers=_RUN_MARKERS)
    train = windows_from_shards(splits.train, config, actor_types=types, stride=args.stride,
                                max_windows=args.max_windows, seed=args.seed, progress=True)
    if len(train) == 0:
        raise ValueError(f"{args.data}: the training shards hold no samples of types {args.types}")
    val = (windows_from_shards(splits.val, config, actor_types=types, stride=args.stride,
                               progress=True) if args.val_seeds else None)
    args.out.mkdir(parents=True, exist_ok=True)
    settings_json = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
    summary = {"model": dataclasses.asdict(config), "train": settings_json,
               "train_windows": len(train)}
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
