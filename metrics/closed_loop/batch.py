"""`python -m metrics.batch`: closed-loop runs over (scenario x seed x predictor), one process each.

Every input is checked before any run starts (unknown scenario or predictor, missing or wrong
checkpoint, bad seeds, an --out that cannot be written): one line on stderr and exit status 2.
Runs go to spawn-context processes (`--workers`) or to Ray (`--ray`, a local instance, or
`--ray-address` of a cluster; `pip install .[ray]`), through `metrics.closed_loop.batch_exec`: each run's
result is written to --out/runs/ as it finishes; a run that crashes or exceeds `--run-timeout`
is recorded as failed with its error while the others finish; re-running the same command skips
the finished runs. Results in --out: runs.parquet (one row per run, failed ones with `status`
"failed" and `error`), predictions.parquet (one row per scored prediction), summary.md
(per-predictor table, the ran / failed / skipped counts) and plots (ade_by_type.png, safety.png,
latency.png), each written atomically. Exit status 1 when a run failed, 2 when the inputs are
refused or the final tables cannot be written (one line; the per-run results in --out/runs/ are
kept and a re-run writes the tables), else 0.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from metrics.closed_loop.run import CLOSED_LOOP_VERSION, MAX_ORACLE_PASSES, RunResult, RunSpec
from sim.closed_loop.pdm_planner import PLANNERS
from sim.common.errors import one_line
from sim.common.outputs import atomic_path, write_text_atomic

__all__ = ["RESULT_FILES", "parse_seeds", "validate", "check_oracle_passes", "write_results", "summarize_runs", "main"]


class BatchInputError(ValueError):
    """Bad command-line input; str() is the one line printed."""


def parse_seeds(items: list[str]) -> list[int]:
    """`sim.common.seeds.parse_seeds` raising BatchInputError (one line for the CLI)."""
    from sim.common.seeds import SeedListError, parse_seeds as parse

    try:
        return parse(items)
    except SeedListError as e:
        raise BatchInputError(str(e)) from None


def validate(scenarios: list[str], predictors: list[str]) -> None:
    """Load every scenario and build every predictor once (`predictor.predictors.make_predictors`:
    a label given twice is refused, runs, tables and .rrd files being keyed by it); raise
    BatchInputError (one line)."""
    from predictor.predictors import PredictorSpecError, make_predictors
    from sim.scenario.spec import ScenarioError, load_scenario

    for s in scenarios:
        try:
            load_scenario(s)
        except ScenarioError as e:
            raise BatchInputError(f"--scenarios: {e}") from None
    try:
        make_predictors(predictors)
    except PredictorSpecError as e:
        raise BatchInputError(f"--predictors: {e}") from None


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
        # timed-out runs count with their episode length (closed_loop_scores)
        row["travel_time_s"] = float(np.mean([x["travel_time_s"] for x in m]))
        for k in ("vru_encounters", "at_fault_vru_collisions", "at_fault_vehicle_collisions"):
            row[k] = int(sum(x.get(k, 0) for x in m))
        for k in ("progress", "comfort", "pdm_score"):
            row[k] = float(np.mean([x.get(k, np.nan) for x in m]))
        pet = [x.get("min_pet_s", np.nan) for x in m]
        row["min_pet_s"] = float(np.nanmin(pet)) if np.isfinite(pet).any() else float("nan")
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
          ("encounters", "vru_encounters", "{}"), ("min PET (s)", "min_pet_s", "{:.2f}"),
          ("progress", "progress", "{:.2f}"), ("comfort", "comfort", "{:.2f}"),
          ("PDM", "pdm_score", "{:.3f}"),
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
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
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


def write_results(results: list[RunResult], out: Path, *, failures=(), counts: str = "") -> dict:
    """Write runs.parquet (finished runs, then `failures` = [(RunSpec, error)] rows with
    status "failed"), predictions.parquet, summary.md (with the `counts` line) and the plots;
    returns their paths."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    keys = list(dict.fromkeys(k for r in results for k in r.metrics))
    runs = {k: [r.metrics.get(k) for r in results] for k in keys}
    runs["latencies_s"] = [r.latencies_s.tolist() for r in results]
    runs["status"], runs["error"] = ["ok"] * len(results), [""] * len(results)
    from predictor.predictors import spec_label

    # every stored result read back matched this version (batch_exec.load_result)
    runs["closed_loop_version"] = [CLOSED_LOOP_VERSION] * len(results)

    for spec, error in failures:
        row = {"run_id": spec.run_id, "scenario": spec.scenario, "seed": spec.seed,
               "predictor": spec_label(spec.predictor), "predictor_spec": spec.predictor,
               "planner": spec.planner}
        for k in keys:
            runs[k].append(row.get(k))
        runs["latencies_s"].append([])
        runs["closed_loop_version"].append(CLOSED_LOOP_VERSION)
        runs["status"].append("failed")
        runs["error"].append(error)
    with atomic_path(out / "runs.parquet") as tmp:
        pq.write_table(pa.table(runs), tmp)
    if not results:
        write_text_atomic(out / "summary.md", f"# Closed-loop batch\n\n{counts}\n\nNo run finished.\n")
        return {"runs": out / "runs.parquet", "summary": out / "summary.md", "plots": []}
    cols = ("frame", "actor_id", "actor_type", "ade_m", "fde_m")
    preds = {"run_id": np.concatenate([[r.spec.run_id] * len(r.predictions["ade_m"])
                                       for r in results]).astype(str),
             "predictor": np.concatenate([[r.metrics["predictor"]] * len(r.predictions["ade_m"])
                                          for r in results]).astype(str)}
    for c in cols:
        preds[c] = np.concatenate([np.asarray(r.predictions[c]) for r in results])
    preds["actor_id"] = preds["actor_id"].astype(str)
    preds["actor_type"] = preds["actor_type"].astype(str)
    with atomic_path(out / "predictions.parquet") as tmp:
        pq.write_table(pa.table(preds), tmp)
    rows = summarize_runs(results)
    md = out / "summary.md"
    quiet = sum(r.metrics.get("vru_encounters", 0) == 0 for r in results)
    counts = (counts + "; " if counts else "") + f"runs without a VRU encounter: {quiet} of " \
        f"{len(results)}; closed-loop code version {CLOSED_LOOP_VERSION} " \
        "(metrics.closed_loop.run.CLOSED_LOOP_VERSION)"
    write_text_atomic(md, "# Closed-loop batch\n\n" + counts + "\n\n" +
                  markdown_table(rows) + "\n\nADE/FDE: online, each "
                  "prediction scored once its 6 s future happened. RTF: simulated s / wall s of the "
                  "whole loop. Travel: time to the route's end, the episode length for a run "
                  "that timed out. PDM: mean per-run score (docs/closed_loop.md).\n")
    return {"runs": out / "runs.parquet", "predictions": out / "predictions.parquet",
            "summary": md, "plots": _plots(rows, out)}


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.batch",
        description="Closed-loop scenario batch runs: every (scenario, seed, predictor) drives the "
                    "ego planner in SUMO in its own process (or Ray task); each result is saved "
                    "as it finishes, failed or over-time runs are recorded and the rest go on, "
                    "and re-running the same command skips finished runs. Writes Parquet, a "
                    "Markdown table and plots.",
        epilog="Example: python -m metrics.batch --scenarios urban_grid --seeds 0..3 "
               "--predictors cv ukf oracle fmnet=runs/ped_fmnet --out out/batch --workers 2")
    p.add_argument("--scenarios", nargs="+", default=["urban_grid"],
                   help="built-in scenario names or .toml paths")
    p.add_argument("--seeds", nargs="+", default=["0"], help='seeds: "0..3" ranges and/or lists')
    p.add_argument("--predictors", nargs="+", default=["cv"],
                   help="predictor specs: cv, ukf, oracle (replay oracle), fmnet=RUN_DIR, "
                        "social_lstm=RUN_DIR, MODULE:FACTORY[=ARG]; LABEL@SPEC names one LABEL "
                        "(e.g. uni@fmnet=runs/a mtp@fmnet=runs/b; docs/predictors.md)")
    p.add_argument("--out", type=Path, required=True, help="results folder (created); runs/ in it holds one result file per run, "
                        "which a re-run of the same command skips")
    p.add_argument("--workers", type=int, default=1,
                   help="parallel processes (or local Ray CPUs), 1..256 (default 1)")
    p.add_argument("--ray", action="store_true",
                   help="run on Ray instead of local processes (a local instance with --workers "
                        "CPUs, listening on 127.0.0.1 only and shut down at the end, or the "
                        "cluster of --ray-address); the same runs.parquet rows")
    p.add_argument("--ray-address", default=None,
                   help="Ray cluster to join (e.g. HEAD_IP:6379 after `ray start --head`); "
                        "implies --ray. Every node needs this repo; --out is written by this "
                        "process, --rrd-dir by the workers (a shared folder)")
    p.add_argument("--run-timeout", type=float, default=None,
                   help="per-run wall-clock limit in s: a run past it is killed and recorded as "
                        "failed (default: none)")
    p.add_argument("--duration", type=float, default=120.0, help="ego driving seconds per run: the time-out of a run that has not reached "
                        "its route's end (default 120)")
    p.add_argument("--warmup", type=float, default=30.0, help="SUMO seconds before the ego enters")
    p.add_argument("--predict-hz", type=float, default=None,
                   help="planner prediction rate (default: the predictor's own predict_hz, "
                        "10 Hz; 2 Hz for fmnet)")
    p.add_argument("--rrd-dir", type=Path, default=None, help="write one Rerun .rrd per run here")
    p.add_argument("--oracle-passes", type=int, default=RunSpec.oracle_passes,
                   help="oracle runs: passes the replayed truth is iterated over, 1..10; 1 is the "
                        "one-pass replay behind the cv planner (default %(default)s; "
                        "docs/closed_loop.md)")
    p.add_argument("--planner", choices=PLANNERS, default="yield",
                   help="the ego's planner: yield (stop before the nearest predicted conflict, the "
                        "baseline) or pdm (PDM-Closed-style scored IDM proposals; "
                        "docs/closed_loop.md) (default %(default)s)")
    return p


RESULT_FILES = ("runs.parquet", "predictions.parquet", "summary.md")


def check_oracle_passes(n: int, flag: str = "--oracle-passes") -> int:
    """n when it is a valid `RunSpec.oracle_passes`; BatchInputError (one line naming `flag`)
    otherwise. The one check every CLI that takes oracle passes uses."""
    if not 1 <= n <= MAX_ORACLE_PASSES:
        raise BatchInputError(f"{flag}: must be in 1..{MAX_ORACLE_PASSES}, got {n}")
    return n


def _check_inputs(args) -> list[int]:
    """The seeds, once every input is checked (module docstring); raises BatchInputError."""
    from sim.common.jobs import MAX_WORKERS
    from sim.common.outputs import OutputError, check_out_dir, check_out_file
    from sim.common.workers import JobError

    seeds = parse_seeds(args.seeds)
    if not 1 <= args.workers <= MAX_WORKERS:
        raise BatchInputError(f"--workers: must be in 1..{MAX_WORKERS}, got {args.workers}")
    if not args.duration > 0 or not args.warmup >= 1:
        raise BatchInputError("--duration must be > 0 and --warmup >= 1")
    if args.run_timeout is not None and not args.run_timeout > 0:
        raise BatchInputError(f"--run-timeout: must be > 0, got {args.run_timeout}")
    if args.predict_hz is not None and not (0 < args.predict_hz <= 10 and
                                            abs(10 / args.predict_hz - round(10 / args.predict_hz)) < 1e-9):
        raise BatchInputError(f"--predict-hz: must divide 10 Hz, got {args.predict_hz}")
    check_oracle_passes(args.oracle_passes)
    if args.ray or args.ray_address is not None:
        try:
            import ray  # noqa: F401
        except ImportError:
            raise BatchInputError("--ray: Ray is not installed (pip install '.[ray]')") from None
        if args.ray_address is not None:
            from sim.common.jobs import check_ray_address

            try:
                check_ray_address(args.ray_address)
            except JobError as e:
                raise BatchInputError(str(e)) from None
    if args.rrd_dir is not None:
        try:
            import rerun  # noqa: F401
        except ImportError:
            raise BatchInputError("--rrd-dir: rerun-sdk is not installed") from None
    validate(args.scenarios, args.predictors)
    try:  # last: nothing is created for an input refused above
        check_out_dir(args.out)
        for name in RESULT_FILES:
            check_out_file(args.out / name)
        if args.rrd_dir is not None:
            check_out_dir(args.rrd_dir, "--rrd-dir")
    except OutputError as e:
        raise BatchInputError(str(e)) from None
    return seeds


def main(argv=None) -> int:
    from metrics.closed_loop.batch_exec import execute, load_failure, load_result
    from sim.common.workers import JobError

    args = build_parser().parse_args(argv)
    try:
        seeds = _check_inputs(args)
    except (BatchInputError, ImportError) as e:
        print(f"metrics.batch: {one_line(e)}", file=sys.stderr)
        return 2
    specs = [RunSpec(sc, sd, p, args.duration, args.warmup, args.predict_hz,
                     str(args.rrd_dir / f"{RunSpec(sc, sd, p, planner=args.planner).run_id}.rrd") if args.rrd_dir else None,
                     oracle_passes=args.oracle_passes, planner=args.planner)
             for sc in args.scenarios for sd in seeds for p in args.predictors]
    try:
        summary = execute(specs, args.out, workers=args.workers,
                          use_ray=args.ray or args.ray_address is not None,
                          run_timeout_s=args.run_timeout, ray_address=args.ray_address)
    except JobError as e:
        print(f"metrics.batch: {e}", file=sys.stderr)
        return e.code
    results = [r for r in (load_result(args.out, s) for s in specs) if r is not None]
    failures = [(s, load_failure(args.out, s) or "no result") for s in specs
                if load_result(args.out, s) is None]
    try:
        paths = write_results(results, args.out, failures=failures, counts=summary.line())
    except OSError as e:  # the file named last is the result (the first, its temporary file)
        where = e.filename2 or e.filename or args.out
        print(f"metrics.batch: cannot write {where}: {e.strerror or e}; the per-run results are "
              f"kept in {args.out / 'runs'} (re-running the command writes the tables)",
              file=sys.stderr)
        return 2
    if results:
        print(markdown_table(summarize_runs(results)))
    for spec, error in failures:
        print(f"metrics.batch: run {spec.run_id} failed: {error}", file=sys.stderr)
    print(f"\n{summary.line()}\nwrote {paths['runs']}, {paths['summary']}, "
          f"{len(paths['plots'])} plots in {args.out}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
