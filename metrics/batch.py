"""`python -m metrics.batch`: closed-loop runs over (scenario x seed x predictor), one process each.

Every input is checked before any run starts (unknown scenario or predictor, missing or wrong
checkpoint, bad seeds): one line on stderr and exit status 2. Runs go to a spawn-context process
pool (`--workers`) or to Ray (`--ray`, optional extra `pip install .[ray]`). Results in --out:
runs.parquet (one row per run), predictions.parquet (one row per scored prediction),
summary.md (per-predictor table) and plots (ade_by_type.png, safety.png, latency.png).
"""

from __future__ import annotations

import argparse
import multiprocessing
import sys
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from metrics.closed_loop import RunResult, RunSpec, run_closed_loop

__all__ = ["parse_seeds", "validate", "run_batch", "write_results", "summarize_runs", "main"]


class BatchInputError(ValueError):
    """Bad command-line input; str() is the one line printed."""


def parse_seeds(items: list[str]) -> list[int]:
    """`sim.cli.parse_seeds` raising BatchInputError (one line for the CLI)."""
    from sim.cli import SeedListError, parse_seeds as parse

    try:
        return parse(items)
    except SeedListError as e:
        raise BatchInputError(str(e)) from None


def validate(scenarios: list[str], predictors: list[str]) -> None:
    """Load every scenario and build every predictor once (`predictor.registry.make_predictors`:
    a name given twice is refused, runs, tables and .rrd files being keyed by it); raise
    BatchInputError (one line)."""
    from predictor.registry import PredictorSpecError, make_predictors
    from sim.scenario import ScenarioError, load_scenario

    for s in scenarios:
        try:
            load_scenario(s)
        except ScenarioError as e:
            raise BatchInputError(f"--scenarios: {e}") from None
    try:
        make_predictors(predictors)
    except PredictorSpecError as e:
        raise BatchInputError(f"--predictors: {e}") from None


def _run_one(spec: RunSpec) -> RunResult:
    """Child-process entry point (also used by Ray). Writes spec.rrd_path when set."""
    recorder = None
    if spec.rrd_path:
        from metrics.closed_loop import RerunRecorder

        recorder = RerunRecorder(spec.rrd_path)
    return run_closed_loop(spec, recorder=recorder)


def run_batch(specs: list[RunSpec], *, workers: int = 1, use_ray: bool = False) -> list[RunResult]:
    """Run every spec in its own process (spawn) or Ray task, with a tqdm bar over runs."""
    from tqdm import tqdm

    results = []
    if use_ray:
        import ray

        ray.init(ignore_reinit_error=True, num_cpus=max(1, workers), log_to_driver=False)
        remote = ray.remote(max_calls=1)(_run_one)
        refs = [remote.remote(s) for s in specs]
        with tqdm(total=len(refs), desc="runs", unit="run") as bar:
            pending = list(refs)
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                results.extend(ray.get(done))
                bar.update(len(done))
        return sorted(results, key=lambda r: specs.index(r.spec))
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx,
                             max_tasks_per_child=1) as pool:
        futures = {pool.submit(_run_one, s): s for s in specs}
        for fut in tqdm(as_completed(futures), total=len(futures), desc="runs", unit="run"):
            results.append(fut.result())
    return sorted(results, key=lambda r: specs.index(r.spec))


def _wmean(values, weights) -> float:
    v, w = np.asarray(values, float), np.asarray(weights, float)
    ok = np.isfinite(v) & (w > 0)
    return float((v[ok] * w[ok]).sum() / w[ok].sum()) if ok.any() else float("nan")


def summarize_runs(results: list[RunResult]) -> list[dict]:
    """One row per predictor, aggregated over its runs (ADE/FDE over all scored predictions,
    safety counts summed, minima taken, latency quantiles over all calls)."""
    rows = []
    for name in dict.fromkeys(r.metrics["predictor"] for r in results):
        rs = [r for r in results if r.metrics["predictor"] == name]
        m = [r.metrics for r in rs]
        row = {"predictor": name, "runs": len(rs)}
        for label in ("pedestrian", "bicycle"):
            sel = [np.asarray(r.predictions["actor_type"]) == label for r in rs]
            ade_v = np.concatenate([r.predictions["ade_m"][s] for r, s in zip(rs, sel)])
            fde_v = np.concatenate([r.predictions["fde_m"][s] for r, s in zip(rs, sel)])
            row[f"ade_{label}_m"] = float(ade_v.mean()) if ade_v.size else float("nan")
            row[f"fde_{label}_m"] = float(fde_v.mean()) if fde_v.size else float("nan")
            row[f"n_{label}"] = int(ade_v.size)
        for k in ("vru_collisions", "other_collisions", "conflicts", "hard_brakes"):
            row[k] = int(sum(x[k] for x in m))
        row["min_vru_gap_m"] = float(min(x["min_vru_gap_m"] for x in m))
        row["completed"] = int(sum(x["completed"] for x in m))
        row["travel_time_s"] = float(np.nanmean([x["travel_time_s"] for x in m])) if any(
            x["completed"] for x in m) else float("nan")
        row["mean_speed_mps"] = _wmean([x["mean_speed_mps"] for x in m], [x["sim_s"] for x in m])
        lat = np.concatenate([r.latencies_s for r in rs]) * 1e3
        row["latency_median_ms"] = float(np.median(lat)) if lat.size else float("nan")
        row["latency_p99_ms"] = float(np.quantile(lat, 0.99)) if lat.size else float("nan")
        row["rtf"] = float(sum(x["sim_s"] for x in m) / sum(x["wall_s"] for x in m))
        rows.append(row)
    return rows


_TABLE = (("predictor", "predictor", "{}"), ("runs", "runs", "{}"),
          ("ADE ped (m)", "ade_pedestrian_m", "{:.2f}"), ("FDE ped (m)", "fde_pedestrian_m", "{:.2f}"),
          ("ADE bike (m)", "ade_bicycle_m", "{:.2f}"), ("FDE bike (m)", "fde_bicycle_m", "{:.2f}"),
          ("VRU coll.", "vru_collisions", "{}"), ("conflicts", "conflicts", "{}"),
          ("min gap (m)", "min_vru_gap_m", "{:.2f}"), ("hard brakes", "hard_brakes", "{}"),
          ("done", "completed", "{}"), ("travel (s)", "travel_time_s", "{:.1f}"),
          ("speed (m/s)", "mean_speed_mps", "{:.2f}"), ("lat. med (ms)", "latency_median_ms", "{:.3f}"),
          ("lat. p99 (ms)", "latency_p99_ms", "{:.3f}"), ("RTF", "rtf", "{:.1f}"))


def markdown_table(rows: list[dict]) -> str:
    head = "| " + " | ".join(h for h, _, _ in _TABLE) + " |"
    sep = "|" + "|".join("---" for _ in _TABLE) + "|"
    body = ["| " + " | ".join(f.format(r[k]) for _, k, f in _TABLE) + " |" for r in rows]
    return "\n".join([head, sep, *body])



def _save(fig, path: Path) -> Path:
    """Lay out, write (PNG, 120 dpi) and close a matplotlib figure; returns the path."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path

def _plots(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = [r["predictor"] for r in rows]
    x = np.arange(len(names))
    paths = []
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i, (label, key) in enumerate((("ADE ped", "ade_pedestrian_m"), ("FDE ped", "fde_pedestrian_m"),
                                      ("ADE bike", "ade_bicycle_m"), ("FDE bike", "fde_bicycle_m"))):
        ax.bar(x + (i - 1.5) * 0.2, [r[key] for r in rows], 0.2, label=label)
    ax.set_xticks(x, names)
    ax.set_ylabel("online error (m)")
    ax.set_title("Closed-loop prediction accuracy")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "ade_by_type.png"))
    fig, axes = plt.subplots(1, 3, figsize=(9, 3))
    for ax, (label, key) in zip(axes, (("VRU collisions", "vru_collisions"),
                                       ("conflicts", "conflicts"), ("hard brakes", "hard_brakes"))):
        ax.bar(x, [r[key] for r in rows])
        ax.set_xticks(x, names, rotation=30)
        ax.set_title(label)
    paths.append(_save(fig, out / "safety.png"))
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.bar(x - 0.2, [r["latency_median_ms"] for r in rows], 0.4, label="median")
    ax.bar(x + 0.2, [r["latency_p99_ms"] for r in rows], 0.4, label="p99")
    ax.set_yscale("log")
    ax.set_xticks(x, names)
    ax.set_ylabel("predictor latency per call (ms)")
    ax.legend(fontsize=8)
    paths.append(_save(fig, out / "latency.png"))
    return paths


def write_results(results: list[RunResult], out: Path) -> dict:
    """Write runs.parquet, predictions.parquet, summary.md and the plots; returns their paths."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    runs = {k: [r.metrics[k] for r in results] for k in results[0].metrics}
    runs["latencies_s"] = [r.latencies_s.tolist() for r in results]
    pq.write_table(pa.table(runs), out / "runs.parquet")
    cols = ("frame", "actor_id", "actor_type", "ade_m", "fde_m")
    preds = {"run_id": np.concatenate([[r.spec.run_id] * len(r.predictions["ade_m"])
                                       for r in results]).astype(str),
             "predictor": np.concatenate([[r.metrics["predictor"]] * len(r.predictions["ade_m"])
                                          for r in results]).astype(str)}
    for c in cols:
        preds[c] = np.concatenate([np.asarray(r.predictions[c]) for r in results])
    preds["actor_id"] = preds["actor_id"].astype(str)
    preds["actor_type"] = preds["actor_type"].astype(str)
    pq.write_table(pa.table(preds), out / "predictions.parquet")
    rows = summarize_runs(results)
    md = out / "summary.md"
    md.write_text("# Closed-loop batch\n\n" + markdown_table(rows) + "\n\nADE/FDE: online, each "
                  "prediction scored once its 6 s future happened. RTF: simulated s / wall s of the "
                  "whole loop.\n")
    return {"runs": out / "runs.parquet", "predictions": out / "predictions.parquet",
            "summary": md, "plots": _plots(rows, out)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.batch",
        description="Closed-loop scenario batch runs: every (scenario, seed, predictor) drives the "
                    "ego planner in SUMO in its own process; writes Parquet, a Markdown table and "
                    "plots.",
        epilog="Example: python -m metrics.batch --scenarios urban_grid --seeds 0..3 "
               "--predictors cv ukf oracle fmnet=runs/ped_fmnet --out out/batch --workers 2")
    p.add_argument("--scenarios", nargs="+", default=["urban_grid"],
                   help="built-in scenario names or .toml paths")
    p.add_argument("--seeds", nargs="+", default=["0"], help='seeds: "0..3" ranges and/or lists')
    p.add_argument("--predictors", nargs="+", default=["cv"],
                   help="predictor specs: cv, ukf, oracle (replay oracle), fmnet=RUN_DIR, "
                        "social_lstm=RUN_DIR")
    p.add_argument("--out", type=Path, required=True, help="results folder (created)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--ray", action="store_true", help="run on Ray instead of a process pool")
    p.add_argument("--duration", type=float, default=120.0, help="ego driving seconds per run")
    p.add_argument("--warmup", type=float, default=30.0, help="SUMO seconds before the ego enters")
    p.add_argument("--predict-hz", type=float, default=None,
                   help="planner prediction rate (default: the predictor's own predict_hz, "
                        "10 Hz; 2 Hz for fmnet)")
    p.add_argument("--rrd-dir", type=Path, default=None, help="write one Rerun .rrd per run here")
    return p


def main(argv=None) -> int:
    args = build_parser().parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        if args.workers < 1:
            raise BatchInputError(f"--workers: must be >= 1, got {args.workers}")
        if not args.duration > 0 or not args.warmup >= 1:
            raise BatchInputError("--duration must be > 0 and --warmup >= 1")
        if args.predict_hz is not None and not (0 < args.predict_hz <= 10 and
                                                abs(10 / args.predict_hz - round(10 / args.predict_hz)) < 1e-9):
            raise BatchInputError(f"--predict-hz: must divide 10 Hz, got {args.predict_hz}")
        if args.ray:
            try:
                import ray  # noqa: F401
            except ImportError:
                raise BatchInputError("--ray: Ray is not installed (pip install '.[ray]')") from None
        if args.rrd_dir is not None:
            try:
                import rerun  # noqa: F401
            except ImportError:
                raise BatchInputError("--rrd-dir: rerun-sdk is not installed") from None
        validate(args.scenarios, args.predictors)
    except (BatchInputError, ImportError) as e:
        print(f"metrics.batch: {e}", file=sys.stderr)
        return 2
    specs = [RunSpec(sc, sd, p, args.duration, args.warmup, args.predict_hz,
                     str(args.rrd_dir / f"{RunSpec(sc, sd, p).run_id}.rrd") if args.rrd_dir else None)
             for sc in args.scenarios for sd in seeds for p in args.predictors]
    if args.rrd_dir is not None:
        args.rrd_dir.mkdir(parents=True, exist_ok=True)
    try:
        results = run_batch(specs, workers=args.workers, use_ray=args.ray)
    except Exception as e:  # a SUMO failure inside a run: one line
        print(f"metrics.batch: run failed: {type(e).__name__}: {' '.join(str(e).split())}",
              file=sys.stderr)
        return 1
    paths = write_results(results, args.out)
    print(markdown_table(summarize_runs(results)))
    print(f"\nwrote {paths['runs']}, {paths['predictions']}, {paths['summary']}, "
          f"{len(paths['plots'])} plots in {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
