"""Masked displacement errors (metres) and the summary rows the evaluation tables print.

The one implementation of ADE / FDE / DE@t, the actor-clustered bootstrap and the per-type /
per-predictor summaries: `metrics.evaluate` (results.md, errors.parquet, the horizon plot),
`metrics.study`, the closed-loop scorer and the replay all compute their numbers here.

Shapes: pred, gt (K, H, 2) world-frame metres; valid (K, H) bool, True where the ground truth
exists; err_m (K, H) per-step errors in metres (as `displacement` returns them). Every function
returns its values together with a mask (STYLE: masks travel with values); masked-out values are
0.0, never averaged in.

Counting rule: ADE and FDE are sequence metrics, so a sample counts only when its mask is complete
over the whole horizon (`complete`; the evaluator only scores samples with full 6 s ground truth,
and these functions enforce the same rule for anyone else). `de_at` is a per-step metric: a sample
counts at step t when its ground truth exists at t. Steps: t_s = 1 s -> index 9, 5 s -> 49,
6 s -> 59 (index = round(t_s / dt_s) - 1, `step_index`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sim.types import DT_S, ActorType

__all__ = ["displacement", "ade", "fde", "de_at", "step_index", "complete", "ade_from_errors",
           "fde_from_errors", "de_at_from_errors", "TABLE_METRICS", "table_metrics",
           "cluster_bootstrap_ci", "summary_rows"]

# Columns of the evaluation tables: key -> what it is (see `table_metrics`).
TABLE_METRICS = {"ade": "ADE over the horizon (6 s)", "de1": "displacement at 1 s",
                 "de5": "displacement at 5 s", "fde6": "FDE, the last step (6 s)"}


def _check(pred, gt, valid) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if pred.ndim != 3 or pred.shape[-1] != 2 or pred.shape != gt.shape or pred.shape[1] < 1:
        raise ValueError(f"pred {pred.shape} and gt {gt.shape} must both be (K, H>=1, 2)")
    if valid.shape != pred.shape[:2]:
        raise ValueError(f"valid {valid.shape} must be {pred.shape[:2]}")
    return pred, gt, valid


def _check_errors(err_m, valid) -> tuple[np.ndarray, np.ndarray]:
    """Per-step errors as given (float32 stays float32) and their mask; raises ValueError."""
    err_m = np.asarray(err_m)
    valid = np.asarray(valid, dtype=bool)
    if not np.issubdtype(err_m.dtype, np.floating):
        err_m = err_m.astype(np.float64)
    if err_m.ndim != 2 or err_m.shape[1] < 1 or valid.shape != err_m.shape:
        raise ValueError(f"err {err_m.shape} must be (K, H>=1) and valid {valid.shape} the same")
    return err_m, valid


def displacement(pred, gt, valid) -> tuple[np.ndarray, np.ndarray]:
    """Euclidean error per step: ((K, H) metres, (K, H) valid).

    Raises ValueError unless pred and gt are (K, H, 2) with H >= 1 and valid is (K, H).
    """
    pred, gt, valid = _check(pred, gt, valid)
    diff = np.where(valid[..., None], pred - gt, 0.0)  # NaNs in masked gt cannot leak
    return np.linalg.norm(diff, axis=-1), valid.copy()


def complete(valid) -> np.ndarray:
    """(K,) bool: True where the (K, H) mask covers the whole horizon (sequence metrics count)."""
    valid = np.asarray(valid, dtype=bool)
    if valid.ndim != 2:
        raise ValueError(f"valid {valid.shape} must be (K, H)")
    return valid.all(axis=1)


def ade_from_errors(err_m, valid) -> tuple[np.ndarray, np.ndarray]:
    """ADE of per-step errors: ((K,) metres, (K,) valid iff the whole mask is)."""
    err_m, valid = _check_errors(err_m, valid)
    full = complete(valid)
    return np.where(full, err_m.mean(axis=1), 0.0), full


def fde_from_errors(err_m, valid) -> tuple[np.ndarray, np.ndarray]:
    """FDE (last step) of per-step errors: ((K,) metres, (K,) valid iff the whole mask is)."""
    err_m, valid = _check_errors(err_m, valid)
    full = complete(valid)
    return np.where(full, err_m[:, -1], 0.0), full


def de_at_from_errors(err_m, valid, t_s: float, *,
                      dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """Error at t_s after now: ((K,) metres, (K,) valid at that step). Raises ValueError."""
    err_m, valid = _check_errors(err_m, valid)
    i = step_index(t_s, err_m.shape[1], dt_s=dt_s)
    return np.where(valid[:, i], err_m[:, i], 0.0), valid[:, i].copy()


def ade(pred, gt, valid) -> tuple[np.ndarray, np.ndarray]:
    """Average displacement error: ((K,) metres, (K,) valid); valid iff the whole mask is."""
    return ade_from_errors(*displacement(pred, gt, valid))


def fde(pred, gt, valid) -> tuple[np.ndarray, np.ndarray]:
    """Final displacement error (last step): ((K,) metres, (K,) valid iff the whole mask is)."""
    return fde_from_errors(*displacement(pred, gt, valid))


def step_index(t_s: float, horizon: int, *, dt_s: float = DT_S) -> int:
    """Index of the step predicting t_now + t_s. Raises ValueError if off the grid or horizon."""
    steps = t_s / dt_s
    idx = int(round(steps)) - 1
    if abs(steps - round(steps)) > 1e-6 or not 0 <= idx < horizon:
        raise ValueError(f"t_s={t_s} is not a step of a {horizon}-step horizon at dt={dt_s} s")
    return idx


def de_at(pred, gt, valid, t_s: float, *, dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """Displacement error at time t_s after now: ((K,) metres, (K,) valid at that step)."""
    return de_at_from_errors(*displacement(pred, gt, valid), t_s, dt_s=dt_s)


def table_metrics(err_m, valid, *, dt_s: float = DT_S) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{key of TABLE_METRICS: ((K,) metres, (K,) counted)} of (K, H) per-step errors.

    Raises ValueError for mismatched shapes or a horizon shorter than 5 s.
    """
    return {"ade": ade_from_errors(err_m, valid),
            "de1": de_at_from_errors(err_m, valid, 1.0, dt_s=dt_s),
            "de5": de_at_from_errors(err_m, valid, 5.0, dt_s=dt_s),
            "fde6": fde_from_errors(err_m, valid)}


def cluster_bootstrap_ci(values, clusters, *, seed: int = 0, n: int = 1000,
                         level: float = 0.95) -> tuple[float, float]:
    """Percentile interval of the mean of `values` (M,), resampling whole clusters (M,) labels.

    One actor is scored at many frames, so its samples are not independent and a per-sample
    bootstrap would give intervals that are too narrow; a label per sample gives the plain
    bootstrap. (nan, nan) for no values. The resampling order (clusters sorted as strings, one
    (n, C) draw) is part of the committed tables: keep it.
    """
    values = np.asarray(values, dtype=np.float64)
    if len(values) == 0:
        return float("nan"), float("nan")
    _, inv = np.unique(np.asarray(clusters).astype(str), return_inverse=True)
    sums = np.bincount(inv, weights=values)
    counts = np.bincount(inv).astype(np.float64)
    pick = np.random.default_rng(seed).integers(0, len(sums), size=(n, len(sums)))
    means = sums[pick].sum(axis=1) / counts[pick].sum(axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(means, a)), float(np.quantile(means, 1.0 - a))


def summary_rows(err_m, valid, *, actor_type: Sequence[str], predictor: Sequence[str],
                 cluster: Sequence, seed: int = 0,
                 group: tuple[str, Sequence] | None = None) -> list[dict]:
    """Table rows per actor type (ActorType order), group value (sorted) and predictor (first-seen
    order): {"actor_type", "predictor", "n"[, group name], key, key_lo, key_hi for each key of
    TABLE_METRICS}. n counts the samples with complete masks (the ADE mask); each column averages
    the row's samples its own mask counts, with a 95 % interval from `cluster_bootstrap_ci` over
    `cluster` (M,) (the actor). err_m, valid: (M, H); the label sequences (M,). Rows with no
    counted sample are left out. Raises ValueError for mismatched lengths.
    """
    metrics = table_metrics(err_m, valid)
    counted = metrics["ade"][1]
    labels = {"actor_type": actor_type, "predictor": predictor, "cluster": cluster}
    if group is not None:
        labels["group"] = group[1]
    cols = {k: np.array(v, dtype=object) for k, v in labels.items()}
    for k, v in cols.items():
        if v.shape != counted.shape:
            raise ValueError(f"summary_rows: {k} has {len(v)} entries for {len(counted)} samples")
    atype, pred, grp = cols["actor_type"], cols["predictor"], cols.get("group")
    if grp is None:
        grp = np.full(len(pred), "", dtype=object)
    out = []
    for t in sorted(set(atype), key=lambda s: ActorType.from_label(s)):
        for g in sorted(set(grp)):
            for p in dict.fromkeys(pred):
                m = (atype == t) & (pred == p) & (grp == g) & counted
                if m.any():
                    out.append(_row(metrics, m, cols["cluster"], seed, t, p,
                                    None if group is None else (group[0], g)))
    return out


def _row(metrics: dict, m: np.ndarray, cluster: np.ndarray, seed: int, actor_type: str,
         predictor: str, group: tuple[str, object] | None) -> dict:
    row = {"actor_type": actor_type, "predictor": predictor, "n": int(m.sum())}
    if group is not None:
        row[group[0]] = group[1]
    for key, (values, valid) in metrics.items():
        sel = m & valid
        v = values[sel]
        lo, hi = cluster_bootstrap_ci(v, cluster[sel], seed=seed)
        row.update({key: float(v.mean()), f"{key}_lo": float(lo), f"{key}_hi": float(hi)})
    return row
