"""Paired comparison of closed-loop runs: every predictor against baselines (default ukf, cv) on
the same (scenario, seed), with 95 % bootstrap intervals, plus the issue-12 goal computed in code.

`python -m metrics.closed_loop.compare BATCH_DIR --out DIR [--baselines LABEL ...]` reads
BATCH_DIR/runs.parquet (rows of `python -m metrics.batch`; failed runs are left out and counted)
and writes DIR/paired.md (a computed verdict per goal predictor and baseline: better, worse or
not resolved at every score, pooled; an exposure table: how often each scenario puts a VRU in
the ego's path; one table per baseline: mean paired difference and its 95 % interval per
metric, per scenario and pooled) and DIR/paired_<metric>.png (the differences with their
intervals). A column an older batch lacks (e.g. `ttc_conflicts`) is left empty. Predictors are matched by their label (`predictor.predictors.spec_label`: the NAME, or
LABEL of a "LABEL@SPEC"), so `--baselines fmnet_uni` compares every other predictor of the batch
with the one run as `fmnet_uni@fmnet=RUN_DIR`; `--goal-predictor` names the label the goal
checks against ukf (default fmnet).

Intervals: percentile bootstrap over the pairs (10,000 resamples, `seed` keyword-only; the same
seed gives the same numbers). Goal (docs/closed_loop.md): FMNet at most half of UKF's VRU
conflicts or hard brakes at no more than 5 % more travel time, as ratios of pooled totals with
bootstrap intervals over the (scenario, seed) pairs: "met" when the upper bound of the conflict
or the hard-brake ratio is <= 0.5 and that of the travel-time ratio <= 1.05, "not met" when the
lower bounds say it cannot be (both count ratios > 0.5 or the travel ratio > 1.05), else
"undecided at this scale"; with fewer than 20 pairs always "undecided" (percentile bootstrap
intervals are too narrow on few pairs).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

__all__ = ["METRICS", "paired_table", "bootstrap_mean_ci", "goal_check", "verdict_lines",
           "exposure_lines", "main"]

METRICS = (  # (column, label, better: -1 lower is better, +1 higher)
    ("pdm_score", "PDM score", +1), ("vru_encounters", "VRU encounters", 0),
    ("conflicts", "VRU conflicts", -1), ("ttc_conflicts", "TTC conflicts", -1),
    ("ttc_exposure_s", "TTC < 1 s exposure (s)", -1), ("vru_collisions", "VRU coll. (any)", -1),
    ("at_fault_vru_collisions", "at-fault VRU coll.", -1),
    ("at_fault_vehicle_collisions", "at-fault veh. coll.", -1),
    ("min_pet_s", "min PET (s)", +1), ("hard_brakes", "hard brakes", -1),
    ("comfort", "comfort", +1), ("progress", "progress", +1),
    ("travel_time_s", "travel time (s)", -1),
)
N_BOOT = 10_000
MIN_PAIRS = 20  # the issue's >= 20 seeds; percentile bootstrap intervals are too narrow below


def bootstrap_mean_ci(x, *, seed: int, n_boot: int = N_BOOT) -> tuple[float, float, float]:
    """(mean, 2.5 %, 97.5 %) of x (finite values) by percentile bootstrap over the pairs (each
    pair its own cluster of `metrics.scoring.bootstrap.cluster_bootstrap_means`); nan when empty."""
    from metrics.scoring.bootstrap import cluster_bootstrap_means

    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan")
    means = cluster_bootstrap_means(x, np.arange(x.size), rng=np.random.default_rng(seed),
                                    n=n_boot)
    return float(x.mean()), float(np.quantile(means, 0.025)), float(np.quantile(means, 0.975))


def _pairs(rows: dict, predictor: str, ref: str, metric: str, scenario: str | None):
    """Paired (predictor - ref) values over seeds (same scenario and seed, both finished)."""
    key = {}
    for i, (sc, sd, p) in enumerate(zip(rows["scenario"], rows["seed"], rows["predictor"])):
        if scenario is None or sc == scenario:
            key[(sc, sd, p)] = rows[metric][i]
    out = []
    for (sc, sd, p), v in key.items():
        if p == predictor and (sc, sd, ref) in key:
            a, b = v, key[(sc, sd, ref)]
            if a is not None and b is not None:
                out.append(float(a) - float(b))
    return np.asarray(out, float)


def paired_table(rows: dict, ref: str, *, seed: int, metrics=None) -> list[dict]:
    """[{scenario, predictor, metric, n, mean, lo, hi}] for every predictor != ref and every
    column of `metrics` ((column, label, better) rows; default METRICS)."""
    out = []
    predictors = [p for p in dict.fromkeys(rows["predictor"]) if p != ref]
    scenarios = list(dict.fromkeys(rows["scenario"])) + [None]
    for sc in scenarios:
        for p in predictors:
            for m, _, _ in (METRICS if metrics is None else metrics):
                d = _pairs(rows, p, ref, m, sc)
                mean, lo, hi = bootstrap_mean_ci(d, seed=seed)
                out.append({"scenario": sc or "all", "predictor": p, "metric": m,
                            "n": int(np.isfinite(d).sum()), "mean": mean, "lo": lo, "hi": hi})
    return out


def goal_check(rows: dict, *, seed: int, predictor: str = "fmnet", ref: str = "ukf",
               min_pairs: int = MIN_PAIRS) -> dict:
    """The issue-12 goal (module docstring) from paired (scenario, seed) totals; fewer than
    `min_pairs` pairs give "undecided" whatever the intervals say."""
    pairs = {}
    for i, (sc, sd, p) in enumerate(zip(rows["scenario"], rows["seed"], rows["predictor"])):
        pairs.setdefault((sc, sd), {})[p] = i
    keys = [k for k, v in pairs.items() if predictor in v and ref in v]
    if not keys:
        return {"n": 0, "verdict": "no pairs"}
    def col(m, p):
        return np.array([float(rows[m][pairs[k][p]]) for k in keys])
    data = {m: (col(m, predictor), col(m, ref)) for m in ("conflicts", "hard_brakes", "travel_time_s")}
    idx = np.random.default_rng(seed).integers(0, len(keys), size=(N_BOOT, len(keys)))
    res = {"n": len(keys)}
    for m, (a, b) in data.items():
        with np.errstate(divide="ignore", invalid="ignore"):
            boot = a[idx].sum(1) / b[idx].sum(1)
            point = a.sum() / b.sum() if b.sum() > 0 else float("nan")
        res[m] = (float(point), float(np.nanquantile(boot, 0.025)), float(np.nanquantile(boot, 0.975)))
    c, h, t = res["conflicts"], res["hard_brakes"], res["travel_time_s"]
    if len(keys) < min_pairs:
        verdict = f"undecided at this scale (fewer than {min_pairs} pairs)"
    elif (c[2] <= 0.5 or h[2] <= 0.5) and t[2] <= 1.05:
        verdict = "met"
    elif (c[1] > 0.5 and h[1] > 0.5) or t[1] > 1.05:
        verdict = "not met"
    else:
        verdict = "undecided at this scale"
    res["verdict"] = verdict
    return res


def verdict_lines(tables: dict, predictors, *, scenario: str = "all") -> list[str]:
    """One computed sentence per (predictor, baseline): for every score with a direction, whether
    the predictor is better, worse or not resolved against the baseline (pooled paired mean and
    its 95 % interval; resolved when the interval excludes 0; below MIN_PAIRS pairs the sentence
    says it is indicative). `tables`: {baseline: paired_table rows}; predictors without rows
    against a baseline are skipped."""
    labels = {m: (lab, better) for m, lab, better in METRICS}
    out = []
    for p in predictors:
        for ref, rows in tables.items():
            mine = {r["metric"]: r for r in rows if r["predictor"] == p and r["scenario"] == scenario}
            if not mine:
                continue
            better, worse, open_ = [], [], []
            for m, (lab, sign) in labels.items():
                r = mine.get(m)
                if r is None or sign == 0 or not r["n"] or not np.isfinite(r["mean"]):
                    continue
                cell = f"{lab} {_fmt(r['mean'])} [{_fmt(r['lo'])}, {_fmt(r['hi'])}]"
                if r["lo"] > 0 or r["hi"] < 0:
                    (better if np.sign(r["mean"]) == sign else worse).append(cell)
                else:
                    open_.append(lab)
            n = max(r["n"] for r in mine.values())
            few = (f"; fewer than {MIN_PAIRS} pairs: a percentile interval is too narrow, "
                   "indicative only" if n < MIN_PAIRS else "")
            out.append(f"- **{p} against {ref}** ({scenario}, up to {n} pairs{few}): better at "
                       f"{'; '.join(better) or 'no score'}; worse at {'; '.join(worse) or 'no score'}; "
                       f"not resolved (interval holds 0): {', '.join(open_) or 'none'}.")
    return out


def exposure_lines(rows: dict) -> list[str]:
    """Per scenario (all predictors' runs): how often it puts a VRU in the ego's path: mean
    VRU encounters (in the corridor within 5 s of the ego) and VRUs in the corridor per run,
    and the share of runs with at least one encounter."""
    lines = ["| scenario | runs | VRU encounters / run | VRUs in the corridor / run | runs with an "
             "encounter |", "|---|---|---|---|---|"]
    for sc in dict.fromkeys(rows["scenario"]):
        idx = [i for i, x in enumerate(rows["scenario"]) if x == sc
               and rows["vru_encounters"][i] is not None]
        if not idx:
            continue
        enc = np.array([float(rows["vru_encounters"][i]) for i in idx])
        cor = np.array([float(rows["vru_in_corridor"][i]) for i in idx])
        lines.append(f"| {sc} | {len(idx)} | {enc.mean():.1f} | {cor.mean():.1f} | "
                     f"{(enc > 0).mean():.0%} |")
    return lines


def _fmt(x: float) -> str:
    return "nan" if not np.isfinite(x) else f"{x:+.2f}"


def _markdown(tables: dict, goals: dict, counts: dict) -> str:
    """paired.md: the computed verdicts of the goal predictors, the tables, then one goal
    section per goal predictor ({label: goal_check})."""
    lines = ["# Closed loop: paired differences", "",
             f"Runs: {counts['ok']} finished, {counts['failed']} failed (left out); "
             f"scenarios {', '.join(counts['scenarios'])}; seeds per scenario and predictor: "
             f"{counts['seeds']}. Each cell: mean of (predictor - reference) over the same "
             "(scenario, seed) pairs [95 % bootstrap interval], n pairs. An interval that "
             "excludes 0 is a difference at this scale.", ""]
    verdicts = verdict_lines(tables, [g for g in goals])
    if verdicts:
        lines += ["## Verdicts (computed, pooled over the scenarios)", "", *verdicts, ""]
    if counts.get("exposure"):
        lines += ["## Exposure: how often a scenario puts a VRU in the ego's path", "",
                  *counts["exposure"], ""]
    labels = {m: lab for m, lab, _ in METRICS}
    for ref, rows in tables.items():
        lines += [f"## Against {ref}", ""]
        for sc in dict.fromkeys(r["scenario"] for r in rows):
            lines += [f"### {sc}", "", "| predictor | " + " | ".join(labels[m] for m, _, _ in METRICS)
                      + " |", "|---|" + "---|" * len(METRICS)]
            for p in dict.fromkeys(r["predictor"] for r in rows):
                cells = []
                for m, _, _ in METRICS:
                    r = next(x for x in rows if x["scenario"] == sc and x["predictor"] == p
                             and x["metric"] == m)
                    cells.append(f"{_fmt(r['mean'])} [{_fmt(r['lo'])}, {_fmt(r['hi'])}] n={r['n']}")
                lines.append(f"| {p} | " + " | ".join(cells) + " |")
            lines.append("")
    for g, goal in goals.items():
        title = "FMNet" if g == "fmnet" else f"{g}"
        lines += [f"## Goal: {title} <= 0.5 x UKF's VRU conflicts or hard brakes at <= 1.05 x "
                  "travel time", ""]
        if goal.get("n"):
            for m in ("conflicts", "hard_brakes", "travel_time_s"):
                p, lo, hi = goal[m]
                lines.append(f"- {m} ratio {g} / ukf (pooled totals): {p:.3f} [{lo:.3f}, {hi:.3f}]")
            lines.append(f"- pairs: {goal['n']}; verdict (computed): **{goal['verdict']}**")
        else:
            lines.append(f"- no ({g}, ukf) pairs in this batch")
        lines.append("")
    return "\n".join(lines) + "\n"


def _plot(tables: dict, out: Path, metric: str, label: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tables), figsize=(5 * len(tables), 3.6), squeeze=False)
    for ax, (ref, rows) in zip(axes[0], tables.items()):
        sel = [r for r in rows if r["metric"] == metric]
        scen = list(dict.fromkeys(r["scenario"] for r in sel))
        preds = list(dict.fromkeys(r["predictor"] for r in sel))
        for j, p in enumerate(preds):
            rs = [next(r for r in sel if r["scenario"] == s and r["predictor"] == p) for s in scen]
            y = np.arange(len(scen)) + (j - (len(preds) - 1) / 2) * 0.15
            m = np.array([r["mean"] for r in rs])
            err = np.array([[r["mean"] - r["lo"] for r in rs], [r["hi"] - r["mean"] for r in rs]])
            ax.errorbar(m, y, xerr=err, fmt="o", ms=4, capsize=2, label=p)
        ax.axvline(0, color="k", lw=0.8)
        ax.set_yticks(np.arange(len(scen)), scen)
        ax.set_xlabel(f"{label}: predictor - {ref}")
        ax.set_title(f"paired vs {ref} (95 % CI)")
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / f"paired_{metric}.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m metrics.closed_loop.compare", description=(
        "Paired (same scenario, same seed) differences of closed-loop runs against reference "
        "predictors, with 95 % bootstrap intervals; writes paired.md and plots."))
    p.add_argument("batch", type=Path, help="a metrics.batch --out folder (runs.parquet)")
    p.add_argument("--out", type=Path, required=True, help="folder for paired.md and the plots")
    p.add_argument("--baselines", "--refs", dest="baselines", nargs="+", default=["ukf", "cv"],
                   metavar="LABEL",
                   help="labels of the predictors every other one is paired against (default: "
                        "ukf cv); any label of the batch, e.g. fmnet_uni for a run given as "
                        "fmnet_uni@fmnet=RUN_DIR. --refs is the old name")
    p.add_argument("--goal-predictor", nargs="+", default=["fmnet"], metavar="LABEL",
                   help="the label(s) the issue-12 goal checks against ukf, one section each "
                        "(default: fmnet)")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    args = p.parse_args(argv)
    runs = args.batch / "runs.parquet"
    if not runs.is_file():
        print(f"metrics.closed_loop.compare: {runs}: not found (run metrics.closed_loop.batch first)",
              file=sys.stderr)
        return 2
    import pyarrow.parquet as pq

    table = pq.read_table(runs).to_pydict()
    status = table.get("status", ["ok"] * len(table["run_id"]))
    ok = [i for i, s in enumerate(status) if s == "ok"]
    rows = {k: [v[i] for i in ok] for k, v in table.items()}
    for m, _, _ in METRICS:  # a batch made before a score existed: that column is left empty
        rows.setdefault(m, [None] * len(ok))
    labels = list(dict.fromkeys(rows["predictor"]))
    missing = [r for r in args.baselines if r not in labels]
    if missing:
        print(f"metrics.closed_loop.compare: --baselines: {', '.join(missing)} not in {runs} "
              f"(labels there: {', '.join(labels) or 'none'})", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    tables = {ref: paired_table(rows, ref, seed=args.seed) for ref in dict.fromkeys(args.baselines)}
    goals = {g: goal_check(rows, seed=args.seed, predictor=g)
             for g in dict.fromkeys(args.goal_predictor)}
    seeds = {}
    for sc, sd, pr in zip(rows["scenario"], rows["seed"], rows["predictor"]):
        seeds.setdefault((sc, pr), set()).add(sd)
    n_seeds = sorted({len(v) for v in seeds.values()})
    counts = {"ok": len(ok), "failed": len(status) - len(ok),
              "scenarios": list(dict.fromkeys(rows["scenario"])),
              "seeds": "-".join(str(n) for n in (n_seeds[0], n_seeds[-1])) if n_seeds else "0",
              "exposure": (exposure_lines(rows) if {"vru_encounters", "vru_in_corridor"} <= set(table)
                           else [])}
    md = _markdown(tables, goals, counts).rstrip("\n") + "\n"
    (args.out / "paired.md").write_text(md)
    plots = [_plot(tables, args.out, m, lab) for m, lab in (
        ("pdm_score", "PDM score"), ("conflicts", "VRU conflicts"), ("hard_brakes", "hard brakes"),
        ("travel_time_s", "travel time (s)"))]
    print(md)
    print(f"wrote {args.out / 'paired.md'} and {len(plots)} plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
