"""The ego's predictive planner: yield to VRUs predicted to enter the ego's path, else drive.

Every `1 / predict_hz` s the planner predicts all tracked VRUs within `radius_m` of the ego in ONE
`Predictor.predict` call (between calls the last prediction is reused, shifted by the ticks
elapsed). A predicted point is *in the corridor* when it projects onto the route ahead with
|lateral| <= ego_width/2 + margin_m + vru_width/2. It is a *conflict* when, at that step's time
t_h, the ego's nominal plan (accelerate at max_accel_mps2 up to the speed limit, i.e. what the ego
would do if it did not yield) occupies that arc length within +-time_buffer_s (timing-aware).
The ego then yields: it brakes to stop `stop_buffer_m` before the nearest conflict point.

Multimodal predictions (`sim.types.predict_modes`: M modes with probabilities): every mode of
probability >= `mode_min_prob` is a possible path, checked for conflicts on its own. The yield
deceleration of a conflicting mode is weighted by its probability p in the cost: with a = the
stop acceleration for that mode's conflict and a_f the acceleration the ego would otherwise take
(IDM follow), the mode asks for a_f + w (a - a_f), w = min(1, p / full_yield_prob); a mode of
p >= full_yield_prob asks for the full stop. The most demanding mode wins (ties: the nearest).
A unimodal predictor is one mode of p = 1: the full stop, exactly as before.

Acceleration = min(IDM toward the speed limit behind the lead vehicle, yield-to-VRU stop,
red-signal stop), clipped to [-emergency_decel_mps2, max_accel_mps2]. A stop is approached with
the profile a = k (sqrt(2 b d) - v) with b = half the comfortable deceleration; where that cannot stop in time,
the required deceleration v^2 / (2 d) is applied, up to the emergency limit. Nothing here
imports a predictor: any `sim.types.Predictor` works. Latency of each predictor call is recorded
in `latencies_s`. See docs/closed_loop.md.
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from sim.types import DT_S, ActorType, Prediction, PredictionContext, predict_modes

__all__ = ["PlannerConfig", "DEFAULT_PLANNER", "FMNET_PLANNER", "PlanResult", "PredictivePlanner",
           "idm_accel", "stop_accel"]


@dataclasses.dataclass(frozen=True)
class PlannerConfig:
    """Planner settings: rates in Hz, distances in m, times in s, accelerations in m/s^2."""

    predict_hz: float = 10.0
    radius_m: float = 50.0
    margin_m: float = 0.5
    time_buffer_s: float = 1.0
    stop_buffer_m: float = 2.0
    max_accel_mps2: float = 2.0
    comfort_decel_mps2: float = 3.0
    emergency_decel_mps2: float = 6.0
    headway_s: float = 1.5
    min_gap_m: float = 2.0
    approach_gain: float = 1.0
    mode_min_prob: float = 0.1  # modes below this probability are not considered paths
    full_yield_prob: float = 0.5  # a mode at least this likely gets the full yield stop

    def __post_init__(self):
        if not 0 < self.predict_hz <= 10.0 or abs(10.0 / self.predict_hz - round(10.0 / self.predict_hz)) > 1e-9:
            raise ValueError(f"PlannerConfig.predict_hz: must divide 10 Hz, got {self.predict_hz}")
        if not 0 < self.comfort_decel_mps2 <= self.emergency_decel_mps2:
            raise ValueError("PlannerConfig: 0 < comfort_decel_mps2 <= emergency_decel_mps2 required")
        if self.radius_m <= 0 or self.max_accel_mps2 <= 0:
            raise ValueError("PlannerConfig: radius_m and max_accel_mps2 must be > 0")
        if not 0 <= self.mode_min_prob <= 1 or not 0 < self.full_yield_prob <= 1:
            raise ValueError("PlannerConfig: mode_min_prob in [0, 1] and full_yield_prob in "
                             "(0, 1] required")

    @property
    def predict_every(self) -> int:
        """Ticks between predictor calls."""
        return int(round(10.0 / self.predict_hz))


DEFAULT_PLANNER = PlannerConfig()
FMNET_PLANNER = PlannerConfig(predict_hz=2.0)  # the benchmark's real-time target rate


@dataclasses.dataclass(frozen=True)
class PlanResult:
    """One planning step: accel_mps2, mode ('cruise'|'follow'|'yield'|'signal'), conflict_s_m
    (arc length of the predicted conflict yielded to, nan if none), conflict_id ('' if none),
    predicted (bool: the predictor was called this tick), conflict_mode (index of the predicted
    mode yielded to, -1 if none) and conflict_prob (its probability, nan if none)."""

    accel_mps2: float
    mode: str
    conflict_s_m: float
    conflict_id: str
    predicted: bool
    conflict_mode: int = -1
    conflict_prob: float = float("nan")


def stop_accel(v: float, d_m: float, cfg: PlannerConfig) -> float:
    """Acceleration to stop within d_m metres from speed v (m/s)."""
    if d_m <= 0.1:
        return -cfg.emergency_decel_mps2 if v > 0.05 else -cfg.comfort_decel_mps2
    need = v * v / (2 * d_m)
    if need > cfg.comfort_decel_mps2:
        return -min(need, cfg.emergency_decel_mps2)
    return cfg.approach_gain * (np.sqrt(cfg.comfort_decel_mps2 * d_m) - v)  # b = comfort / 2


def idm_accel(v, limit, lead: tuple[float, float] | None, cfg: PlannerConfig, *,
              free_floor: float | None = None):
    """IDM acceleration at speed v (m/s, scalar or array) toward `limit` (scalar or like v)
    behind `lead` (bumper gap m, lead speed m/s; gap may be an array like v), or free road when
    lead is None. `free_floor`: the free-road term a (1 - (v / limit)^4) is not let below it (a
    target under the present speed slows at most that hard); None: IDM as written."""
    a = cfg.max_accel_mps2
    r4 = (v / np.maximum(limit, 0.1)) ** 4
    q2 = 0.0
    if lead is not None:
        gap, v_lead = lead
        s_star = cfg.min_gap_m + v * cfg.headway_s + v * (v - v_lead) / (
            2 * np.sqrt(cfg.max_accel_mps2 * cfg.comfort_decel_mps2))
        q2 = (np.maximum(s_star, 0) / np.maximum(gap, 0.1)) ** 2
    if free_floor is None:
        return a * (1.0 - r4 - q2)
    return np.maximum(a * (1.0 - r4), free_floor) - a * q2


class PredictivePlanner:
    """`plan(context, ego, route, t_s)` -> PlanResult; `act(env)` -> (1,) float32 action."""

    def __init__(self, predictor, config: PlannerConfig = DEFAULT_PLANNER):
        self.predictor = predictor
        self.config = config
        self.latencies_s: list[float] = []
        self.last_prediction: Prediction | None = None
        self.last_result: PlanResult | None = None  # set by `act`
        self._ticks = 0

    def reset(self) -> None:
        self.latencies_s.clear()
        self.last_prediction = None
        self.last_result = None
        self._ticks = 0

    def act(self, env) -> np.ndarray:
        """The action for a `sim.closed_loop.env.VRUHarnessEnv` at its current tick."""
        result = self.plan(env.prediction_context(), env.ego, env.route, env.t_s)
        self.last_result = result
        return np.array([result.accel_mps2], np.float32)

    def _predict(self, context: PredictionContext, ego, t_s: float) -> bool:
        tracks = context.tracks
        vru = tracks.is_vru & tracks.valid_now
        near = np.linalg.norm(tracks.xy_now_m - ego.xy_m, axis=1) <= self.config.radius_m
        cols = np.flatnonzero(vru & near)
        ids = list(tracks.actor_ids[cols])
        if not ids:
            self.last_prediction = Prediction.empty(t_s)
            return False
        start = time.perf_counter()
        modes = predict_modes(self.predictor, context, ids)  # M = 1 for a unimodal predictor
        self.latencies_s.append(time.perf_counter() - start)
        self.last_prediction = Prediction.from_modes(t_s, tracks.actor_ids[cols],
                                                     tracks.actor_type[cols],
                                                     tracks.width_m[cols], modes)
        return True

    def plan(self, context: PredictionContext, ego, route, t_s: float) -> PlanResult:
        """Acceleration for this tick (m/s^2); calls the predictor every `predict_every` ticks."""
        cfg = self.config
        predicted = False
        if self._ticks % cfg.predict_every == 0 or self.last_prediction is None:
            predicted = self._predict(context, ego, t_s)
        self._ticks += 1
        v = ego.speed_mps
        limit = route.speed_limit_at(ego.s_m)
        a_follow = self._follow_accel(context, ego, route, limit)
        candidates = [(a_follow, "follow", np.nan, "", -1, np.nan)]
        yields = []
        for s_c, cid, m, p in zip(*self._conflicts(ego, route, t_s, limit)):
            d = s_c - ego.s_m - ego.length_m / 2 - cfg.stop_buffer_m
            a_stop = stop_accel(v, d, cfg)
            w = min(1.0, p / cfg.full_yield_prob)
            a_mode = a_stop if w >= 1.0 else a_follow + w * (a_stop - a_follow)
            yields.append((a_mode, s_c, cid, int(m), float(p)))
        if yields:
            a_y, s_c, cid, m, p = min(yields, key=lambda c: (c[0], c[1]))
            candidates.append((a_y, "yield", s_c, cid, m, p))
        sig = self._signal_stop(context, ego, route)
        if sig is not None:
            candidates.append((sig, "signal", np.nan, "", -1, np.nan))
        a, mode, s_c, cid, m, p = min(candidates, key=lambda c: c[0])
        if mode == "follow" and a >= cfg.max_accel_mps2 * 0.5 and v < limit:
            mode = "cruise"
        a = float(np.clip(a, -cfg.emergency_decel_mps2, cfg.max_accel_mps2))
        return PlanResult(a, mode, float(s_c), str(cid), predicted, m, p)

    def _nominal_s(self, ego, limit: float, t: np.ndarray) -> np.ndarray:
        """Arc length (m) of the ego's no-yield plan at times t (s) from now."""
        a, v0 = self.config.max_accel_mps2, ego.speed_mps
        v_top = max(limit, v0)
        t_acc = max(v_top - v0, 0.0) / a
        ta = np.minimum(t, t_acc)
        return ego.s_m + v0 * ta + 0.5 * a * ta ** 2 + v_top * np.maximum(t - t_acc, 0.0)

    def _conflicts(self, ego, route, t_s: float, limit: float):
        """The nearest predicted conflict ahead of every (actor, mode) of probability >=
        mode_min_prob: (s_m (C,) arc lengths, ids (C,), modes (C,) int, probs (C,))."""
        cfg = self.config
        pred = self.last_prediction
        none = (np.zeros(0), np.zeros(0, object), np.zeros(0, np.int64), np.zeros(0))
        if not pred.num:
            return none
        mm = pred.multimodal()
        shift = int(round((t_s - pred.t_s) / DT_S))
        xy = mm.xy_m[:, :, shift:]  # (K, M, H', 2) steps still in the future
        if xy.shape[2] == 0:
            return none
        k, m, h = xy.shape[:3]
        t_h = (np.arange(h) + 1) * DT_S  # (H',) s from now
        reach = self._nominal_s(ego, limit, t_h + cfg.time_buffer_s)[-1] + ego.length_m
        s, lat = route.project(xy.reshape(-1, 2), ego.s_m - ego.length_m, reach)
        s, lat = s.reshape(k, m, h), lat.reshape(k, m, h)
        half = ego.width_m / 2 + cfg.margin_m + pred.width_m[:, None, None] / 2  # (K, 1, 1)
        in_corridor = (np.abs(lat) <= half) & (s > ego.s_m - ego.length_m / 2) & (s < reach)
        lo = self._nominal_s(ego, limit, np.maximum(t_h - cfg.time_buffer_s, 0.0))
        hi = self._nominal_s(ego, limit, t_h + cfg.time_buffer_s)
        occupied = (s >= lo - ego.length_m / 2 - cfg.margin_m) & (s <= hi + ego.length_m / 2 + cfg.margin_m)
        hit = in_corridor & occupied & (mm.prob >= cfg.mode_min_prob)[:, :, None]
        s_hit = np.where(hit, s, np.inf).min(axis=2)  # (K, M) nearest conflict per mode
        kk, mi = np.nonzero(np.isfinite(s_hit))
        return s_hit[kk, mi], pred.actor_ids[kk].astype(str), mi, mm.prob[kk, mi]

    def _follow_accel(self, context, ego, route, limit: float) -> float:
        """IDM acceleration toward the speed limit behind the nearest tracked vehicle ahead."""
        return idm_accel(ego.speed_mps, limit, self._lead_vehicle(context, ego, route), self.config)

    def _lead_vehicle(self, context, ego, route) -> tuple[float, float] | None:
        """(bumper gap m, speed m/s) of the nearest tracked vehicle ahead on the route, or None."""
        tracks = context.tracks
        veh = (tracks.actor_type == ActorType.VEHICLE) & tracks.valid_now
        cols = np.flatnonzero(veh & (np.linalg.norm(tracks.xy_now_m - ego.xy_m, axis=1) < 80.0))
        if cols.size == 0:
            return None
        s, lat = route.project(tracks.xy_now_m[cols], ego.s_m, ego.s_m + 80.0)
        ahead = (s > ego.s_m + 0.5) & (np.abs(lat) < ego.width_m / 2 + 0.7)
        if not ahead.any():
            return None
        j = np.flatnonzero(ahead)[np.argmin(s[ahead])]
        c = cols[j]
        gap = s[j] - ego.s_m - (ego.length_m + tracks.length_m[c]) / 2
        return float(gap), float(np.linalg.norm(tracks.vel_now_mps[c]))

    def _signal_stop(self, context, ego, route) -> float | None:
        """Acceleration to stop at the next red (or stoppable yellow) signal on the route."""
        d = self._signal_stop_m(context, ego, route)
        return None if d is None else stop_accel(ego.speed_mps, d, self.config)

    def _signal_stop_m(self, context, ego, route) -> float | None:
        """Distance (m) from the ego's front to where it must stop for the next red (or
        stoppable yellow) signal on the route, or None when it need not stop."""
        cfg = self.config
        front = ego.s_m + ego.length_m / 2
        ahead = np.flatnonzero((route.stop_s_m > front - 0.5) & (route.stop_s_m < front + 100.0))
        if ahead.size == 0:
            return None
        i = int(ahead[0])
        state = context.signals.as_dict().get((route.stop_tls_id[i], int(route.stop_link_index[i])))
        if state is None or state in "gGoOs":
            return None
        d = route.stop_s_m[i] - front - 1.0
        v = ego.speed_mps
        if state in "yY" and v * v / (2 * max(d, 0.1)) > cfg.comfort_decel_mps2:
            return None  # cannot stop comfortably at yellow: go
        if d < -0.5 or v * v / (2 * max(d, 0.1)) > cfg.emergency_decel_mps2:
            return None  # already at / over the line: clear the junction
        return float(d)
