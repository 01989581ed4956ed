"""Computed verdicts of the study against the paper's record (`metrics.study.paper_record`).

Chou et al. 2020 (IEEE IV 2020, arXiv:1906.08469). Every paper number comes from
`paper_record` (Table I, Table II, Sec. IV-A/B); nothing here is typed from the paper.

A verdict compares a paired difference delta = error(row) - error(ref) on the same test
samples (`paired_delta`: mean over samples, 95 % interval resampling actors and, with several
training seeds, the seeds too) with the paper's difference of the same two Table II cells, read
by the rounding rule (`paper_reading`; Table II prints two decimals, one step = 0.01 m):

- |paper delta| >= 0.02 m ("directional"): *agrees* if our interval lies on the paper's side of
  0, *disagrees* if on the other side, else *inconclusive*;
- |paper delta| = 0.01 m ("rounding"): the two printed values may be 0.001 m apart, so no
  direction can be read: *within the paper's rounding* (our delta and interval are reported);
- paper delta = 0 ("tie": the true difference lies within +-0.01 m): *agrees* if our interval
  lies within +-margin, the 0.01 m step scaled from the paper's reference cell to ours
  (`tie_margin_m`), *disagrees* if wholly outside it, else *inconclusive*. Agreement is only
  reachable when our interval is narrower than 2 x margin (`tie_width_m`).

The rule applies to each Table II column: average (ade), DE@1s (de1), DE@5s (de5). Rows are
compared with the 0.2 m base row (`verdict_rows`) and, for the claims between rows of Sec. IV-B
(findings 1, 2 and 9), with each other (`claim_rows`). `paper_conflicts` lists where the paper's
text and its table disagree.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from metrics.scoring.bootstrap import actor_keys, cluster_codes, sample_keys
from metrics.scoring.displacement import cluster_bootstrap_ci, interval_side, step_index
from metrics.study import paper_record as rec
from metrics.study.paper_record import paper_conflicts, paper_reading

__all__ = ["FULL_ROW", "paired_delta", "paper_reading", "tie_margin_m", "verdict",
           "verdict_rows", "claim_rows", "paper_conflicts", "READINGS", "VERDICTS"]

FULL_ROW = rec.BASE_ROW
READINGS = ("directional", "rounding", "tie", "none")
VERDICTS = ("agrees", "disagrees", "inconclusive", "within the paper's rounding",
            "not in the paper")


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


def tie_margin_m(our_ref_m: float, paper_ref_m: float | None) -> float:
    """|delta| (m) below which our difference counts as a tie: the paper's 0.01 m step scaled
    from its reference cell to ours (no paper cell: 2 % of ours)."""
    ratio = 0.02 if not paper_ref_m else rec.ROUNDING_STEP_M / paper_ref_m
    return float(our_ref_m * ratio)


def verdict(lo: float, hi: float, paper_delta_m: float | None, margin_m: float) -> str:
    """The verdict (one of VERDICTS) of our interval [lo, hi] (m) of delta against the paper's
    difference `paper_delta_m` (m; None: the row is not in the paper) under the rounding rule
    (module doc); `margin_m` is the tie band (`tie_margin_m`)."""
    reading = paper_reading(paper_delta_m)
    if reading == "none":
        return "not in the paper"
    if reading == "rounding":
        return "within the paper's rounding"
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return "inconclusive"
    if reading == "tie":
        if -margin_m <= lo and hi <= margin_m:
            return "agrees"
        return "disagrees" if (lo > margin_m or hi < -margin_m) else "inconclusive"
    side = interval_side(lo, hi)
    if side == 0:
        return "inconclusive"
    return "agrees" if side == (1 if paper_delta_m > 0 else -1) else "disagrees"


def _get(res, name: str):
    """A column of an evaluate result, a mapping or an object with attributes."""
    return res[name] if isinstance(res, Mapping) else getattr(res, name)


class _Pairs:
    """The samples of one actor type on which `ref_label` was scored with complete 6 s ground
    truth, and every label's per-sample errors on exactly those samples."""

    def __init__(self, res, actor_type: str, ref_label: str) -> None:
        err, valid = np.asarray(_get(res, "err_m")), np.asarray(_get(res, "valid"))
        self.full = valid.all(axis=1)
        self.err = err
        self.pred = np.asarray(_get(res, "predictor"), dtype=object)
        self.sel_type = np.asarray(_get(res, "actor_type"), dtype=object) == actor_type
        shard, frame, actor = (_get(res, k) for k in ("shard", "frame", "actor_id"))
        self.key, actor_key = sample_keys(shard, frame, actor), actor_keys(shard, actor)
        self.ref_label = ref_label
        m = self._mask(ref_label)
        self.ref_key, self.ref_ok = self.key[m], self.full[m]
        self.clusters = actor_key[m][self.ref_ok]

    def _mask(self, label: str) -> np.ndarray:
        return self.sel_type & (self.pred == label)

    @property
    def empty(self) -> bool:
        return self.ref_key.size == 0

    def errors(self, labels: list[str], metric: str) -> np.ndarray:
        """(len(labels), M) per-sample errors (m) of `metric` (ade / de1 / de5). Raises
        ValueError when a label was not scored on the reference's samples."""
        out = []
        for label in labels:
            m = self._mask(label)
            if not (np.array_equal(self.key[m], self.ref_key)
                    and np.array_equal(self.full[m], self.ref_ok)):
                raise ValueError(f"verdict_rows: {label!r} was not scored on the samples of "
                                 f"{self.ref_label!r}")
            e = self.err[m][self.ref_ok]  # (M, H)
            if metric == "ade":
                out.append(e.mean(axis=1))
            else:
                out.append(e[:, step_index({"de1": 1.0, "de5": 5.0}[metric], e.shape[1])])
        return np.stack(out)


def _compare(pairs: _Pairs, row: str, ref: str, labels_row: list[str], labels_ref: list[str],
             actor_type: str, metric: str, *, seed: int, scale: str) -> dict:
    """One verdict row: row against ref on `metric`, paired, with the paper's reading."""
    err, base = pairs.errors(labels_row, metric), pairs.errors(labels_ref, metric)
    mean, lo, hi = paired_delta(err, base, pairs.clusters, seed=seed)
    p_row, p_ref = (rec.paper_value(r, actor_type, metric) for r in (row, ref))
    p_delta = rec.paper_delta_m(row, ref, actor_type, metric)
    margin = tie_margin_m(float(base.mean()), p_ref)
    return {"actor_type": actor_type, "row": row, "ref": ref, "metric": metric,
            "n": int(base.shape[1]), "actors": int(np.unique(pairs.clusters).size),
            "seeds_row": len(labels_row), "seeds_ref": len(labels_ref),
            "ref_m": float(base.mean()), "row_m": float(err.mean()), "delta_m": mean,
            "delta_lo_m": lo, "delta_hi_m": hi, "paper_row_m": p_row, "paper_ref_m": p_ref,
            "paper_delta_m": p_delta, "reading": paper_reading(p_delta), "margin_m": margin,
            "tie_width_m": 2.0 * margin, "verdict": verdict(lo, hi, p_delta, margin),
            "pairing": "paired", "scale": scale}


def verdict_rows(res, actor_type: str, seeds_of_row: dict, *, scale: str = "", seed: int = 0,
                 metrics: tuple[str, ...] = rec.METRICS) -> list[dict]:
    """Computed verdicts of every row of `seeds_of_row` against `FULL_ROW` for one actor type,
    one per row and metric (ade, de1, de5: Table II's columns).

    res: a `metrics.evaluate.evaluate` result holding every label of `seeds_of_row` (row label
    -> [predictor label per training seed], `FULL_ROW` included), each scored on the same samples
    in the same order (checked). Only samples with complete 6 s ground truth count (the ADE
    mask), for every metric. Returns dicts with: actor_type, row, ref, metric, n, actors,
    seeds_row, seeds_ref, ref_m, row_m, delta_m, delta_lo_m, delta_hi_m (metres), paper_row_m,
    paper_ref_m, paper_delta_m (Table II, None where the paper has no such row), reading,
    margin_m, tie_width_m, verdict, claim (Sec. IV-B text or ""), claim_sign, source, scale.
    Raises ValueError if the samples of two labels differ."""
    pairs = _Pairs(res, actor_type, seeds_of_row[FULL_ROW][0])
    if pairs.empty:
        return []
    rows = []
    for row, labels in seeds_of_row.items():
        if row == FULL_ROW:
            continue
        claim = rec.CLAIMS.get((row, actor_type))
        for metric in metrics:
            r = _compare(pairs, row, FULL_ROW, labels, seeds_of_row[FULL_ROW], actor_type, metric,
                         seed=seed, scale=scale)
            rows.append(r | _claim_fields(row, claim))
    return rows


def _claim_fields(row: str, claim) -> dict:
    if row in rec.NOT_IN_PAPER:
        return {"claim": "", "claim_sign": None, "source": "not in the paper (our row)"}
    return {"claim": claim.text if claim else "", "claim_sign": claim.sign if claim else None,
            "source": "Table II" + (f", {claim.source}" if claim else "")}


def claim_rows(res, actor_type: str, seeds_of_row: dict, *, scale: str = "", seed: int = 0,
               metrics: tuple[str, ...] = rec.METRICS) -> list[dict]:
    """The Sec. IV-B claims between rows (`paper_record.BETWEEN_CLAIMS`, findings 1, 2, 9) for
    one actor type, computed as paired verdicts like `verdict_rows` (same keys, plus finding).

    seeds_of_row maps a row label to its predictor labels; a row missing from it (UKF,
    Social-LSTM) is scored under its own label. Claims whose two rows are not both in `res`
    are skipped. Raises ValueError if the samples of two labels differ."""
    pred = set(np.asarray(_get(res, "predictor"), dtype=object).tolist())
    out = []
    for c in rec.BETWEEN_CLAIMS:
        if c.actor_type != actor_type:
            continue
        labels_row, labels_ref = (seeds_of_row.get(r, [r]) for r in (c.row, c.ref))
        if not set(labels_row + labels_ref) <= pred:
            continue
        pairs = _Pairs(res, actor_type, labels_ref[0])
        if pairs.empty:
            continue
        for metric in metrics:
            r = _compare(pairs, c.row, c.ref, labels_row, labels_ref, actor_type, metric,
                         seed=seed, scale=scale)
            out.append(r | {"claim": c.text, "claim_sign": c.sign, "finding": c.finding,
                            "source": f"Table II, {c.source} finding {c.finding}"})
    return out
