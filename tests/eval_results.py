"""`EvalResult`s built in code for the tests of the evaluation tables, the study and its subsets."""

from __future__ import annotations

import numpy as np

from metrics.scoring.eval_result import EvalResult, ModalScores

H = 60


def eval_result(*, err_m, actor_type, predictor, valid=None, shard=None, scenario=None,
                frame=None, actor_id=None, modal=None, latency_s=None, shards=("s",)) -> EvalResult:
    """An EvalResult of N rows: err_m (N, 60) metres; the label columns given or defaulted
    (shard and scenario "s", frame 0, a distinct actor "a{i}" per row: each row its own cluster)."""
    err_m = np.asarray(err_m, dtype=np.float64)
    n = len(err_m)

    def col(v, default, dtype=object):
        return np.asarray(default if v is None else v, dtype=dtype)

    return EvalResult(shard=col(shard, ["s"] * n), scenario=col(scenario, ["s"] * n),
                      frame=col(frame, [0] * n, np.int64),
                      actor_id=col(actor_id, [f"a{i}" for i in range(n)]),
                      actor_type=col(actor_type, None), predictor=col(predictor, None),
                      err_m=err_m, valid=np.ones((n, H), bool) if valid is None else valid,
                      modal=modal, latency_s=latency_s or {}, shards=tuple(shards))


def constant_errors(errors_by_pred: dict, **columns) -> EvalResult:
    """Rows of pedestrians whose error is the same at every step: {predictor: (k,) metres}."""
    preds, err = [], []
    for name, e in errors_by_pred.items():
        preds += [name] * len(e)
        err.append(np.repeat(np.asarray(e, dtype=float)[:, None], H, axis=1))
    columns.setdefault("actor_type", ["pedestrian"] * len(preds))
    return eval_result(err_m=np.concatenate(err), predictor=preds, **columns)


def modal_scores(metrics: dict, n: int) -> ModalScores:
    """ModalScores of n unimodal rows (M = 1, probability 1, no spread) with the given metric
    columns {key: ((n,) values, (n,) counted)}."""
    return ModalScores(metrics, np.ones(n, np.int64), np.zeros(n, bool),
                       tuple(np.ones(1) for _ in range(n)))
