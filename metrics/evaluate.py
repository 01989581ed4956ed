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

Length: a little over 400 lines, because the unimodal and the multimodal tables come from one
pass over the samples and one writer, which read best together.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

from metrics.scoring.displacement import (MODAL_METRICS, ade_from_errors, complete, de_at_from_errors,
                                  displacement, fde_from_errors, modal_metrics,
                                  modal_summary_rows, summary_rows)
from sim.common.seeds import SeedsAction
from sim.common.outputs import atomic_path, write_text_atomic
from sim.types import DT_S, HORIZON, ActorType, predict_modes

__all__ = ["EvalError", "EvalConfig", "evaluate", "main", "select_shards", "summarize_errors",
           "summarize_modal", "is_multimodal", "write_outputs"]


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
    max_samples: int | None = None
    seed: int = 0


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


def _bind(predictors: dict, shard, frame: int) -> dict:
    """The predictors with every oracle bound to this shard's ground truth at this frame."""
    from predictor.baselines.oracle import ShardFuture, bind_truth

    return bind_truth(predictors, ShardFuture(shard, frame))


def evaluate(cfg: EvalConfig, predictors: dict, *, progress: bool = True) -> dict:
    """Run every predictor on the split's samples. Returns columns of per-sample results:
    {"shard", "scenario", "frame", "actor_id", "actor_type", "predictor", "err" (M, 60) float64
    metres from `metrics.scoring.displacement.displacement` (0.0 where not valid), "valid" (M, 60) bool,
    "latency_s" (per frame call)}."""
    from tqdm import tqdm

    from sim.dataset import Shard

    types = tuple(ActorType.from_label(t) for t in cfg.actor_types)
    rng = np.random.default_rng(cfg.seed)
    rows: dict[str, list] = {k: [] for k in ("shard", "scenario", "frame", "actor_id",
                                             "actor_type", "predictor", "err", "valid")}
    latency: dict[str, list] = {name: [] for name in predictors}
    modal: dict[str, list] = {}
    shards = select_shards(cfg)
    for path in shards:
        shard = Shard.open(path)
        samples = shard.samples(types, stride=cfg.stride)
        if cfg.max_samples and len(samples) > cfg.max_samples:
            samples = np.sort(samples[rng.choice(len(samples), cfg.max_samples, replace=False)],
                              order=["frame", "actor_id"])
        frames = np.unique(samples["frame"])
        for frame in tqdm(frames, desc=f"eval {shard.name}", disable=not progress, unit="frame"):
            sel = samples[samples["frame"] == frame]
            ids = list(sel["actor_id"])
            ctx = shard.context(int(frame))
            gt, valid = shard.future(int(frame), ids)
            for name, p in _bind(predictors, shard, int(frame)).items():
                t0 = time.perf_counter()
                modes = predict_modes(p, ctx, ids)  # M = 1 for a unimodal predictor
                latency[name].append(time.perf_counter() - t0)
                err, counted = displacement(modes.most_likely_xy_m, gt, valid)  # (K, 60)
                rows["err"].append(err)
                rows["valid"].append(counted)
                _add_modal(modal, modes, gt, valid)
                k = len(ids)
                for key, val in (("shard", shard.name), ("scenario", shard.meta["scenario"]),
                                 ("frame", int(frame)), ("predictor", name)):
                    rows[key].append([val] * k)
                rows["actor_id"].append(ids)
                rows["actor_type"].append([ActorType(t).label for t in sel["actor_type"]])
    if not rows["err"]:
        raise EvalError(f"no samples of types {cfg.actor_types} in split {cfg.split!r}")
    out = {k: (np.concatenate(v) if k in ("err", "valid") else sum(v, []))
           for k, v in rows.items()}
    out["latency_s"] = latency
    out["shards"] = [p.name for p in shards]
    out["modal"] = _concat_modal(modal)
    return out


def _add_modal(acc: dict, modes, gt, valid) -> None:
    """Append one call's multimodal scores (`metrics.scoring.displacement.modal_metrics`) to `acc`."""
    scores = modal_metrics(modes.xy_m, modes.prob, gt, valid, spread_m=modes.spread_m,
                           spread_kind=modes.spread_kind)
    for key, (v, ok) in scores.items():
        acc.setdefault(key, []).append(v)
        acc.setdefault(key + "/counted", []).append(ok)
    acc.setdefault("num_modes", []).append(np.full(modes.num, modes.num_modes))
    acc.setdefault("has_spread", []).append(np.full(modes.num, modes.spread_m is not None))
    acc.setdefault("prob", []).extend(list(modes.prob))


def _concat_modal(acc: dict) -> dict:
    """The per-sample multimodal columns of `evaluate`: {"metrics": {key: ((M,), (M,) counted)},
    "num_modes" (M,) int, "has_spread" (M,) bool, "prob": M (modes,) vectors}."""
    keys = [k for k in acc if k not in ("num_modes", "has_spread", "prob") and "/" not in k]
    return {"metrics": {k: (np.concatenate(acc[k]), np.concatenate(acc[k + "/counted"]))
                        for k in keys},
            "num_modes": np.concatenate(acc["num_modes"]),
            "has_spread": np.concatenate(acc["has_spread"]), "prob": acc["prob"]}


def is_multimodal(res: dict) -> bool:
    """True when some predictor of an `evaluate` result gave M > 1 modes or a spread: only then
    do the outputs get the multimodal table and columns (unimodal outputs stay as they were)."""
    modal = res.get("modal")
    return bool(modal) and bool((modal["num_modes"] > 1).any() or modal["has_spread"].any())


def summarize_modal(res: dict, *, seed: int = 0) -> list[dict]:
    """Multimodal table rows of an `evaluate` result (`metrics.scoring.displacement.modal_summary_rows`)
    for every predictor (a unimodal one is M = 1: minADE_1 = its ADE), with the most likely
    mode's ADE of the main table beside them ("ade")."""
    n = len(res["err"])
    actor = [f"{s}/{a}" for s, a in zip(res.get("shard", [""] * n), res.get("actor_id", range(n)))]
    modal = res["modal"]
    rows = modal_summary_rows(modal["metrics"], num_modes=modal["num_modes"], prob=modal["prob"],
                              actor_type=res["actor_type"], predictor=res["predictor"],
                              cluster=actor, seed=seed)
    main = {(r["actor_type"], r["predictor"]): r for r in summarize_errors(res, seed=seed)}
    for r in rows:
        ref = main[(r["actor_type"], r["predictor"])]
        r.update({k: ref[k] for k in ("ade", "ade_lo", "ade_hi")})
    return rows


def summarize_errors(res: dict, *, seed: int = 0, group: str | None = None) -> list[dict]:
    """Table rows of an `evaluate` result (`metrics.scoring.displacement.summary_rows`): per actor type
    [, `group` column value] and predictor, 95 % intervals resampling actors (shard/actor_id);
    a sample counts only where all 60 ground-truth steps exist."""
    n = len(res["err"])
    actor = [f"{s}/{a}" for s, a in zip(res.get("shard", [""] * n), res.get("actor_id", range(n)))]
    return summary_rows(res["err"], res["valid"], actor_type=res["actor_type"],
                        predictor=res["predictor"], cluster=actor, seed=seed,
                        group=(group, res[group]) if group else None)


def _markdown(rows: list[dict], title: str, group: str | None = None) -> str:
    head = ["actor type", *([group] if group else []), "predictor", "n", "ADE 6 s (m)",
            "DE @1 s", "DE @5 s", "FDE @6 s"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["actor_type"], *([r[group]] if group else []), r["predictor"], str(r["n"])]
        cells += [f"{r[k]:.3f} [{r[k + '_lo']:.3f}, {r[k + '_hi']:.3f}]"
                  for k in ("ade", "de1", "de5", "fde6")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _modal_markdown(rows: list[dict]) -> str:
    head = ["actor type", "predictor", "n", "M", "ADE most likely (m)", "minADE_M (m)",
            "minFDE_M (m)", "miss rate @2 m", "Brier-minFDE", "NLL (nats/pt)", "ECE"]
    lines = ["### Multimodal scores", "",
             "Per sample the best of M modes (minADE_M, minFDE_M), a miss when no mode ends "
             "within 2 m, Brier-minFDE = minFDE_M + (1 - p)^2 of that mode, NLL of the true "
             "trajectory under the predicted mixture where a spread exists, and the expected "
             "calibration error of the mode probabilities (10 bins). The main table scores the "
             "most likely mode.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["actor_type"], r["predictor"], str(r["n"]), str(r["modes"])]
        for k in ("ade", *MODAL_METRICS):
            cells.append("-" if not np.isfinite(r[k]) else
                         f"{r[k]:.3f} [{r[k + '_lo']:.3f}, {r[k + '_hi']:.3f}]")
        cells.append("-" if not np.isfinite(r["ece"]) else f"{r['ece']:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_horizon(res: dict, path: Path) -> None:
    """Mean displacement error against horizon, one panel per actor type, a line per predictor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    atype = np.array(res["actor_type"], dtype=object)
    pred = np.array(res["predictor"], dtype=object)
    full = complete(res["valid"])
    types = sorted(set(atype), key=lambda s: ActorType.from_label(s))
    fig, axes = plt.subplots(1, len(types), figsize=(5.5 * len(types), 4), squeeze=False)
    t = np.arange(1, HORIZON + 1) * DT_S
    for ax, typ in zip(axes[0], types):
        for p in dict.fromkeys(pred):
            m = (atype == typ) & (pred == p) & full
            if m.any():
                ax.plot(t, res["err"][m].mean(axis=0), label=f"{p} (n={int(m.sum())})")
        ax.set(title=typ, xlabel="horizon (s)", ylabel="mean displacement error (m)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def write_outputs(res: dict, out: Path, cfg: EvalConfig, argv: list[str]) -> str:
    """Write results.md, errors.parquet, error_vs_horizon.png, eval.json; return the markdown."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    rows = summarize_errors(res, seed=cfg.seed)
    md = [f"# Offline evaluation ({cfg.split} split)", "",
          f"Command: `python -m metrics.evaluate {' '.join(argv)}`", "",
          f"Shards: {', '.join(res['shards'])}; frame stride {cfg.stride}; "
          f"95 % bootstrap intervals resampling actors (seed {cfg.seed}).", "",
          _markdown(rows, "All shards" if cfg.split == "all" else f"All {cfg.split} shards")]
    if len(set(res["scenario"])) > 1:
        md.append(_markdown(summarize_errors(res, seed=cfg.seed, group="scenario"),
                            "Per scenario (a held-out scenario is a map never seen in training)",
                            group="scenario"))
    modal_rows = summarize_modal(res, seed=cfg.seed) if is_multimodal(res) else None
    if modal_rows is not None:
        md.append(_modal_markdown(modal_rows))
    lat = {k: float(np.median(v)) * 1e3 for k, v in res["latency_s"].items() if v}
    md.append("Median predictor latency per frame call (ms): "
              + ", ".join(f"{k} {v:.2f}" for k, v in lat.items()) + "\n")
    text = "\n".join(md)
    cols = {k: res[k] for k in ("shard", "scenario", "frame", "actor_id", "actor_type",
                                "predictor")} | _error_columns(res["err"], res["valid"])
    if modal_rows is not None:
        cols |= _modal_columns(res["modal"])
    table = pa.table(cols)
    with atomic_path(out / "errors.parquet") as tmp:
        pq.write_table(table, tmp, compression="zstd")
    with atomic_path(out / "error_vs_horizon.png") as tmp:
        plot_horizon(res, tmp)
    write_text_atomic(out / "eval.json", json.dumps({
        "argv": argv, "config": {k: str(v) if isinstance(v, Path) else v
                                 for k, v in dataclasses.asdict(cfg).items()},
        "shards": res["shards"], "summary": rows, "latency_ms": lat}
        | ({"multimodal": _json_rows(modal_rows)} if modal_rows is not None else {}),
        indent=2) + "\n")
    write_text_atomic(out / "results.md", text)  # last: its presence means every file is whole
    return text


def _json_rows(rows: list[dict]) -> list[dict]:
    """Rows with NaN (a metric the row has no sample for, e.g. NLL without spread) as null."""
    return [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
             for k, v in r.items()} for r in rows]


def _error_columns(err_m: np.ndarray, valid: np.ndarray) -> dict:
    """errors.parquet's error columns (float32 metres, NaN where the metric's mask is False):
    ade, de_1s, de_5s, fde_6s, complete, err_per_step (M x 60)."""
    import pyarrow as pa

    err = err_m.astype(np.float32)
    cols = {"ade": ade_from_errors(err, valid), "de_1s": de_at_from_errors(err, valid, 1.0),
            "de_5s": de_at_from_errors(err, valid, 5.0), "fde_6s": fde_from_errors(err, valid)}
    out = {k: np.where(v, x, np.nan) for k, (x, v) in cols.items()}
    per_step = np.where(valid, err, np.nan).reshape(-1)
    return out | {"complete": complete(valid),
                  "err_per_step": pa.FixedSizeListArray.from_arrays(per_step, HORIZON)}


def _modal_columns(modal: dict) -> dict:
    """errors.parquet's multimodal columns (float32, NaN where not counted): num_modes, min_ade,
    min_fde, miss, brier_min_fde, nll, closest_mode (-1 where not counted)."""
    out = {"num_modes": modal["num_modes"].astype(np.int32)}
    for key in MODAL_METRICS:
        v, ok = modal["metrics"][key]
        out[key] = np.where(ok, v, np.nan).astype(np.float32)
    c, ok = modal["metrics"]["closest"]
    out["closest_mode"] = np.where(ok, c, -1).astype(np.int32)
    return out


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
    p.add_argument("--max-samples", type=int, default=None, help="seeded subset per shard")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--no-progress", action="store_true")
    return p


def make_predictors(specs) -> dict:
    """{label: predictor} (`predictor.registry.make_predictors`: label = NAME or LABEL of
    "LABEL@SPEC", a label given twice is refused); raises EvalError (one line) for a bad spec,
    before any work."""
    from predictor.registry import PredictorSpecError, make_predictors as make

    try:
        return make(specs)
    except PredictorSpecError as e:
        raise EvalError(f"--predictors: {e}") from None


def main(argv=None) -> int:
    from sim.dataset import ShardError
    from sim.common.outputs import check_out_dir

    argv = list(sys.argv[1:] if argv is None else argv)
    args = build_parser().parse_args(argv)
    try:
        for t in args.actor_types:
            ActorType.from_label(t)
        if args.stride < 1:
            raise EvalError(f"--stride must be >= 1, got {args.stride}")
        cfg = EvalConfig(args.data, args.split, args.split_from, tuple(args.val_seeds),
                         tuple(args.test_seeds), tuple(args.test_scenarios),
                         tuple(args.actor_types), args.stride, args.max_samples, args.seed)
        predictors = make_predictors(args.predictors)
        select_shards(cfg)  # fail on a bad split before any work
        check_out_dir(args.out)  # and on an --out that cannot be written
        res = evaluate(cfg, predictors, progress=not args.no_progress)
        text = write_outputs(res, args.out, cfg, argv)
    except (EvalError, ValueError, ShardError, OSError) as e:
        print(f"metrics.evaluate: {e}", file=sys.stderr)
        return 2
    print(text)
    print(f"wrote {args.out}/results.md, errors.parquet, error_vs_horizon.png, eval.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())
