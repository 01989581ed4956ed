"""The actor-clustered bootstrap and the sample / actor keys it resamples.

One actor is scored at many frames, so its samples are not independent; every interval of the
project resamples whole clusters (an actor of a shard, a (scenario, seed) pair, ...) instead of
samples. This module is the one implementation: `cluster_bootstrap_means` draws the bootstrap
means, `cluster_bootstrap_ci` / `two_sample_cluster_ci` turn them into percentile intervals, and
`metrics.study.paper.paired_delta` (training seeds, then actors) and
`metrics.closed_loop.compare` (one cluster per (scenario, seed) pair) resample with the same
cluster codes (`cluster_codes`).

The resampling order is part of the committed tables: clusters are coded in sorted order (as
strings; integer labels in their numeric order) and one (n, C) integer draw per side is made
from the caller's `np.random.Generator`. Keep both.

Keys: `actor_keys(shard, actor_id)` -> "SHARD/ACTOR" (an actor id is unique only within its
shard), `sample_keys(shard, frame, actor_id)` -> "SHARD/FRAME/ACTOR" (one scored sample).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = ["KEY_SEP", "actor_keys", "sample_keys", "cluster_codes", "cluster_bootstrap_means",
           "cluster_bootstrap_ci", "two_sample_cluster_ci", "interval_side", "interval_reading"]

KEY_SEP = "/"  # between the parts of a key: shard names and actor ids hold no '/'


def actor_keys(shard: Sequence, actor_id: Sequence) -> np.ndarray:
    """(N,) object array of "SHARD/ACTOR": the actor cluster of each sample. Raises ValueError
    for sequences of different lengths."""
    if len(shard) != len(actor_id):
        raise ValueError(f"actor_keys: {len(shard)} shards for {len(actor_id)} actor ids")
    return np.array([f"{s}{KEY_SEP}{a}" for s, a in zip(shard, actor_id)], dtype=object)


def sample_keys(shard: Sequence, frame: Sequence, actor_id: Sequence) -> np.ndarray:
    """(N,) object array of "SHARD/FRAME/ACTOR": one key per scored sample (a predictor's rows
    are paired with another's by it). Raises ValueError for sequences of different lengths."""
    if not len(shard) == len(frame) == len(actor_id):
        raise ValueError(f"sample_keys: {len(shard)} shards, {len(frame)} frames, "
                         f"{len(actor_id)} actor ids")
    return np.array([f"{s}{KEY_SEP}{int(f)}{KEY_SEP}{a}" for s, f, a in zip(shard, frame, actor_id)],
                    dtype=object)


def cluster_codes(clusters) -> np.ndarray:
    """(M,) int64 code of each sample's cluster, 0..C-1 in sorted cluster order (labels sorted as
    strings; an integer array in its numeric order)."""
    c = np.asarray(clusters)
    if not np.issubdtype(c.dtype, np.integer):
        c = c.astype(str)
    return np.unique(c, return_inverse=True)[1].reshape(-1).astype(np.int64)


def cluster_bootstrap_means(values, clusters, *, rng: np.random.Generator,
                            n: int = 1000) -> np.ndarray:
    """(n,) bootstrap means of `values` (M,): each draw picks C clusters with replacement (one
    (n, C) draw from `rng`) and averages all their samples. Raises ValueError for no values or
    mismatched lengths."""
    values = np.asarray(values, dtype=np.float64)
    codes = cluster_codes(clusters)
    if values.ndim != 1 or codes.shape != values.shape or not len(values):
        raise ValueError(f"cluster_bootstrap_means: values {values.shape} and clusters "
                         f"{codes.shape} must be the same non-empty (M,)")
    sums = np.bincount(codes, weights=values)
    counts = np.bincount(codes).astype(np.float64)
    pick = rng.integers(0, len(sums), size=(n, len(sums)))
    return sums[pick].sum(axis=1) / counts[pick].sum(axis=1)


def _interval(means: np.ndarray, level: float) -> tuple[float, float]:
    a = (1.0 - level) / 2.0
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def cluster_bootstrap_ci(values, clusters, *, seed: int = 0, n: int = 1000,
                         level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the mean of `values` (M,), resampling whole clusters (M,) labels
    (`cluster_bootstrap_means`, `np.random.default_rng(seed)`); a label per sample gives the plain
    bootstrap. (nan, nan) for no values."""
    if len(values) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    return _interval(cluster_bootstrap_means(values, clusters, rng=rng, n=n), level)


def two_sample_cluster_ci(a, clusters_a, b, clusters_b, *, seed: int = 0, n: int = 1000,
                          level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of mean(b) - mean(a) for two samples that share no clusters (two
    runs with different actors: nothing to pair), resampling the clusters of each side
    independently (b's draw first, then a's, from one generator). (nan, nan) when a side is
    empty."""
    if len(a) == 0 or len(b) == 0:
        return float("nan"), float("nan")
    rng = np.random.default_rng(seed)
    mb = cluster_bootstrap_means(b, clusters_b, rng=rng, n=n)
    return _interval(mb - cluster_bootstrap_means(a, clusters_a, rng=rng, n=n), level)


def interval_side(lo: float, hi: float) -> int | None:
    """Where an interval of a difference lies: +1 above 0, -1 below 0, 0 containing 0, None when
    there is no interval (nan). The one reading of "is there a difference" every table uses."""
    if not (np.isfinite(lo) and np.isfinite(hi)):
        return None
    return 1 if lo > 0 else -1 if hi < 0 else 0


def interval_reading(lo: float, hi: float, subject: str, *, level: str = "95 %") -> str:
    """'SUBJECT higher' / 'SUBJECT lower' / 'no difference at 95 %' / 'no interval' from the
    interval of (SUBJECT - reference)."""
    side = interval_side(lo, hi)
    if side is None:
        return "no interval"
    return {1: f"{subject} higher", -1: f"{subject} lower", 0: f"no difference at {level}"}[side]
