"""`python -m metrics.evaluate`: score every predictor on the same samples of a dataset split.

For each shard of the split, each frame on the stride grid, every sample (1 s tracked history,
6 s ground truth) of the requested actor types is predicted by every predictor from the same
PredictionContext. Per actor type and predictor: ADE over 6 s, displacement at 1 s and 5 s (the
paper's columns), FDE at 6 s, each with a 95 % bootstrap interval. Samples count only where their
6 s ground truth exists (the sample index guarantees it; the mask is still checked). Every number
comes from `metrics.scoring.displacement` (errors, table columns, the actor-clustered bootstrap).

A multimodal predictor (`predict_modes`, M modes with probabilities, optionally a spread) is
scored on its most likely mode in these columns, and results.md gets a second table with
minADE_M, minFDE_M, miss rate at 2 m, Brier-minFDE, NLL where a spread exists and the calibration
of the mode probabilities, for every predictor (a unimodal one as M = 1). With unimodal
predictors only, every output is as before. --predictors also takes MODULE:FACTORY[=ARG], a
predictor of your own (docs/predictors.md).

Outputs in --out: results.md (tables), errors.parquet (one row per sample and predictor with the
per-step errors; ade / de_1s / de_5s / fde_6s are NaN where the metric's mask does not count the
sample), error_vs_horizon.png, eval.json (command, data, splits, sample counts).

The result is one `metrics.scoring.eval_result.EvalResult`; its writer is
`metrics.scoring.eval_report.write_outputs`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from metrics.scoring.displacement import displacement
from metrics.scoring.eval_report import write_outputs
from metrics.scoring.eval_result import EvalResult, ModalScores
from sim.common.errors import one_line
from sim.common.seeds import SeedsAction
from sim.types import ActorType, predict_modes

__all__ = ["EvalError", "EvalConfig", "EvalResult", "evaluate", "main", "select_shards",
           "write_outputs"]


class EvalError(ValueError):
    """Bad evaluation input; printed as one line by the CLI."""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    data_dir: Path
    split: str = "test"
    split_from: Path | None = None
    val_seeds: tuple[int, ...] = ()
    test_seeds: tuple[int, ...] = ()
    test_scenarios: tuple[str, ...] = ()
    actor_types: tuple[str, ...] = ("pedestrian", "bicycle")
    stride: int = 10
    max_samples: int | None = None  # None: every sample; else >= 1 per shard
    seed: int = 0

    def __post_init__(self):
        if self.stride < 1:
            raise EvalError(f"--stride must be >= 1, got {self.stride}")
        if self.max_samples is not None and self.max_samples < 1:
            raise EvalError(f"--max-samples must be >= 1 (leave it out for every sample), "
                            f"got {self.max_samples}")


def select_shards(cfg: EvalConfig) -> list[Path]:
    """Shard folders of the requested split. With --split-from RUN_DIR the training run's own
    split (run.json) is used, so no sample it trained on is scored."""
    from sim.dataset import ShardError, list_shards, split_shards

    try:
        shards = list_shards(cfg.data_dir)
    except ShardError as e:
        raise EvalError(str(e)) from None
    if not shards:
        raise EvalError(f"--data: no shards under {cfg.data_dir}")
    if cfg.split == "all":
        return shards
    if cfg.split_from is not None:
        run_json = Path(cfg.split_from) / "run.json"
        if not run_json.is_file():
            raise EvalError(f"--split-from: {run_json} not found")
        try:
            names = {r["shard"] for r in json.loads(run_json.read_text())["splits"][cfg.split]}
        except (json.JSONDecodeError, KeyError, TypeError) as e:
            raise EvalError(f"--split-from: {run_json}: no readable splits.{cfg.split} "
                            f"({type(e).__name__}: {e})") from None
        chosen = [p for p in shards if p.name in names]
    else:
        try:
            splits = split_shards(shards, cfg.val_seeds, cfg.test_seeds, cfg.test_scenarios)
        except ValueError as e:
            raise EvalError(f"--data {cfg.data_dir}: {e}") from None
        chosen = list(getattr(splits, cfg.split))
    if not chosen:
        raise EvalError(f"split {cfg.split!r} of {cfg.data_dir} holds no shards (set --test-seeds / "
                        f"--test-scenarios or --split-from RUN_DIR)")
    return chosen


def _predict(name: str, predictor, ctx, ids: list):
    """`predict_modes` of one predictor; its own failure becomes an EvalError naming its label."""
    try:
        return predict_modes(predictor, ctx, ids)  # M = 1 for a unimodal predictor
    except Exception as e:  # a user's predictor may raise anything
        raise EvalError(f"predictor {name!r} failed in predict: {type(e).__name__}: "
                        f"{one_line(e)}") from e


def _sample_rows(cfg: EvalConfig, shard, types, rng) -> np.ndarray:
    """The shard's samples of `types` on the stride grid; a seeded subset of --max-samples."""
    samples = shard.samples(types, stride=cfg.stride)
    if cfg.max_samples is not None and len(samples) > cfg.max_samples:
        samples = np.sort(samples[rng.choice(len(samples), cfg.max_samples, replace=False)],
                          order=["frame", "actor_id"])
    return samples


def evaluate(cfg: EvalConfig, predictors: dict, *, progress: bool = True) -> EvalResult:
    """Run every predictor on the split's samples: one `EvalResult` row per (sample, predictor),
    the predictors in their order at each frame. Oracles are bound to each shard's ground
    truth here (`predictor.baselines.oracle.ShardFuture`). Raises EvalError for a split without
    samples of the types and for a predictor that fails (naming its label)."""
    from tqdm import tqdm

    from predictor.baselines.oracle import ShardFuture, bind_truth
    from sim.dataset import Shard

    types = tuple(ActorType.from_label(t) for t in cfg.actor_types)
    rng = np.random.default_rng(cfg.seed)
    cols: dict[str, list] = {k: [] for k in ("shard", "scenario", "frame", "actor_id",
                                             "actor_type", "predictor", "err_m", "valid")}
    latency: dict[str, list] = {name: [] for name in predictors}
    modal: list[ModalScores] = []
    shards = select_shards(cfg)
    for path in shards:
        shard = Shard.open(path)
        bound = bind_truth(predictors, ShardFuture(shard))  # the frame comes from the context
        samples = _sample_rows(cfg, shard, types, rng)
        for frame in tqdm(np.unique(samples["frame"]), desc=f"eval {shard.name}",
                          disable=not progress, unit="frame"):
            sel = samples[samples["frame"] == frame]
            ids = list(sel["actor_id"])
            ctx = shard.context(int(frame))
            gt, valid = shard.future(int(frame), ids)
            labels = [ActorType(t).label for t in sel["actor_type"]]
            for name, p in bound.items():
                t0 = time.perf_counter()
                modes = _predict(name, p, ctx, ids)
                latency[name].append(time.perf_counter() - t0)
                err, counted = displacement(modes.most_likely_xy_m, gt, valid)  # (K, 60)
                cols["err_m"].append(err)
                cols["valid"].append(counted)
                modal.append(ModalScores.of_prediction(modes, gt, valid))
                for key, val in (("shard", shard.name), ("scenario", shard.meta["scenario"]),
                                 ("frame", int(frame)), ("predictor", name)):
                    cols[key].append([val] * len(ids))
                cols["actor_id"].append(ids)
                cols["actor_type"].append(labels)
    if not cols["err_m"]:
        raise EvalError(f"no samples of types {cfg.actor_types} in split {cfg.split!r}")
    arrays = {k: np.concatenate(v) for k, v in cols.items() if k in ("err_m", "valid")}
    arrays |= {k: np.array(sum(v, []), dtype=np.int64 if k == "frame" else object)
               for k, v in cols.items() if k not in arrays}
    return EvalResult(**arrays, modal=ModalScores.concat(modal),
                      latency_s={k: tuple(v) for k, v in latency.items()},
                      shards=tuple(p.name for p in shards))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.evaluate", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Example: python -m metrics.evaluate --data data/urban --split test --split-from "
               "runs/fmnet_ped --predictors fmnet=runs/fmnet_ped ukf cv oracle --out out/eval")
    p.add_argument("--data", type=Path, required=True, help="dataset folder of shards")
    p.add_argument("--split", choices=("train", "val", "test", "all"), default="test")
    p.add_argument("--split-from", type=Path, default=None,
                   help="training run folder whose run.json split to use")
    p.add_argument("--val-seeds", action=SeedsAction, nargs="*", default=(),
                   help="seeds of the val split (0 1, 0,1 or 0..1)")
    p.add_argument("--test-seeds", action=SeedsAction, nargs="*", default=(),
                   help="seeds of the test split")
    p.add_argument("--test-scenarios", nargs="*", default=[])
    p.add_argument("--predictors", nargs="+", required=True,
                   help="predictor specs: cv ukf oracle fmnet=RUN_DIR social_lstm=RUN_DIR, or "
                        "your own MODULE:FACTORY[=ARG]; LABEL@SPEC names one LABEL in the "
                        "tables (e.g. uni@fmnet=runs/a mtp@fmnet=runs/b; docs/predictors.md)")
    p.add_argument("--actor-types", nargs="+", default=["pedestrian", "bicycle"])
    p.add_argument("--stride", type=int, default=10, help="evaluate every N-th frame (default 10)")
    p.add_argument("--max-samples", type=int, default=None,
                   help="seeded subset of at most N >= 1 samples per shard (default: every sample)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-progress", action="store_true")
    return p


def main(argv=None) -> int:
    from predictor.predictors import PredictorSpecError, make_predictors
    from sim.dataset import ShardError
    from sim.common.outputs import check_out_dir

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        for t in args.actor_types:
            ActorType.from_label(t)
        cfg = EvalConfig(args.data, args.split, args.split_from, tuple(args.val_seeds),
                         tuple(args.test_seeds), tuple(args.test_scenarios),
                         tuple(args.actor_types), args.stride, args.max_samples, args.seed)
        try:  # every spec checked and built before any work; oracles bound per shard
            predictors = make_predictors(args.predictors)
        except PredictorSpecError as e:
            raise EvalError(f"--predictors: {e}") from None
        select_shards(cfg)  # fail on a bad split before any work
        check_out_dir(args.out)  # and on an --out that cannot be written
        res = evaluate(cfg, predictors, progress=not args.no_progress)
        text = write_outputs(res, args.out, cfg, argv)
    except (EvalError, ValueError, ShardError, OSError) as e:
        print(f"metrics.evaluate: {one_line(e)}", file=sys.stderr)
        return 2
    print(text)
    print(f"wrote {args.out}/results.md, errors.parquet, error_vs_horizon.png, eval.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
