"""A ground-truth oracle degraded in controlled, seeded ways (issue 24): how much does the closed
loop care about prediction quality?

`DegradedOracle(Degradation(...), seed=...)` wraps `predictor.baselines.oracle.OraclePredictor`
and is bound to a truth the same way (`make_predictors(specs, truth=SOURCE)`, `with_truth`). From
the oracle's (K, H, 2) answer it applies, in this order:

1. latency (`latency_s`, s): the answer returned at tick t is the one the oracle gave at
   t - latency_s, used *as if made now* (step h is read as t + (h+1) dt), so every step lags the
   truth by latency_s. Made from the predictor's own memory of its answers, so it needs the calls
   in time order (the closed loop's planner, every tick or at a lower rate): the answer of the
   latest call at or before t - latency_s; an actor first predicted less than latency_s ago gets
   its oldest answer (lag shorter than asked; `stale_short` counts them).
2. dropped actors (`drop_frac`, 0..1): a seeded share of actors is predicted standing still at its
   tracked position now. Which actors is fixed per actor for the whole run: actor a is dropped
   when `default_rng([seed, crc32(a)]).random() < drop_frac` (the Predictor protocol asks for
   every requested id, so an actor is never omitted).
3. heading error (`heading_deg`, degrees, counter-clockwise): every predicted displacement from
   the tracked position now is rotated by that fixed angle.
4. position noise (`noise_k_mps`, m/s): per actor and call one velocity error e ~ N(0, k^2) per
   axis from the predictor's Generator; step h is offset by e * t_h, t_h = (h+1) dt, so the error
   at time t has a standard deviation sigma(t) = k t per axis and a path stays smooth (the error
   of a predictor whose velocity is off by e). `noise_tau_s` (s) says how long an actor's error
   persists from call to call: e follows an Ornstein-Uhlenbeck process of stationary standard
   deviation k and time constant tau, e <- rho e + sqrt(1 - rho^2) z with rho = exp(-dt / tau),
   dt the time since that actor's last call and z ~ N(0, k^2) drawn every call; tau = 0 (the
   default) draws afresh every call. A real predictor's error on one actor is much the same
   from one call to the next; a fresh draw every 0.1 s averages out in a planner that re-plans
   every tick.

Spec (`predictor.predictors`): `degraded_oracle=KIND:VALUE[,KIND:VALUE ...][,seed:N]` with KIND
in noise (k, m/s), noise_tau (s), latency (s), heading (deg), drop (fraction 0..1), e.g.
`noise_k0p5@degraded_oracle=noise:0.5` or `degraded_oracle=noise:0.5,noise_tau:2`. Every draw comes from one `np.random.Generator` seeded
by `seed` (keyword-only, default 0) at binding time: the same calls give the same bytes.
"""

from __future__ import annotations

import dataclasses
import time
import zlib

import numpy as np

from predictor.baselines.cv import current_columns
from predictor.baselines.oracle import FutureSource, OraclePredictor
from predictor.predictors import PredictorSpecError
from sim.types import DT_S, HORIZON, PredictionContext

__all__ = ["Degradation", "DegradedOracle", "parse_degradation", "make_degraded_oracle",
           "UNDEGRADED"]


@dataclasses.dataclass(frozen=True)
class Degradation:
    """How the oracle is degraded (module docstring). noise_k_mps >= 0 (m/s); latency_s >= 0
    (s, rounded to whole 0.1 s ticks); heading_deg (degrees, CCW); drop_frac in [0, 1];
    noise_tau_s >= 0 (s, the persistence of the noise; 0: a fresh draw every call).
    Raises ValueError for a value out of range or not finite."""

    noise_k_mps: float = 0.0
    latency_s: float = 0.0
    heading_deg: float = 0.0
    drop_frac: float = 0.0
    noise_tau_s: float = 0.0

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = float(getattr(self, f.name))
            if not np.isfinite(v):
                raise ValueError(f"Degradation.{f.name} must be finite, got {v}")
        if self.noise_k_mps < 0 or self.latency_s < 0 or self.noise_tau_s < 0:
            raise ValueError(f"Degradation: noise_k_mps, latency_s and noise_tau_s must be >= 0, "
                             f"got {self.noise_k_mps}, {self.latency_s}, {self.noise_tau_s}")
        if not 0.0 <= self.drop_frac <= 1.0:
            raise ValueError(f"Degradation.drop_frac must be in [0, 1], got {self.drop_frac}")
        if self.noise_tau_s > 0 and self.noise_k_mps == 0:
            raise ValueError("Degradation.noise_tau_s: persists the noise, so it needs "
                             "noise_k_mps > 0")

    @property
    def latency_ticks(self) -> int:
        """latency_s in whole ticks of DT_S."""
        return int(round(self.latency_s / DT_S))

    @property
    def is_identity(self) -> bool:
        """True when nothing is degraded (the plain oracle)."""
        return self == UNDEGRADED


UNDEGRADED = Degradation()

_KINDS = {"noise": "noise_k_mps", "latency": "latency_s", "heading": "heading_deg",
          "drop": "drop_frac", "noise_tau": "noise_tau_s"}


def parse_degradation(arg: str) -> tuple[Degradation, int]:
    """(Degradation, seed) of "KIND:VALUE[,KIND:VALUE ...][,seed:N]" (module docstring).
    Raises PredictorSpecError (one line, naming the ARG) for an unknown KIND, a KIND given twice,
    a value that is not a number or out of range, and a seed that is not an integer."""
    values, seed = {}, 0
    for item in (s.strip() for s in str(arg).split(",")):
        kind, sep, value = (s.strip() for s in item.partition(":"))
        if not sep or kind not in (*_KINDS, "seed"):
            raise PredictorSpecError(f"degraded_oracle={arg}: expected KIND:VALUE with KIND in "
                                     f"{', '.join((*_KINDS, 'seed'))}, got {item!r}")
        if kind in values or (kind == "seed" and "seed" in values):
            raise PredictorSpecError(f"degraded_oracle={arg}: {kind} given twice")
        try:
            number = int(value) if kind == "seed" else float(value)
        except ValueError:
            raise PredictorSpecError(f"degraded_oracle={arg}: {kind} {value!r} is not "
                                     f"{'an integer' if kind == 'seed' else 'a number'}") from None
        values[kind] = number
    seed = int(values.pop("seed", seed))
    try:
        return Degradation(**{_KINDS[k]: v for k, v in values.items()}), seed
    except ValueError as e:
        raise PredictorSpecError(f"degraded_oracle={arg}: {e}") from None


def _is_dropped(actor_id, frac: float, seed: int) -> bool:
    """Whether `actor_id` is one of the dropped share (fixed per actor, seed and frac)."""
    if frac <= 0.0:
        return False
    key = zlib.crc32(str(actor_id).encode())
    return bool(np.random.default_rng([seed, key]).random() < frac)


class DegradedOracle:
    """The oracle, degraded (module docstring). Attributes: name, predict_hz (10), horizon,
    degradation, seed, last_latency_s, fill_fraction (of the wrapped oracle), stale_short (answers
    with a shorter lag than latency_s asked), dropped (ids predicted standing still so far)."""

    name = "degraded_oracle"
    predict_hz = 10.0

    def __init__(self, degradation: Degradation = UNDEGRADED, source: FutureSource | None = None,
                 *, seed: int = 0, horizon: int = HORIZON):
        self.degradation = degradation
        self.seed = int(seed)
        self.horizon = horizon
        self._oracle = OraclePredictor(source, horizon=horizon)
        self._rng = np.random.default_rng(self.seed)
        self._memory: dict[int, dict] = {}  # frame -> {actor id: (H, 2) oracle answer}
        self._noise: dict = {}  # actor id -> (t_s of its last call, (2,) velocity error m/s)
        self.last_latency_s = float("nan")
        self.stale_short = 0
        self.dropped: set = set()

    @property
    def is_bound(self) -> bool:
        return self._oracle.is_bound

    @property
    def fill_fraction(self) -> float:
        """The wrapped oracle's fraction of held steps (`OraclePredictor.fill_fraction`)."""
        return self._oracle.fill_fraction

    def with_truth(self, source: FutureSource) -> "DegradedOracle":
        """A new degraded oracle answering from `source`, with a fresh Generator and memory.
        Raises TypeError if `source` has no `future_xy`."""
        return DegradedOracle(self.degradation, source, seed=self.seed, horizon=self.horizon)

    def predict(self, context: PredictionContext, actor_ids) -> np.ndarray:
        """(K, H, 2) float64 world-frame positions, degraded (module docstring). Raises what
        `OraclePredictor.predict` raises (RuntimeError when unbound, KeyError / ValueError for an
        id not tracked now)."""
        start = time.perf_counter()
        ids = list(actor_ids)
        xy = self._oracle.predict(context, ids)  # (K, H, 2)
        now = context.tracks.xy_m[-1, current_columns(context.tracks, ids)]  # (K, 2)
        d = self.degradation
        if d.latency_ticks:
            xy = self._stale(context, ids, xy)
        if d.drop_frac > 0:
            drop = np.array([_is_dropped(a, d.drop_frac, self.seed) for a in ids], bool)
            xy[drop] = now[drop, None, :]
            self.dropped.update(a for a, k in zip(ids, drop) if k)
        if d.heading_deg:
            c, s = np.cos(np.radians(d.heading_deg)), np.sin(np.radians(d.heading_deg))
            rel = xy - now[:, None, :]
            xy = now[:, None, :] + rel @ np.array([[c, s], [-s, c]])  # CCW: (x, y) -> R (x, y)
        if d.noise_k_mps > 0:
            t_s = (np.arange(self.horizon) + 1) * DT_S  # (H,)
            err = self._rng.normal(0.0, d.noise_k_mps, size=(len(ids), 1, 2))  # (K, 1, 2) m/s
            if d.noise_tau_s > 0:
                err = self._persist(float(context.tracks.t_s[-1]), ids, err)
            xy = xy + err * t_s[None, :, None]
        self.last_latency_s = time.perf_counter() - start
        return np.ascontiguousarray(xy, dtype=np.float64)

    def _persist(self, t_now_s: float, ids: list, z: np.ndarray) -> np.ndarray:
        """(K, 1, 2) velocity errors of the Ornstein-Uhlenbeck step (module docstring, step 4)
        from this call's draws z; remembers them per actor."""
        tau = self.degradation.noise_tau_s
        out = z.copy()
        for k, a in enumerate(ids):
            if a in self._noise:
                t_last, e = self._noise[a]
                rho = float(np.exp(-max(t_now_s - t_last, 0.0) / tau))
                out[k, 0] = rho * e + np.sqrt(1.0 - rho * rho) * z[k, 0]
            self._noise[a] = (t_now_s, out[k, 0].copy())
        if len(self._noise) > 4 * max(len(ids), 64):  # forget actors not predicted for 10 tau
            self._noise = {a: v for a, v in self._noise.items() if t_now_s - v[0] <= 10 * tau}
        return out

    def _stale(self, context: PredictionContext, ids: list, xy: np.ndarray) -> np.ndarray:
        """The answers of latency_ticks ago (module docstring, step 1); remembers this one."""
        frame = int(round(float(context.tracks.t_s[-1]) / DT_S))
        lag = self.degradation.latency_ticks
        self._memory[frame] = {a: xy[k].copy() for k, a in enumerate(ids)}
        for old in [f for f in self._memory if f < frame - lag - 2 * self.horizon]:
            del self._memory[old]
        frames = sorted(self._memory)
        out = xy.copy()
        for k, a in enumerate(ids):
            have = [f for f in frames if a in self._memory[f]]
            due = [f for f in have if f <= frame - lag]
            pick = due[-1] if due else have[0]
            self.stale_short += not due
            out[k] = self._memory[pick][a]
        return out


def make_degraded_oracle(arg: str | None) -> DegradedOracle:
    """The "degraded_oracle" factory of `predictor.predictors`: an unbound DegradedOracle of the
    ARG "KIND:VALUE[,...][,seed:N]" (`parse_degradation`); `make_predictors(specs, truth=SOURCE)`
    binds it. Raises PredictorSpecError without an ARG or for a bad one."""
    if arg is None:
        raise PredictorSpecError("predictor 'degraded_oracle' needs an ARG: "
                                 "degraded_oracle=KIND:VALUE (noise, noise_tau, latency, "
                                 "heading, drop)")
    degradation, seed = parse_degradation(arg)
    return DegradedOracle(degradation, seed=seed)
