"""An external, multimodal predictor: "keeps going or stops", as a user would write it outside
the project (docs/predictors.md walks through it). Nothing in the project refers to this file:

    python -m metrics.evaluate --data data/urban --split all \
        --predictors cv examples.stop_or_go:make=0.3 --out out/eval_stop_or_go

`make(arg)` is the factory the spec names; ARG (here "0.3") is the probability of the "stops"
mode, default 0.2. Per actor it predicts two modes from the tracked state at the current tick:

    mode 0 "goes":  constant velocity (probability 1 - p_stop)
    mode 1 "stops": decelerates at a constant rate to a standstill within STOP_TIME_S (p_stop)

with a Laplace spread growing linearly over the horizon, 0.1 m + 0.25 m per second. `predict`
(the unimodal protocol) returns the most likely mode; `predict_modes` returns both.
"""

from __future__ import annotations

import numpy as np

from sim.types import DT_S, HORIZON, MultiModal, PredictionContext

__all__ = ["StopOrGoPredictor", "make", "STOP_TIME_S"]

STOP_TIME_S = 1.5  # s from now until the "stops" mode stands still
SPREAD0_M, SPREAD_RATE_MPS = 0.1, 0.25  # Laplace scale at t = 0 and its growth per second


class StopOrGoPredictor:
    """Two modes per actor: constant velocity, or a stop within STOP_TIME_S.

    p_stop: probability of the stop mode, in (0, 1). Raises ValueError outside that range.
    """

    predict_hz = 10.0

    def __init__(self, p_stop: float = 0.2):
        if not 0.0 < p_stop < 1.0:
            raise ValueError(f"stop_or_go: p_stop must be in (0, 1), got {p_stop}")
        self.p_stop = float(p_stop)
        self.name = "stop_or_go"

    def predict_modes(self, context: PredictionContext, actor_ids) -> MultiModal:
        """(K, 2, 60, 2) world-frame modes, (K, 2) probabilities, (K, 2, 60) Laplace spreads."""
        tracks = context.tracks
        cols = tracks.index_of(list(actor_ids))
        xy = tracks.xy_m[-1, cols][:, None, :]  # (K, 1, 2)
        vel = tracks.vel_mps[-1, cols][:, None, :]  # (K, 1, 2)
        t = (np.arange(HORIZON) + 1.0)[None, :, None] * DT_S  # (1, 60, 1) s from now
        goes = xy + vel * t
        tc = np.minimum(t, STOP_TIME_S)  # uniform deceleration: v t - v t^2 / (2 T) up to T
        stops = xy + vel * (tc - tc ** 2 / (2.0 * STOP_TIME_S))
        k = len(cols)
        modes = np.stack([goes, stops], axis=1)  # (K, 2, 60, 2)
        prob = np.tile([1.0 - self.p_stop, self.p_stop], (k, 1))
        spread = np.broadcast_to(SPREAD0_M + SPREAD_RATE_MPS * t[..., 0], (k, 2, HORIZON))
        return MultiModal(modes, prob, np.ascontiguousarray(spread), "laplace")

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, 60, 2): the most likely mode."""
        return self.predict_modes(context, actor_ids).most_likely_xy_m


def make(arg: str | None) -> StopOrGoPredictor:
    """The factory of the spec `examples.stop_or_go:make[=P_STOP]`."""
    try:
        return StopOrGoPredictor(0.2 if arg is None else float(arg))
    except ValueError as e:
        raise ValueError(f"examples.stop_or_go: ARG must be a probability in (0, 1), got {arg!r} "
                         f"({e})") from None
