"""Ground-truth oracle: returns the true future, an upper bound for every metric.

A `PredictionContext` carries no future, so the oracle must be handed one. The one way to do it
is a `FutureSource`: an object whose `future_xy(context, actor_ids)` returns the true centroids
(K, H, 2) and their mask (K, H) for the H ticks after the context's current tick. The registry's
"oracle" factory builds an *unbound* oracle; whoever owns the ground truth binds it:

    predictors = make_predictors(specs, truth=ShardFuture(shard))   # built bound (a dataset shard)
    predictors = bind_truth(predictors, ShardFuture(shard))         # rebound to another shard

(the closed loop binds it to a recording of a first pass, `metrics.closed_loop.run`). Where the truth
is missing (the actor left, the recording ended) the oracle holds the last known position,
starting at the tracked position now, so a trajectory never jumps to the origin;
`fill_fraction` is the fraction of steps so filled since the oracle was bound. Calling `predict`
on an unbound oracle raises RuntimeError.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Any, Protocol, runtime_checkable

import numpy as np

from predictor.baselines.cv import current_columns
from predictor.predictors import bind_truth, reject_arg  # bind_truth: re-exported here
from sim.types import DT_S, HORIZON, PredictionContext

__all__ = ["FutureSource", "ShardFuture", "OraclePredictor", "bind_truth", "hold_last", "make_oracle"]


@runtime_checkable
class FutureSource(Protocol):
    """Ground truth an oracle answers from."""

    def future_xy(self, context: PredictionContext,
                  actor_ids: list) -> tuple[np.ndarray, np.ndarray]:
        """(xy (K, H, 2) float world metres, valid (K, H) bool) of the K ids at t_now + (h+1) dt;
        xy is ignored where valid is False."""
        ...


@dataclasses.dataclass(frozen=True)
class ShardFuture:
    """FutureSource of a dataset shard (`sim.dataset.Shard`). With `frame` None (one binding per
    shard) the frame is that of the context's current tick (frame f ends at t = (f + 1) * DT_S,
    `Shard.time_of`); with a frame, every context is read as that frame's."""

    shard: Any
    frame: int | None = None

    def frame_of(self, context: PredictionContext) -> int:
        """The shard frame whose truth answers `context`."""
        if self.frame is not None:
            return int(self.frame)
        return int(round(float(context.tracks.t_s[-1]) / DT_S)) - 1

    def future_xy(self, context: PredictionContext,
                  actor_ids: list) -> tuple[np.ndarray, np.ndarray]:
        return self.shard.future(self.frame_of(context), list(actor_ids))


def hold_last(xy: np.ndarray, valid: np.ndarray, start_xy: np.ndarray) -> np.ndarray:
    """(K, H, 2) copy of xy whose invalid steps hold the last valid position, or start_xy (K, 2)
    before the first valid one."""
    out = np.array(xy, dtype=np.float64)
    last = np.asarray(start_xy, dtype=np.float64).reshape(-1, 2).copy()
    for h in range(out.shape[1]):
        last = np.where(valid[:, h, None], out[:, h], last)
        out[:, h] = last
    return out


class OraclePredictor:
    """Predicts the ground truth of a `FutureSource` (see the module docstring).

    `with_truth` returns a new, bound oracle with fresh fill counters; this one stays as it was.
    Attributes: horizon (steps), predict_hz (10: every tick), last_latency_s, fill_fraction.
    """

    name = "oracle"
    predict_hz = 10.0

    def __init__(self, source: FutureSource | None = None, *, horizon: int = HORIZON):
        if source is not None and not isinstance(source, FutureSource):
            raise TypeError(f"source must have future_xy(context, ids), "
                            f"got {type(source).__name__}")
        self._source = source
        self.horizon = horizon
        self.last_latency_s = float("nan")
        self._filled = 0
        self._steps = 0

    @property
    def is_bound(self) -> bool:
        return self._source is not None

    @property
    def fill_fraction(self) -> float:
        """Fraction of predicted steps filled by holding a position (0.0 before any step)."""
        return self._filled / max(self._steps, 1)

    def with_truth(self, source: FutureSource) -> "OraclePredictor":
        """A new oracle answering from `source`. Raises TypeError if it has no `future_xy`."""
        return OraclePredictor(source, horizon=self.horizon)

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, H, 2) float64 ground truth, missing steps held (module docstring).

        Raises RuntimeError if unbound, KeyError / ValueError for an id not tracked / not tracked
        now, ValueError if the source returns other shapes.
        """
        if self._source is None:
            raise RuntimeError("oracle is not bound to a ground truth: call "
                               "OraclePredictor.with_truth(source) first")
        start = time.perf_counter()
        ids = list(actor_ids)
        cols = current_columns(context.tracks, ids)
        xy, valid = self._source.future_xy(context, ids)
        xy, valid = np.asarray(xy, dtype=np.float64), np.asarray(valid, dtype=bool)
        want = (len(ids), self.horizon)
        if xy.shape != (*want, 2) or valid.shape != want:
            raise ValueError(f"oracle source returned shapes {xy.shape}, {valid.shape}; "
                             f"expected {(*want, 2)}, {want}")
        out = hold_last(xy, valid, context.tracks.xy_m[-1, cols])
        self._filled += int((~valid).sum())
        self._steps += int(valid.size)
        self.last_latency_s = time.perf_counter() - start
        return out


def make_oracle(arg: str | None) -> OraclePredictor:
    """The "oracle" factory of `predictor.predictors`: an unbound OraclePredictor (it takes no
    ARG); `make_predictors(specs, truth=SOURCE)` binds it."""
    reject_arg("oracle", arg)
    return OraclePredictor()
