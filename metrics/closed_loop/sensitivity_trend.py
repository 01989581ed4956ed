"""Does a closed-loop score worsen monotonically along one degradation axis, within the noise of
its pairs? A statistical reading of issue 24's "worsens monotonically with each degradation".

The page's test on the means (`sensitivity_page._shape`) asks the *mean* paired difference
never to move toward better from one level to the next. Where a mild level (noise 0.1 m/s,
latency 0.3 s) truly changes nothing, its mean is 0 plus sampling noise and wanders in sign;
that test then fails by chance about half the time per such level, however good the score. This
test asks what a paired design can resolve instead, in the manner of Page's test for ordered
alternatives (blocks = the (scenario, seed) pairs, treatments = the ordered levels):

1. **Trend**: per pair, the least-squares slope of the score over the level's rank (0 = the
   oracle, 1, 2, ...; `slope = sum_l (l - mean l) x_l / sum_l (l - mean l)^2`), averaged over the
   pairs that finished every level, with a 95 % percentile bootstrap interval over the pairs
   (`compare.bootstrap_mean_ci`). It must be resolved toward worse (interval excluding 0 on the
   worse side).
2. **A resolved worse end**: the last level minus the oracle, on the same pairs, resolved
   toward worse.
3. **No resolved reversal**: for every step from one level to the next (the oracle to the first
   level included), the paired difference (next - this, on the same pairs) must not be resolved
   toward better.

This is weaker than asking the means never to move toward better: a step whose mean moves
toward better by less than the pairs can resolve passes 3 (absence of evidence, not evidence of
absence), so the page reports both readings. A score that does not respond to an axis at all
(every level equal to the oracle) has slope 0 and fails 1. Only pairs that finished every level
of the axis count, so n can be below the table's. All tests use the page's bootstrap seed, so
the sentence is the same every time.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from metrics.closed_loop.compare import bootstrap_mean_ci

__all__ = ["AxisTrend", "axis_trend"]


class AxisTrend(NamedTuple):
    """slope per level step (in the score's raw units) with its interval over n pairs, whether
    the last level is resolved worse than the oracle, the steps resolved toward better
    ("0.1 -> 0.25 m/s"), and whether all three tests pass."""

    slope: float
    lo: float
    hi: float
    n: int
    end_worse: bool
    reversals: tuple
    worsens: bool


def _by_pair(rows: dict, labels: list[str], metric: str) -> np.ndarray:
    """(pairs, levels) values of `metric`, one row per (scenario, seed) that finished every
    level with a finite value."""
    cell = {}
    for sc, sd, p, v in zip(rows["scenario"], rows["seed"], rows["predictor"], rows[metric]):
        if p in labels and v is not None and np.isfinite(float(v)):
            cell[(sc, sd, p)] = float(v)
    keys = sorted({(sc, sd) for sc, sd, _ in cell})
    full = [[cell[(sc, sd, p)] for p in labels] for sc, sd in keys
            if all((sc, sd, p) in cell for p in labels)]
    return np.asarray(full, float).reshape(-1, len(labels))


def axis_trend(rows: dict, levels, metric: str, better: int, *, seed: int) -> AxisTrend:
    """The three tests (module docstring) of `metric` (better: -1 lower is better, +1 higher) on
    `levels` (level 0, the oracle, first) of a runs table's rows; an axis of one level, or no
    pair that finished every level, passes none (nan slope, n = 0)."""
    labels = [lv.label for lv in levels]
    if len(labels) < 2:
        return AxisTrend(float("nan"), float("nan"), float("nan"), 0, False, (), False)
    x = _by_pair(rows, labels, metric)
    rank = np.arange(len(labels), dtype=float) - (len(labels) - 1) / 2.0
    slopes = x @ rank / float(rank @ rank)
    slope, lo, hi = bootstrap_mean_ci(slopes, seed=seed)

    def toward_worse(lo_, hi_):
        return bool(np.isfinite(lo_) and (lo_ > 0 if better < 0 else hi_ < 0))

    _, e_lo, e_hi = bootstrap_mean_ci(x[:, -1] - x[:, 0], seed=seed)
    end_worse = toward_worse(e_lo, e_hi)
    reversals = []
    for i, (a, b) in enumerate(zip(levels[:-1], levels[1:])):
        _, s_lo, s_hi = bootstrap_mean_ci(x[:, i + 1] - x[:, i], seed=seed)
        if np.isfinite(s_lo) and (s_hi < 0 if better < 0 else s_lo > 0):
            reversals.append(f"{a.value:g} -> {b.value:g} {b.unit}")
    ok = toward_worse(lo, hi) and end_worse and not reversals
    return AxisTrend(slope, lo, hi, len(slopes), end_worse, tuple(reversals), ok)
