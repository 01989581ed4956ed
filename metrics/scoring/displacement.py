"""Masked displacement errors (metres) and the summary rows the evaluation tables print.

The one implementation of ADE / FDE / DE@t and the per-type / per-predictor summaries, with
intervals from the actor-clustered bootstrap of `metrics.scoring.bootstrap` (re-exported here):
`metrics.evaluate` (results.md, errors.parquet, the horizon plot), `metrics.study.run`, the
closed-loop scorer and the replay all compute their numbers here.

Shapes: pred, gt (K, H, 2) world-frame metres; valid (K, H) bool, True where the ground truth
exists; err_m (K, H) per-step errors in metres (as `displacement` returns them). Every function
returns its values together with a mask (STYLE: masks travel with values); masked-out values are
0.0, never averaged in.

Counting rule: ADE and FDE are sequence metrics, so a sample counts only when its mask is complete
over the whole horizon (`complete`; the evaluator only scores samples with full 6 s ground truth,
and these functions enforce the same rule for anyone else). `de_at` is a per-step metric: a sample
counts at step t when its ground truth exists at t. Steps: t_s = 1 s -> index 9, 5 s -> 49,
6 s -> 59 (index = round(t_s / dt_s) - 1, `step_index`).

Multimodal scores (M modes per sample, `sim.types.MultiModal`; modes (K, M, H, 2), prob (K, M)),
sequence metrics with the same counting rule, in `modal_metrics`:
    min_ade / min_fde   minADE_M / minFDE_M: the smallest ADE / FDE over the M modes
    miss                1.0 where minFDE_M > MISS_THRESHOLD_M (2 m; Argoverse's miss rate), else 0
    brier_min_fde       minFDE_M + (1 - p)^2, p the probability of the min-FDE mode (Argoverse 2)
    nll                 where a spread exists: -log of the mixture likelihood of the whole true
                        trajectory, sum_m p_m prod_h f(gt_h | mode m, spread), divided by H
                        (nats per point; isotropic Gaussian or radial Laplace, `sim.types`)
and `mode_calibration` (expected calibration error of the mode probabilities against "this mode
is the closest one at 6 s"). The unimodal columns (ADE, DE@t, FDE) of a multimodal prediction
score its most likely mode: the paper's columns. M = 1 gives min_ade = ADE, min_fde = FDE.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from metrics.scoring.bootstrap import (cluster_bootstrap_ci, interval_reading, interval_side,
                                       two_sample_cluster_ci)
from sim.types import DT_S, ActorType

__all__ = ["displacement", "ade", "fde", "de_at", "step_index", "complete", "ade_from_errors",
           "fde_from_errors", "de_at_from_errors", "TABLE_METRICS", "table_metrics",
           "cluster_bootstrap_ci", "two_sample_cluster_ci", "interval_side", "interval_reading",
           "summary_rows", "MISS_THRESHOLD_M", "MODAL_METRICS",
           "mode_displacement", "modal_metrics", "mode_calibration", "modal_summary_rows"]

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


# ----------------------------------------------------------------------------- multimodal

MISS_THRESHOLD_M = 2.0  # a sample is a miss when no mode ends within 2 m of the truth
# Columns of the multimodal table: key -> what it is (see `modal_metrics`).
MODAL_METRICS = {"min_ade": "minADE_M over 6 s", "min_fde": "minFDE_M at 6 s",
                 "miss": "miss rate (minFDE_M > 2 m)", "brier_min_fde": "Brier-minFDE",
                 "nll": "NLL per point (nats), where a spread exists"}


def _check_modes(modes, prob, gt, valid):
    modes = np.asarray(modes, dtype=np.float64)
    prob = np.asarray(prob, dtype=np.float64)
    if modes.ndim != 4 or modes.shape[-1] != 2 or prob.shape != modes.shape[:2]:
        raise ValueError(f"modes {modes.shape} must be (K, M, H, 2) and prob {prob.shape} (K, M)")
    gt = np.asarray(gt, dtype=np.float64)
    valid = np.asarray(valid, dtype=bool)
    if gt.shape != (modes.shape[0], *modes.shape[2:]) or valid.shape != gt.shape[:2]:
        raise ValueError(f"gt {gt.shape} must be (K, H, 2) and valid {valid.shape} (K, H) for "
                         f"modes {modes.shape}")
    return modes, prob, gt, valid


def mode_displacement(modes, gt, valid) -> tuple[np.ndarray, np.ndarray]:
    """Per-step error of every mode: ((K, M, H) metres, (K, H) valid). modes (K, M, H, 2)."""
    modes = np.asarray(modes, dtype=np.float64)
    gt, valid = np.asarray(gt, dtype=np.float64), np.asarray(valid, dtype=bool)
    if modes.ndim != 4 or gt.shape != (modes.shape[0], *modes.shape[2:]):
        raise ValueError(f"modes {modes.shape} must be (K, M, H, 2) and gt {gt.shape} (K, H, 2)")
    if valid.shape != gt.shape[:2]:
        raise ValueError(f"valid {valid.shape} must be {gt.shape[:2]}")
    diff = np.where(valid[:, None, :, None], modes - gt[:, None], 0.0)
    return np.linalg.norm(diff, axis=-1), valid.copy()


def _log_density(r_m: np.ndarray, spread_m: np.ndarray, kind: str) -> np.ndarray:
    """log f of a 2-D point at distance r_m from its mean (`sim.types.MultiModal` spreads)."""
    if kind == "gaussian":
        return -np.log(2.0 * np.pi * spread_m ** 2) - r_m ** 2 / (2.0 * spread_m ** 2)
    if kind == "laplace":
        return -np.log(2.0 * np.pi * spread_m ** 2) - r_m / spread_m
    raise ValueError(f"unknown spread kind {kind!r} (valid: gaussian, laplace)")


def modal_metrics(modes, prob, gt, valid, *, spread_m=None, spread_kind: str = "",
                  miss_m: float = MISS_THRESHOLD_M) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """{key of MODAL_METRICS: ((K,) values, (K,) counted)} plus "closest": ((K,) int64 index of
    the min-FDE mode, counted). Counted = the whole mask is set (sequence metrics); "nll" is
    counted nowhere when spread_m is None. modes (K, M, H, 2), prob (K, M), gt (K, H, 2), valid
    (K, H), spread_m (K, M, H) or None. Raises ValueError for mismatched shapes."""
    modes, prob, gt, valid = _check_modes(modes, prob, gt, valid)
    err, _ = mode_displacement(modes, gt, valid)  # (K, M, H)
    full = complete(valid)
    k = len(full)
    ade_m, fde_m = err.mean(axis=2), err[:, :, -1]  # (K, M)
    closest = np.argmin(fde_m, axis=1) if k else np.zeros(0, np.int64)
    min_fde = fde_m.min(axis=1) if k else np.zeros(0)
    p_closest = prob[np.arange(k), closest]
    out = {"min_ade": (ade_m.min(axis=1) if k else np.zeros(0)), "min_fde": min_fde,
           "miss": (min_fde > miss_m).astype(np.float64),
           "brier_min_fde": min_fde + (1.0 - p_closest) ** 2}
    out = {key: (np.where(full, v, 0.0), full.copy()) for key, v in out.items()}
    nll, counted = np.zeros(k), np.zeros(k, bool)
    if spread_m is not None:
        spread_m = np.asarray(spread_m, dtype=np.float64)
        if spread_m.shape != err.shape:
            raise ValueError(f"spread_m {spread_m.shape} must be {err.shape}")
        logf = _log_density(err, spread_m, spread_kind).sum(axis=2)  # (K, M) over the horizon
        with np.errstate(divide="ignore"):
            a = logf + np.log(prob)
        top = a.max(axis=1, keepdims=True) if k else np.zeros((0, 1))
        mix = top[:, 0] + np.log(np.exp(a - top).sum(axis=1))
        counted = full.copy()
        nll = np.where(counted, -mix / err.shape[2], 0.0)
    out["nll"] = (nll, counted)
    out["closest"] = (np.where(full, closest, 0), full.copy())
    return out


def mode_calibration(prob, closest, *, bins: int = 10) -> tuple[float, list[dict]]:
    """Expected calibration error of mode probabilities and its reliability table.

    prob: list of (M_i,) probability vectors (one per sample; M may differ between samples);
    closest: (N,) index of the mode that was closest at 6 s. Every (sample, mode) pair is one
    forecast "this mode is the closest" with probability p; forecasts are binned by p into `bins`
    equal bins on [0, 1]; ECE = sum_b (n_b / n) |mean p_b - frequency_b|. Returns (ECE, rows
    {"lo", "hi", "n", "mean_prob", "frequency"} of the non-empty bins); (nan, []) for no sample.
    """
    if len(prob) != len(closest):
        raise ValueError(f"mode_calibration: {len(prob)} probability vectors, {len(closest)} labels")
    if not len(prob):
        return float("nan"), []
    p = np.concatenate([np.asarray(v, dtype=np.float64) for v in prob])
    hit = np.concatenate([np.arange(len(v)) == int(c) for v, c in zip(prob, closest)])
    b = np.minimum((p * bins).astype(np.int64), bins - 1)
    rows, ece = [], 0.0
    for i in range(bins):
        m = b == i
        if m.any():
            mp, fr = float(p[m].mean()), float(hit[m].mean())
            ece += m.sum() / len(p) * abs(mp - fr)
            rows.append({"lo": i / bins, "hi": (i + 1) / bins, "n": int(m.sum()),
                         "mean_prob": mp, "frequency": fr})
    return float(ece), rows


def modal_summary_rows(metrics: dict[str, tuple[np.ndarray, np.ndarray]], *, num_modes, prob,
                       actor_type: Sequence[str], predictor: Sequence[str], cluster: Sequence,
                       seed: int = 0) -> list[dict]:
    """Multimodal table rows per actor type (ActorType order) and predictor (first-seen order):
    {"actor_type", "predictor", "n", "modes" (largest M), key, key_lo, key_hi for each key of
    MODAL_METRICS (nan where the row counts no sample, e.g. NLL without a spread), "ece"}.
    metrics: {key: ((N,) values, (N,) counted)} as `modal_metrics` returns them (concatenated
    over calls), "closest" included; n counts the min_ade mask. num_modes (N,); prob: N (M_i,)
    vectors; labels (N,). 95 % intervals from `cluster_bootstrap_ci` over `cluster`."""
    atype = np.array(actor_type, dtype=object)
    pred = np.array(predictor, dtype=object)
    clus = np.array(cluster, dtype=object)
    counted = np.asarray(metrics["min_ade"][1], dtype=bool)
    if not (len(atype) == len(pred) == len(clus) == len(counted) == len(prob)):
        raise ValueError("modal_summary_rows: label, mask and probability lengths differ")
    out = []
    for t in sorted(set(atype), key=lambda s: ActorType.from_label(s)):
        for name in dict.fromkeys(pred):
            m = (atype == t) & (pred == name) & counted
            if not m.any():
                continue
            row = {"actor_type": t, "predictor": name, "n": int(m.sum()),
                   "modes": int(np.asarray(num_modes)[m].max())}
            for key in MODAL_METRICS:
                values, ok = metrics[key]
                sel = m & np.asarray(ok, dtype=bool)
                v = np.asarray(values, dtype=np.float64)[sel]
                lo, hi = cluster_bootstrap_ci(v, clus[sel], seed=seed)
                row.update({key: float(v.mean()) if v.size else float("nan"),
                            f"{key}_lo": lo, f"{key}_hi": hi})
            idx = np.flatnonzero(m)
            row["ece"] = mode_calibration([prob[i] for i in idx],
                                          np.asarray(metrics["closest"][0])[idx])[0]
            out.append(row)
    return out
