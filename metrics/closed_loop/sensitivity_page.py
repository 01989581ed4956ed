"""The page of the sensitivity sweep (`metrics.closed_loop.sensitivity`): every closed-loop score
of each degradation level paired against the oracle, against the level's ADE, with a computed
sentence per score and axis.

ADE axis: the online ADE of the level's own runs (`ade_all_m` of runs.parquet, pooled over the
runs weighted by `n_scored_all`): each prediction the planner used, scored once its 6 s future
happened in that run (docs/closed_loop.md). Paired differences: `compare.paired_table` (level -
oracle on the same scenario and seed, 95 % percentile bootstrap over the pairs). A score is
*monotone* on an axis when its mean paired difference, level 0 (= 0) first, never decreases or
never increases; it is *resolved* at a level when that level's interval excludes 0.
`min_ttc_conflict_s` is infinite in a run without an in-corridor VRU while moving: it is capped
at TTC_CAP_S before pairing (column `min_ttc_capped_s`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from metrics.closed_loop.compare import MIN_PAIRS, paired_table

__all__ = ["SCORES", "SAFETY", "TTC_CAP_S", "safety_summary", "load_rows", "pooled_ade", "axis_curve", "verdict",
           "write_page"]

TTC_CAP_S = 10.0
SCORES = (  # (column, label, better: -1 lower is better, +1 higher)
    ("at_fault_vru_collisions", "at-fault VRU collisions", -1),
    ("vru_collisions", "VRU collisions (any)", -1),
    ("conflicts", "VRU conflicts (proximity)", -1),
    ("ttc_conflicts", "TTC conflicts (TTC < 1 s, ego moving)", -1),
    ("ttc_exposure_s", "time exposed to TTC < 1 s (s)", -1),
    ("min_ttc_capped_s", f"min TTC in corridor (s, cap {TTC_CAP_S:g})", +1),
    ("ttc_within_bound", "TTC >= 1 s (share)", +1),
    ("min_vru_gap_m", "min VRU gap (m)", +1),
    ("hard_brakes", "hard brakes", -1),
    ("progress", "progress", +1),
    ("travel_time_s", "travel time (s)", -1),
    ("pdm_score", "PDM score", +1),
)


def load_rows(path: Path) -> dict:
    """{column: list} of the finished runs of a runs.parquet, with min_ttc_capped_s added and
    every SCORES column the file lacks (made before that score existed) filled with None, which
    the pairing leaves out."""
    import pyarrow.parquet as pq

    table = pq.read_table(path).to_pydict()
    status = table.get("status", ["ok"] * len(table["run_id"]))
    ok = [i for i, s in enumerate(status) if s == "ok"]
    rows = {k: [v[i] for i in ok] for k, v in table.items()}
    rows["min_ttc_capped_s"] = [min(float(x), TTC_CAP_S) for x in rows["min_ttc_conflict_s"]]
    for m, _, _ in SCORES:  # a batch made before a score existed: that column is left empty
        rows.setdefault(m, [None] * len(ok))
    return rows


def planners(rows: dict) -> list[str]:
    """The planners a runs table's rows used (a run made before RunSpec.planner: "yield")."""
    return sorted({p or "yield" for p in rows.get("planner", [None] * len(rows["run_id"]))})


def pooled_ade(rows: dict, label: str, kind: str = "all") -> float:
    """ADE (m) of `label`'s runs, pooled over runs weighted by their scored predictions."""
    ade, n = [], []
    for p, a, k in zip(rows["predictor"], rows[f"ade_{kind}_m"], rows[f"n_scored_{kind}"]):
        if p == label and k and np.isfinite(a):
            ade.append(a)
            n.append(k)
    return float(np.average(ade, weights=n)) if n else float("nan")


def axis_curve(table: list[dict], levels, metric: str, rows: dict, scenario: str = "all") -> list:
    """[(level, ade_m, mean, lo, hi, n)] of one axis and score, level 0 (the oracle) as 0."""
    out = []
    for lv in levels:
        ade_m = pooled_ade(rows, lv.label)
        if lv.value == 0:
            out.append((lv, ade_m, 0.0, 0.0, 0.0, 0))
            continue
        r = next((x for x in table if x["predictor"] == lv.label and x["metric"] == metric
                  and x["scenario"] == scenario), None)
        if r is not None:
            out.append((lv, ade_m, r["mean"], r["lo"], r["hi"], r["n"]))
    return out


def _shape(curve: list, better: int) -> str | None:
    """"flat", "worsening", "improving" (monotone either way) or "not monotone" of a curve's
    mean paired differences (level 0 first); None with fewer than 2 levels or a non-finite mean."""
    means = np.array([c[2] for c in curve])
    if len(curve) < 2 or not np.isfinite(means).all():
        return None
    steps = np.diff(means)
    if np.allclose(means, 0.0):
        return "flat"
    if (steps >= 0).all() or (steps <= 0).all():
        return "worsening" if np.sign(means[-1]) == -better else "improving"
    return "not monotone"


def verdict(curve: list, label: str, better: int) -> str:
    """One computed sentence: monotone or not, worsening or not, resolved from which level."""
    axis = curve[0][0].axis
    kind = _shape(curve, better)
    if kind is None:
        return f"{label} on {axis}: not enough pairs."
    shape = {"flat": "flat (every level equals the oracle on average)",
             "not monotone": "not monotone"}.get(
        kind, f"monotone, {kind} with the degradation")
    resolved = [c for c in curve[1:] if np.isfinite(c[3]) and (c[3] > 0 or c[4] < 0)]
    if resolved:
        first = resolved[0][0]
        stays = all(c in resolved for c in curve[curve.index(resolved[0]):])
        res = (f"resolved from {first.value:g} {first.unit} (interval excludes 0"
               f"{', and at every higher level' if stays else '; not at every higher level'})")
    else:
        res = "resolved at no level (every interval includes 0)"
    n = min(c[5] for c in curve[1:])
    few = f" (n = {n} pairs; below {MIN_PAIRS} a percentile interval is too narrow: indicative)"
    return f"**{label}** on {axis}: {shape}; {res}" + (few if n < MIN_PAIRS else "") + "."


SAFETY = ("at_fault_vru_collisions", "vru_collisions", "conflicts", "ttc_conflicts",
          "ttc_exposure_s", "min_ttc_capped_s", "ttc_within_bound", "min_vru_gap_m")  # the safety scores of SCORES


NOISE_AXES = ("noise", "noise_persistent")  # k m/s of noise: fresh every call, or persisting
# A fixed choice, made on a measurement (error_persistence; the page's own table): reported on
# every line, left out of the headline. A fresh error every 0.1 s call has a correlation of 0.00
# between calls 0.5 s apart; the real predictors' error 0.79-0.86, the persistent noise's 0.55.
DIAGNOSTIC_AXES = ("noise",)
DIAGNOSTIC_WHY = ("diagnostic: its error does not persist from one call to the next as a real "
                  "predictor's does, see the error persistence section")


def _trend_text(t) -> str:
    """One axis' failed within-noise reading, for the report line."""
    why = [f"slope {t.slope:+.3f} [{t.lo:+.3f}, {t.hi:+.3f}] a level"]
    if not t.end_worse:
        why.append("last level not resolved worse")
    if t.reversals:
        why.append(f"reversed at {', '.join(t.reversals)}")
    few = f", below {MIN_PAIRS}: indicative" if t.n < MIN_PAIRS else ""
    return ", ".join(why) + f", n = {t.n}{few}"


def safety_summary(table, levels: dict, rows, *, seed: int = 0) -> str:
    """The computed sentences of issue 24's test: which safety scores worsen monotonically on
    every judged axis of `levels` (all but DIAGNOSTIC_AXES; when only diagnostic axes are given,
    those, and the headline says so) and are resolved between the oracle and the last level
    (k = 1 m/s) of a judged noise axis (its interval excludes 0 on the worse side). Two readings
    of "monotonically": on the means (the mean paired difference never moves toward better from
    one level to the next, flat steps allowed, and ends worse than the oracle) and within the
    pairs' noise (`sensitivity_trend.axis_trend`: the per-pair slope over the levels and the
    last level are resolved toward worse, and no step is resolved toward better; bootstrap seed
    `seed`). `noise` draws a fresh velocity error every call, which a planner that re-plans
    every tick averages out; `noise_persistent` keeps each actor's error for ~2 s. Every axis,
    diagnostic or not, is reported on every score's line."""
    from metrics.closed_loop.sensitivity_trend import axis_trend

    better = {m: b for m, _, b in SCORES}
    labels = {m: lab for m, lab, _ in SCORES}
    judged = [a for a in levels if a not in DIAGNOSTIC_AXES] or list(levels)
    passing, passing_trend, report = [], [], []
    for m in SAFETY:
        curves = {axis: axis_curve(table, lvs, m, rows) for axis, lvs in levels.items()}
        mono = [axis for axis, c in curves.items() if _shape(c, better[m]) == "worsening"]
        trends = {axis: axis_trend(rows, lvs, m, better[m], seed=seed)
                  for axis, lvs in levels.items()}
        trend_ok = [axis for axis, t in trends.items() if t.worsens]
        at = {}  # noise axis -> (last level, resolved)
        for axis in NOISE_AXES:
            c = curves.get(axis, [])
            if len(c) >= 2:
                last = c[-1]
                at[axis] = (last[0], last[3] > 0 if better[m] < 0 else last[4] < 0)
        won = [axis for axis, (_, ok) in at.items() if ok and axis in judged]
        if set(judged) <= set(mono) and won:
            passing.append(f"{labels[m]} (resolved on {', '.join(won)})")
        if set(judged) <= set(trend_ok) and won:
            passing_trend.append(f"{labels[m]} (resolved on {', '.join(won)})")
        where = "; ".join(f"{'resolved' if ok else 'not resolved'} at {axis} {lv.value:g} m/s"
                          for axis, (lv, ok) in at.items()) or "no noise axis"
        of = " (of " + ", ".join(curves) + ")"
        failed = "; ".join(f"{axis}: {_trend_text(t)}" for axis, t in trends.items()
                           if not t.worsens)
        report.append(f"{labels[m]}: means worsen monotonically on {', '.join(mono) or 'no axis'}"
                      f"{'' if len(mono) == len(curves) else of}; within the pairs' noise on "
                      f"{', '.join(trend_ok) or 'no axis'}"
                      f"{'' if len(trend_ok) == len(curves) else ' (not on ' + failed + ')'}; "
                      f"{where}")
    left = [a for a in levels if a not in judged]
    if left:
        scope = f"every degradation but {', '.join(left)} ({DIAGNOSTIC_WHY})"
    elif any(a in DIAGNOSTIC_AXES for a in levels):
        scope = "every degradation (only diagnostic axes here, so those are judged)"
    else:
        scope = "every degradation"
    head = (f"Safety scores that worsen monotonically with {scope} and are resolved between "
            f"the oracle and the last level of a noise axis: on the means (the mean paired "
            f"difference never moves toward better from one level to the next) "
            f"**{', '.join(passing) or 'none'}**; within the pairs' noise (the per-pair slope "
            f"over the levels and the last level resolved toward worse, no step resolved toward "
            f"better; metrics/closed_loop/sensitivity_trend.py) "
            f"**{', '.join(passing_trend) or 'none'}**. {len(SAFETY)} safety scores x 2 "
            f"readings are tried: one passing by chance is likelier than any single test says.")
    return head + "\n\n" + "\n".join(f"- {r}" for r in report)


def _fmt(x: float) -> str:
    return "nan" if not np.isfinite(x) else f"{x:+.2f}"


def _axis_table(table, levels, rows) -> list[str]:
    head = "| level | ADE (m) | " + " | ".join(lab for _, lab, _ in SCORES) + " |"
    lines = [head, "|---|---|" + "---|" * len(SCORES)]
    curves = {m: axis_curve(table, levels, m, rows) for m, _, _ in SCORES}
    for i, lv in enumerate(levels):
        ade_m = curves[SCORES[0][0]][i][1] if i < len(curves[SCORES[0][0]]) else float("nan")
        cells = []
        for m, _, _ in SCORES:
            c = curves[m][i] if i < len(curves[m]) else None
            cells.append("ref" if lv.value == 0 else "nan" if c is None else
                         f"{_fmt(c[2])} [{_fmt(c[3])}, {_fmt(c[4])}]")
        lines.append(f"| {lv.value:g} {lv.unit} | {ade_m:.2f} | " + " | ".join(cells) + " |")
    return lines


def _plot(table, levels: dict, rows, out: Path, placed=None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ncol = 4
    nrow = -(-len(SCORES) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(4.4 * ncol, 4.1 * nrow), squeeze=False)
    for ax in axes.flat[len(SCORES):]:
        ax.set_visible(False)
    for ax, (m, lab, _) in zip(axes.flat, SCORES):
        for axis, lvs in levels.items():
            c = axis_curve(table, lvs, m, rows)
            x = [p[1] for p in c]
            y = np.array([p[2] for p in c])
            err = np.array([[p[2] - p[3] for p in c], [p[4] - p[2] for p in c]])
            ax.errorbar(x, y, yerr=err, marker="o", ms=4, capsize=2, label=axis)
        for name, (ade_m, mean, lo, hi) in (placed or {}).get(m, {}).items():
            ax.errorbar([ade_m], [mean], yerr=[[mean - lo], [hi - mean]], fmt="s", color="k",
                        ms=4, capsize=2)
            ax.annotate(name, (ade_m, mean), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")
        ax.axhline(0, color="k", lw=0.7)
        ax.set_xlabel("ADE of the predictor (m)")
        ax.set_title(f"{lab}: level - oracle", fontsize=9)
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / "sensitivity.png"
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def _placed(place: Path, rows: dict, seed: int) -> tuple[dict, list[str]]:
    """{metric: {label: (ade, mean, lo, hi)}} of another batch's predictors paired with its own
    oracle on this sweep's (scenario, seed) pairs, and the table lines."""
    other = load_rows(place)
    pairs = set(zip(rows["scenario"], rows["seed"]))
    keep = [i for i, k in enumerate(zip(other["scenario"], other["seed"])) if k in pairs]
    other = {k: [v[i] for i in keep] for k, v in other.items()}
    if "oracle" not in other["predictor"]:
        return {}, [f"{place}: no oracle runs on this sweep's pairs; nothing placed."]
    if planners(other) != planners(rows):
        return {}, [f"{place}: its runs used the {', '.join(planners(other))} planner, this sweep's "
                    f"the {', '.join(planners(rows))}; nothing placed."]
    table = paired_table(other, "oracle", seed=seed, metrics=SCORES)
    labels = [p for p in dict.fromkeys(other["predictor"]) if p != "oracle"]
    placed: dict = {m: {} for m, _, _ in SCORES}
    lines = ["| predictor | ADE (m) | " + " | ".join(lab for _, lab, _ in SCORES) + " |",
             "|---|---|" + "---|" * len(SCORES)]
    for p in labels:
        ade_m, cells = pooled_ade(other, p), []
        for m, _, _ in SCORES:
            r = next(x for x in table if x["predictor"] == p and x["metric"] == m
                     and x["scenario"] == "all")
            placed[m][p] = (ade_m, r["mean"], r["lo"], r["hi"])
            cells.append(f"{_fmt(r['mean'])} [{_fmt(r['lo'])}, {_fmt(r['hi'])}]")
        lines.append(f"| {p} | {ade_m:.2f} | " + " | ".join(cells) + " |")
    return placed, lines


def _causes_line(out: Path) -> str:
    """The link to causes.md when `metrics.closed_loop.sensitivity_causes` wrote it here."""
    if (out / "causes.md").is_file():
        return ("Why the oracle still has conflicts and collisions, measured per VRU: "
                "[causes.md](causes.md) (`python -m metrics.closed_loop.sensitivity_causes`).")
    return ("No causes.md here yet: `python -m metrics.closed_loop.sensitivity_causes SWEEP_OUT "
            "--out THIS_FOLDER` (same scenarios, seeds, duration and warm-up) writes it; re-run the "
            "sweep (finished runs are skipped) to link it.")


def _persistence_lines(runs: Path, place: Path | None) -> list[str]:
    """The error-persistence section (`error_persistence`) of the predictions.parquet beside the
    sweep's runs.parquet and beside the placed batch's, when they are there."""
    from metrics.closed_loop.error_persistence import LAG_S, fde_lag_correlation, table_lines

    results = {}
    for r, tag in ((runs, ""), (place, "placed ")):
        if r is not None and (r.parent / "predictions.parquet").is_file():
            got = fde_lag_correlation(r.parent / "predictions.parquet")
            results.update({tag + k: v for k, v in got.items()})
    if not results:
        return []
    return ["", "## Error persistence", "",
            f"Within-actor correlation of the 6 s error (FDE minus the actor's mean in the run) "
            f"of predictions made {LAG_S:g} s apart (`python -m "
            f"metrics.closed_loop.error_persistence`; nan where the error does not vary; the "
            f"oracle's small errors are where its replay misses). The diagnostic axes "
            f"({', '.join(DIAGNOSTIC_AXES)}) are a fixed choice "
            f"made on this measurement: reported above, left out of the safety headline.", ""
            ] + table_lines(results)


def write_page(runs: Path, out: Path, *, levels: dict, scale: str, seed: int,
               place: Path | None = None) -> Path:
    """Write out/sensitivity.md and out/sensitivity.png from a sweep's runs.parquet; returns the
    page's path. Raises OSError when a file cannot be read or written."""
    rows = load_rows(Path(runs))
    table = paired_table(rows, "oracle", seed=seed, metrics=SCORES)
    out.mkdir(parents=True, exist_ok=True)
    placed, place_lines = _placed(place, rows, seed) if place is not None else ({}, [])
    plot = _plot(table, levels, rows, out, placed)
    n_pairs = len(set(zip(rows["scenario"], rows["seed"])))
    lines = ["# Closed-loop sensitivity to prediction quality", "",
             f"Scale: {scale}. Each cell: mean paired difference (level - oracle, same scenario "
             f"and seed; {n_pairs} pairs pooled) [95 % percentile bootstrap interval, bootstrap "
             f"seed {seed}]. ADE: online, the level's own predictions scored against what "
             "happened in its runs (metrics/closed_loop/sensitivity_page.py).", "",
             f"![scores against ADE]({plot.name})", "", "## Safety (computed)", "",
             safety_summary(table, levels, rows, seed=seed), "", "## Verdicts (computed)", ""]
    for axis, lvs in levels.items():
        for m, lab, better in SCORES:
            lines.append(f"- {verdict(axis_curve(table, lvs, m, rows), lab, better)}")
    lines.append("")
    for axis, lvs in levels.items():
        lines += [f"## {axis}", ""] + _axis_table(table, lvs, rows) + [""]
    lines += ["## Oracle totals", ""]
    ref = [i for i, p in enumerate(rows["predictor"]) if p == "oracle"]
    for m in ("at_fault_vru_collisions", "vru_collisions", "conflicts", "ttc_conflicts",
              "vru_encounters", "hard_brakes"):
        if m in rows:
            lines.append(f"- {m}: {sum(float(rows[m][i]) for i in ref):g} over {len(ref)} runs")
    gaps = [float(rows["oracle_replay_gap_max_m"][i]) for i in ref
            if "oracle_replay_gap_max_m" in rows]
    if gaps:
        from sim.closed_loop.planner import PlannerConfig

        lines.append(f"- replay gap (largest distance between the recorded and the actual "
                     f"position of a VRU within {PlannerConfig().radius_m:g} m of the ego): 0 in "
                     f"{sum(g == 0 for g in gaps)} "
                     f"of {len(gaps)} runs, at most {max(gaps):.2f} m")
    lines += ["", _causes_line(out)] + _persistence_lines(Path(runs), place)
    if place_lines:
        lines += ["", f"## Other predictors from {place}", "",
                  "Paired with that batch's own oracle on this sweep's (scenario, seed) pairs "
                  "(made by the code of that batch, not this sweep's).", ""] + place_lines
    page = out / "sensitivity.md"
    page.write_text("\n".join(lines) + "\n")
    return page
