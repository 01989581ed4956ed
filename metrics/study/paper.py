"""The paper's findings as data, paired differences against the full model, computed verdicts.

Chou et al. 2020, "Predicting Motion of Vulnerable Road Users using High-Definition Maps and
Efficient ConvNets" (IEEE IV 2020, arXiv:1906.08469). `PAPER_TABLE2` holds, per Table II row and
actor type, the paper's ADE (m) where we have the number and the sign of the paper's effect of
that row against the full RasterNet row (0.2 m, rotated, traffic lights, lane headings):
+1 the paper found it worse, -1 better, 0 no difference, None no claim recorded here. Each entry
names its source. Only what could be sourced is recorded: the paper's tables are images in every
copy this project could read, so numbers come from issue 11's quotation of Table II and the other
effect directions from the paper's Sec. IV text as a third-party summary of the paper restates it
(not read from the paper itself: check them against the paper when it is at hand); the rest is
None and its verdict says so.
Table I (architectures) is not recorded: no sourced number is available (`PAPER_TABLE1` is empty
on purpose, so no Table I verdict can be typed).

A verdict compares the paired difference delta = ADE(row) - ADE(full) on the same test samples
(`paired_delta`: mean over samples, 95 % interval resampling actors and, with several training
seeds, the seeds too) with the paper's sign (`verdict`): agrees / disagrees / inconclusive.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from metrics.scoring.bootstrap import cluster_bootstrap_ci, cluster_codes, interval_side

__all__ = ["PaperEffect", "PAPER_TABLE1", "PAPER_TABLE2", "FULL_ROW", "paired_delta", "verdict",
           "equivalence_margin_m", "verdict_rows", "verdict_table", "VERDICT_NOTE"]

FULL_ROW = "RasterNet 0.2 m (paper)"
VERDICT_NOTE = (
    "delta = ADE(row) - ADE(full RasterNet 0.2 m row) on the same test samples, mean and 95 % "
    "interval from a bootstrap resampling actors and (with several) training seeds "
    "(`metrics.study.paper.paired_delta`). Verdict (`metrics.study.paper.verdict`): where the paper found the "
    "row worse (better), *agrees* if the interval lies above (below) 0, *disagrees* if on the "
    "other side, else *inconclusive*; where the paper found no change, *agrees* if the interval "
    "lies within ±margin (the paper's 0.01 m rounding step scaled to our error level), "
    "*disagrees* if wholly outside it. The paper's values and their sources: `metrics.study.paper`.")
_ISSUE = "Table II as quoted in issue 11"
_TEXT = "paper Sec. IV (ablation text)"


@dataclasses.dataclass(frozen=True)
class PaperEffect:
    """The paper's finding for one (row, actor type): `ade_m` its ADE in metres (None if not
    recorded), `sign` of ADE(row) - ADE(full) (+1 worse, -1 better, 0 none, None not recorded),
    `source` where both come from."""

    ade_m: float | None
    sign: int | None
    source: str


# (row label in metrics.study.run, actor type) -> PaperEffect
PAPER_TABLE2: dict[tuple[str, str], PaperEffect] = {
    (FULL_ROW, "bicycle"): PaperEffect(1.07, None, _ISSUE + " (the reference row)"),
    (FULL_ROW, "pedestrian"): PaperEffect(0.52, None, _ISSUE + " (the reference row)"),
    ("no lane heading", "bicycle"): PaperEffect(
        1.07, 0, _ISSUE + " (unchanged at 2 decimals; the text calls bicyclists slightly worse)"),
    ("no lane heading", "pedestrian"): PaperEffect(0.52, 0, _ISSUE + " (unchanged)"),
    ("vehicle model fine-tuned", "pedestrian"): PaperEffect(0.59, +1, _ISSUE + " (0.52 -> 0.59)"),
    ("vehicle model fine-tuned", "bicycle"): PaperEffect(None, None, "not recorded"),
    ("RasterNet 0.1 m", "pedestrian"): PaperEffect(None, -1, _TEXT + ": 0.1 m best for pedestrians"),
    ("RasterNet 0.3 m", "pedestrian"): PaperEffect(None, +1, _TEXT + ": 0.3 m worst for pedestrians"),
    ("RasterNet 0.1 m", "bicycle"): PaperEffect(None, 0, _TEXT + ": 0.1 m no clear change for "
                                                "bicyclists"),
    ("RasterNet 0.3 m", "bicycle"): PaperEffect(None, +1, _TEXT + ": 0.3 m slightly worse for "
                                                "bicyclists"),
    ("no rotation", "bicycle"): PaperEffect(None, +1, _TEXT + ": not rotating loses accuracy"),
    ("no rotation", "pedestrian"): PaperEffect(None, +1, _TEXT + ": not rotating loses accuracy"),
    ("no traffic lights", "bicycle"): PaperEffect(None, +1, _TEXT + " and Fig. 6: error increases "
                                                  "without traffic lights"),
    ("no traffic lights", "pedestrian"): PaperEffect(None, +1, _TEXT + ": error increases "
                                                     "without traffic lights"),
    ("learned colours", "bicycle"): PaperEffect(None, None, "not recorded"),
    ("learned colours", "pedestrian"): PaperEffect(None, None, "not recorded"),
    ("vehicle model, no fine-tuning", "bicycle"): PaperEffect(None, None, "not recorded"),
    ("vehicle model, no fine-tuning", "pedestrian"): PaperEffect(None, None, "not recorded"),
}
PAPER_TABLE1: dict = {}  # no sourced Table I number (see the module doc)


def paired_delta(row_err: np.ndarray, full_err: np.ndarray, clusters, *, seed: int = 0,
                 n: int = 1000, level: float = 0.95) -> tuple[float, float, float]:
    """Mean paired difference of per-sample errors and its interval: (mean, lo, hi) in metres.

    row_err (S_r, M), full_err (S_f, M): one line per training seed, samples aligned (the same M
    test samples). clusters (M,): the actor of each sample. With one seed each this is
    `metrics.scoring.displacement.cluster_bootstrap_ci` of row - full; with several, each bootstrap draw
    also resamples each side's seeds with replacement (a two-level bootstrap: training seeds,
    then actors). Raises ValueError for mismatched shapes; (nan, nan, nan) for no samples."""
    row_err, full_err = np.atleast_2d(row_err).astype(np.float64), np.atleast_2d(full_err).astype(
        np.float64)
    clusters = np.asarray(clusters)
    if row_err.shape[1] != full_err.shape[1] or clusters.shape != (row_err.shape[1],):
        raise ValueError(f"paired_delta: row {row_err.shape}, full {full_err.shape} and clusters "
                         f"{clusters.shape} must share the sample axis")
    if row_err.shape[1] == 0:
        return float("nan"), float("nan"), float("nan")
    mean = float(row_err.mean() - full_err.mean())
    if row_err.shape[0] == 1 and full_err.shape[0] == 1:
        lo, hi = cluster_bootstrap_ci(row_err[0] - full_err[0], clusters, seed=seed, n=n,
                                      level=level)
        return mean, lo, hi
    inv = cluster_codes(clusters)  # the clusters of `cluster_bootstrap_ci`, in its order
    n_c = int(inv.max()) + 1
    sums_r = np.stack([np.bincount(inv, weights=e, minlength=n_c) for e in row_err])  # (S_r, C)
    sums_f = np.stack([np.bincount(inv, weights=e, minlength=n_c) for e in full_err])
    counts = np.bincount(inv, minlength=n_c).astype(np.float64)
    rng = np.random.default_rng(seed)
    means = np.empty(n)
    for b in range(n):
        d = (sums_r[rng.integers(0, len(sums_r), len(sums_r))].mean(axis=0)
             - sums_f[rng.integers(0, len(sums_f), len(sums_f))].mean(axis=0))
        pick = rng.integers(0, n_c, n_c)
        means[b] = d[pick].sum() / counts[pick].sum()
    a = (1.0 - level) / 2.0
    return mean, float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def equivalence_margin_m(full_ade_m: float, paper_full_ade_m: float | None) -> float:
    """|delta| below which a difference counts as "none" for a paper sign of 0: the paper's
    rounding step (0.01 m) scaled from its full-row ADE to ours (paper unknown: 2 % of ours)."""
    ratio = 0.02 if not paper_full_ade_m else 0.01 / paper_full_ade_m
    return float(full_ade_m * ratio)


def verdict(lo: float, hi: float, sign: int | None, margin_m: float) -> str:
    """agrees / disagrees / inconclusive from the interval [lo, hi] of delta (m) and the paper's
    sign; "no paper claim" when the sign is None.

    sign +1 (or -1): agrees when the interval lies above (below) 0, disagrees when it lies on the
    other side, else inconclusive. sign 0: agrees when the interval lies inside +-margin_m,
    disagrees when it lies wholly outside it, else inconclusive."""
    if sign is None:
        return "no paper claim"
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "inconclusive"
    if sign == 0:
        if -margin_m <= lo and hi <= margin_m:
            return "agrees"
        return "disagrees" if (lo > margin_m or hi < -margin_m) else "inconclusive"
    side = interval_side(lo, hi)
    if side == 0:
        return "inconclusive"
    return "agrees" if side == (1 if sign > 0 else -1) else "disagrees"


def verdict_rows(res: dict, actor_type: str, seeds_of_row: dict, *, scale: str = "",
                 seed: int = 0) -> list[dict]:
    """Computed verdicts of every row against `FULL_ROW` for one actor type.

    res: a `metrics.evaluate.evaluate` result holding every label of `seeds_of_row` (row label ->
    [predictor label per training seed], `FULL_ROW` included), scored on the same samples (each
    predictor sees the same samples in the same order; checked). Only samples with complete
    6 s ground truth count (the ADE mask). Returns one dict per row: actor_type, row, n samples,
    actors, seeds_row, seeds_full, full_ade_m, row_ade_m, delta_m, delta_lo_m, delta_hi_m,
    paper_ade_m, paper_sign, margin_m, verdict, source, scale. Raises ValueError if the
    samples of two labels differ."""
    from metrics.scoring.displacement import ade_from_errors

    ade, counted = ade_from_errors(res.err_m, res.valid)
    pred = np.asarray(res.predictor, dtype=object)
    sel_type = np.asarray(res.actor_type, dtype=object) == actor_type
    key, actor = res.sample_keys, res.actor_keys

    def block(label):
        m = sel_type & (pred == label)
        return key[m], ade[m], counted[m]

    ref_key, _, ref_ok = block(seeds_of_row[FULL_ROW][0])
    if ref_key.size == 0:
        return []
    clusters = actor[sel_type & (pred == seeds_of_row[FULL_ROW][0])][ref_ok]

    def errors(labels):
        out = []
        for label in labels:
            k, e, ok = block(label)
            if k.shape != ref_key.shape or not np.array_equal(k, ref_key) or not np.array_equal(
                    ok, ref_ok):
                raise ValueError(f"verdict_rows: {label!r} was not scored on the samples of "
                                 f"{seeds_of_row[FULL_ROW][0]!r}")
            out.append(e[ref_ok])
        return np.stack(out)

    full = errors(seeds_of_row[FULL_ROW])
    paper_full = PAPER_TABLE2.get((FULL_ROW, actor_type))
    rows = []
    for row, labels in seeds_of_row.items():
        if row == FULL_ROW:
            continue
        err = errors(labels)
        mean, lo, hi = paired_delta(err, full, clusters, seed=seed)
        paper = PAPER_TABLE2.get((row, actor_type), PaperEffect(None, None, "not recorded"))
        margin = equivalence_margin_m(float(full.mean()), paper_full.ade_m if paper_full else None)
        rows.append({"actor_type": actor_type, "row": row, "n": int(full.shape[1]),
                     "actors": int(np.unique(clusters).size), "seeds_row": len(labels),
                     "seeds_full": len(full), "full_ade_m": float(full.mean()),
                     "row_ade_m": float(err.mean()), "delta_m": mean, "delta_lo_m": lo,
                     "delta_hi_m": hi, "paper_ade_m": paper.ade_m, "paper_sign": paper.sign,
                     "margin_m": margin, "verdict": verdict(lo, hi, paper.sign, margin),
                     "source": paper.source, "scale": scale})
    return rows


_SIGN = {None: "—", 1: "worse", -1: "better", 0: "no change"}


def verdict_table(rows: list[dict]) -> str:
    """Markdown table of `verdict_rows` output (every cell computed; none typed)."""
    head = ["actor type", "row", "ADE row / full (m)", "delta ADE (m) [95 %]", "paper (vs full)",
            "verdict", "samples / actors / seeds", "scale", "paper source"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        paper = _SIGN[r["paper_sign"]] + (f", ADE {r['paper_ade_m']:.2f}" if r["paper_ade_m"]
                                          else "")
        if r["paper_sign"] == 0:
            paper += f" (margin ±{r['margin_m']:.3f})"
        lines.append("| " + " | ".join([
            r["actor_type"], r["row"], f"{r['row_ade_m']:.3f} / {r['full_ade_m']:.3f}",
            f"{r['delta_m']:+.3f} [{r['delta_lo_m']:+.3f}, {r['delta_hi_m']:+.3f}]", paper,
            f"**{r['verdict']}**", f"{r['n']} / {r['actors']} / {r['seeds_row']} vs "
            f"{r['seeds_full']}", r["scale"], r["source"]]) + " |")
    return "\n".join(lines) + "\n"
