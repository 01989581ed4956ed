"""What `metrics.evaluate.evaluate` returns: one frozen `EvalResult` of per-sample columns.

A row is one (sample, predictor): a sample is an actor of a shard at a frame, scored by every
predictor in the same order, so the rows of two predictors pair up by `sample_keys`. The study,
its context subsets, the paper verdicts, the multimodal section and the writers of
`metrics.evaluate` read these fields by attribute; `take(rows)` selects rows (a context subset),
`summary_rows` / `modal_rows` give the table rows of `metrics.scoring.displacement`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np

from metrics.scoring.bootstrap import actor_keys, sample_keys
from metrics.scoring.displacement import (complete, modal_metrics, modal_summary_rows,
                                          summary_rows)

__all__ = ["ModalScores", "EvalResult"]


def _take(v: np.ndarray, idx: np.ndarray) -> np.ndarray:
    return np.asarray(v)[idx]


@dataclasses.dataclass(frozen=True)
class ModalScores:
    """Per-row multimodal scores (`metrics.scoring.displacement.modal_metrics`) of N rows.

    metrics: {key of MODAL_METRICS and "closest": ((N,) float64 values, (N,) bool counted)};
        values are metres (min_ade, min_fde, brier_min_fde), 0 / 1 (miss), nats per point (nll)
        or the int64 index of the min-FDE mode (closest); 0 where not counted.
    num_modes: (N,) int64 modes M of the row's prediction (1 for a unimodal predictor).
    has_spread: (N,) bool, True where the prediction carried a spread (NLL is defined).
    prob: N (M_i,) float64 mode probabilities, one vector per row.
    """

    metrics: Mapping[str, tuple[np.ndarray, np.ndarray]]
    num_modes: np.ndarray
    has_spread: np.ndarray
    prob: tuple[np.ndarray, ...]

    def __post_init__(self):
        n = len(self.num_modes)
        if len(self.has_spread) != n or len(self.prob) != n or any(
                len(v) != n or len(ok) != n for v, ok in self.metrics.values()):
            raise ValueError(f"ModalScores: columns of different lengths (num_modes has {n})")

    @classmethod
    def of_prediction(cls, modes, gt_xy_m: np.ndarray, valid: np.ndarray) -> "ModalScores":
        """Scores of one `sim.types.MultiModal` prediction of K actors against their ground
        truth gt_xy_m (K, H, 2) metres and mask valid (K, H)."""
        scores = modal_metrics(modes.xy_m, modes.prob, gt_xy_m, valid, spread_m=modes.spread_m,
                               spread_kind=modes.spread_kind)
        return cls(scores, np.full(modes.num, modes.num_modes, dtype=np.int64),
                   np.full(modes.num, modes.spread_m is not None), tuple(modes.prob))

    @classmethod
    def concat(cls, parts: Sequence["ModalScores"]) -> "ModalScores":
        """The rows of `parts` one after another (keys of the first part)."""
        keys = list(parts[0].metrics)
        return cls({k: (np.concatenate([p.metrics[k][0] for p in parts]),
                        np.concatenate([p.metrics[k][1] for p in parts])) for k in keys},
                   np.concatenate([p.num_modes for p in parts]),
                   np.concatenate([p.has_spread for p in parts]),
                   tuple(v for p in parts for v in p.prob))

    def take(self, idx: np.ndarray) -> "ModalScores":
        """The rows at integer indices `idx`."""
        return ModalScores({k: (_take(v, idx), _take(ok, idx)) for k, (v, ok) in
                            self.metrics.items()}, _take(self.num_modes, idx),
                           _take(self.has_spread, idx), tuple(self.prob[i] for i in idx))


@dataclasses.dataclass(frozen=True)
class EvalResult:
    """Per-row results of an offline evaluation: N rows = samples x predictors.

    shard: (N,) object str, the shard folder name of the sample.
    scenario: (N,) object str, the shard's scenario.
    frame: (N,) int64, the sample's current frame in its shard.
    actor_id: (N,) object str, the sample's actor (unique within its shard).
    actor_type: (N,) object str, the actor type label (`sim.types.ActorType.label`).
    predictor: (N,) object str, the predictor label that made the row.
    err_m: (N, H) float64 per-step displacement error in metres of the most likely mode
        (`metrics.scoring.displacement.displacement`; 0.0 where `valid` is False).
    valid: (N, H) bool, True where the ground truth exists at the step.
    modal: the multimodal scores of the same rows, or None (a result built without them).
    latency_s: {predictor label: per-frame-call latencies in seconds} (not per row).
    shards: names of the shards evaluated, in order.
    Raises ValueError (at construction) for columns of different lengths.
    """

    shard: np.ndarray
    scenario: np.ndarray
    frame: np.ndarray
    actor_id: np.ndarray
    actor_type: np.ndarray
    predictor: np.ndarray
    err_m: np.ndarray
    valid: np.ndarray
    modal: ModalScores | None = None
    latency_s: Mapping[str, tuple[float, ...]] = dataclasses.field(default_factory=dict)
    shards: tuple[str, ...] = ()

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise ValueError unless every per-row column has the rows of err_m (N, H) and valid
        is err_m's shape."""
        n = self.err_m.shape[0] if np.ndim(self.err_m) == 2 else -1
        if n < 0 or np.shape(self.valid) != np.shape(self.err_m):
            raise ValueError(f"EvalResult: err_m {np.shape(self.err_m)} must be (N, H) and valid "
                             f"{np.shape(self.valid)} the same")
        for name in ("shard", "scenario", "frame", "actor_id", "actor_type", "predictor"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"EvalResult: {name} has {len(getattr(self, name))} rows, "
                                 f"err_m {n}")
        if self.modal is not None and len(self.modal.num_modes) != n:
            raise ValueError(f"EvalResult: modal has {len(self.modal.num_modes)} rows, err_m {n}")

    @property
    def num_rows(self) -> int:
        return int(self.err_m.shape[0])

    @property
    def complete(self) -> np.ndarray:
        """(N,) bool: rows whose ground truth covers the whole horizon (sequence metrics count)."""
        return complete(self.valid)

    @property
    def actor_keys(self) -> np.ndarray:
        """(N,) "SHARD/ACTOR": the bootstrap cluster of each row (`metrics.scoring.bootstrap`)."""
        return actor_keys(self.shard, self.actor_id)

    @property
    def sample_keys(self) -> np.ndarray:
        """(N,) "SHARD/FRAME/ACTOR": the sample of each row."""
        return sample_keys(self.shard, self.frame, self.actor_id)

    @property
    def is_multimodal(self) -> bool:
        """True when some row has M > 1 modes or a spread: only then do the outputs get the
        multimodal table and columns (unimodal outputs stay as they were)."""
        m = self.modal
        return m is not None and bool((m.num_modes > 1).any() or m.has_spread.any())

    def take(self, rows) -> "EvalResult":
        """The rows selected by `rows`, a (N,) bool mask or integer indices (latencies and shard
        names are kept whole)."""
        rows = np.asarray(rows)
        idx = np.flatnonzero(rows) if rows.dtype == bool else rows.astype(np.int64)
        cols = {k: _take(getattr(self, k), idx) for k in
                ("shard", "scenario", "frame", "actor_id", "actor_type", "predictor", "err_m",
                 "valid")}
        return dataclasses.replace(self, **cols,
                                   modal=None if self.modal is None else self.modal.take(idx))

    def summary_rows(self, *, seed: int = 0, group: str | None = None) -> list[dict]:
        """Table rows (`metrics.scoring.displacement.summary_rows`): per actor type [, value of
        the column `group`, e.g. "scenario"] and predictor, 95 % intervals resampling actors
        (`actor_keys`); a sample counts only where all H ground-truth steps exist."""
        return summary_rows(self.err_m, self.valid, actor_type=self.actor_type,
                            predictor=self.predictor, cluster=self.actor_keys, seed=seed,
                            group=(group, getattr(self, group)) if group else None)

    def modal_rows(self, *, seed: int = 0) -> list[dict]:
        """Multimodal table rows (`metrics.scoring.displacement.modal_summary_rows`) for every
        predictor (a unimodal one is M = 1: minADE_1 = its ADE), with the most likely mode's ADE
        of the main table beside them ("ade", "ade_lo", "ade_hi"). Raises ValueError without
        modal scores."""
        if self.modal is None:
            raise ValueError("EvalResult.modal_rows: this result has no modal scores")
        m = self.modal
        rows = modal_summary_rows(m.metrics, num_modes=m.num_modes, prob=list(m.prob),
                                  actor_type=self.actor_type, predictor=self.predictor,
                                  cluster=self.actor_keys, seed=seed)
        main = {(r["actor_type"], r["predictor"]): r for r in self.summary_rows(seed=seed)}
        for r in rows:
            ref = main[(r["actor_type"], r["predictor"])]
            r.update({k: ref[k] for k in ("ade", "ade_lo", "ade_hi")})
        return rows
