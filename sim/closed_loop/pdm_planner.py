"""A PDM-Closed-style planner: a set of IDM speed proposals scored on predicted VRU occupancy.

After Dauner et al. 2023 ("Parting with Misconceptions about Learning-based Vehicle Motion
Planning", PDM-Closed), reduced to the ego's one route (no lateral offsets). Every tick:

1. **Proposals.** IDM toward `speed_fractions` x the speed limit, a comfortable stop
   (-comfort_decel) and an emergency stop (-emergency_decel), each also bounded by the nearest
   tracked vehicle ahead (IDM, the lead held at its present speed; the full-speed proposal's
   first step is the baseline planner's IDM) and a red signal's stop line (the baseline's stop
   law). Each is rolled out `horizon_s` at 10 Hz; a target under the present speed slows at most
   at comfort_decel (IDM's free-road term is floored there).
2. **Predicted occupancy.** The predictor is called as by `PredictivePlanner` (same rate, radius
   and reuse between calls); each VRU mode of probability >= mode_min_prob is projected on the
   route. A rollout step *collides* with a mode when the ego moves at that step (> moving_mps)
   and the mode's predicted point at the same time lies in the ego's box (`_box`: front and back
   on the route, the body the chord between them, as SUMO places a vehicle) grown by e = max(VRU
   length, width)
   / 2: |lat| <= width/2 + margin + e, and from the ego's rear zone (rear + `rear_zone_m`: a VRU
   coming up from behind is not the ego's to avoid, as in nuPlan's at-fault rule) to its front +
   margin + e + `front_buffer_m`. A step is a *TTC violation*
   when the box, moved on at that step's speed (> ttc_moving_mps), reaches the point within
   `ttc_s` (checked every 0.1 s).
3. **Score** (PDM's form): no_collision x (w_ttc TTC + w_progress progress + w_comfort comfort)
   / (sum of weights), with no_collision and TTC the probabilities, over the actors, of no
   colliding / violating mode (product over actors of 1 - the summed probability of the actor's
   colliding modes), progress the proposal's arc length over the longest of the candidates
   (1 when that is under `progress_min_m`), comfort 1 when the rollout's accelerations stay
   within nuPlan's comfort bounds [-4.05, 2.40] m/s^2 (the step that comes to rest is left out:
   at 10 Hz it ends a stop with whatever speed is left).
4. **Choice**, safety first: the candidates are the proposals whose collision probability is
   the lowest (within 1e-6); among them the best score, proposals within `score_tol` of it
   counting as tied and the one with the highest speed target winning (so ending a few cm
   further does not pick a slower plan). When even the lowest collision probability is 1 (within
   1e-6), the proposal whose first collision comes latest (ties: the slower one). The ego takes
   the chosen rollout's first acceleration.

`PlanResult.mode` is "yield" when VRU predictions cost the full-speed proposal (a collision or
TTC violation) and a slower one was chosen (conflict_id: the VRU most likely to collide with the
full-speed rollout, else the one most likely to violate its TTC; conflict_mode its most likely
such mode; conflict_s_m its nearest predicted point in the corridor ahead, nan if none), else
"signal", "follow" or "cruise" for what bounds the first acceleration, as in `PredictivePlanner`.
See docs/closed_loop.md.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.closed_loop.planner import (PlannerConfig, PlanResult, PredictivePlanner, idm_accel,
                                     stop_accel)
from sim.types import DT_S

__all__ = ["PdmConfig", "PdmPlanner", "PLANNERS", "PDM_VERSION", "make_planner"]

PLANNERS = ("yield", "pdm")  # RunSpec.planner: the yield-to-conflict baseline, PDM-Closed-style
# Stored with every pdm run (metrics.closed_loop.batch_exec), so a pdm result made by an older
# version of this planner is run again. 2: the VRU's box extent along its own heading (1: its
# larger half size either way, which made riders alongside in a bike lane block the ego).
PDM_VERSION = 2


@dataclasses.dataclass(frozen=True)
class PdmConfig(PlannerConfig):
    """`PlannerConfig` plus the proposal set and the score's weights (module docstring)."""

    horizon_s: float = 4.0
    speed_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    ttc_s: float = 1.0
    ttc_moving_mps: float = 0.5
    moving_mps: float = 0.1  # a collision needs the ego faster than this (the score's at-fault rule)
    rear_zone_m: float = 0.5  # a VRU centroid within this of the ego's rear is behind it
    front_buffer_m: float = 1.0  # kept clear ahead of the ego's box, beyond margin_m
    w_ttc: float = 5.0
    w_progress: float = 5.0
    w_comfort: float = 2.0
    progress_min_m: float = 5.0
    score_tol: float = 0.01  # proposals this close to the best score count as tied
    comfort_min_accel_mps2: float = -4.05  # nuPlan's comfort bounds on longitudinal acceleration
    comfort_max_accel_mps2: float = 2.40

    def __post_init__(self):
        super().__post_init__()
        if not 0 < self.horizon_s <= 6.0:
            raise ValueError(f"PdmConfig.horizon_s: must be in (0, 6] s, got {self.horizon_s}")
        if not self.speed_fractions or any(not 0 < f <= 1.5 for f in self.speed_fractions):
            raise ValueError("PdmConfig.speed_fractions: one or more fractions in (0, 1.5] required")
        if min(self.w_ttc, self.w_progress, self.w_comfort) < 0 or (
                self.w_ttc + self.w_progress + self.w_comfort) <= 0:
            raise ValueError("PdmConfig: weights must be >= 0 with a positive sum")
        if not 0 < self.ttc_s <= self.horizon_s:
            raise ValueError("PdmConfig.ttc_s: must be in (0, horizon_s]")

    @property
    def steps(self) -> int:
        return int(round(self.horizon_s / DT_S))


def make_planner(kind: str, predictor, predict_hz: float):
    """The planner named `kind` (one of PLANNERS) around `predictor` at `predict_hz`."""
    if kind == "yield":
        return PredictivePlanner(predictor, PlannerConfig(predict_hz=predict_hz))
    if kind == "pdm":
        return PdmPlanner(predictor, PdmConfig(predict_hz=predict_hz))
    raise ValueError(f"planner: expected one of {', '.join(PLANNERS)}, got {kind!r}")


class PdmPlanner(PredictivePlanner):
    """`PredictivePlanner`'s prediction and interface; the plan from scored proposals.
    `last_scores` holds the last tick's (P,) proposal scores, in the order of `proposal_names`."""

    def __init__(self, predictor, config: PdmConfig | None = None):
        super().__init__(predictor, config or PdmConfig())
        self.last_scores = np.zeros(0)
        fr = self.config.speed_fractions
        # the proposals from the highest speed target down to the hard stop; [0] the full-speed one
        self._rank = sorted(range(len(fr)), key=lambda i: -fr[i]) + [len(fr), len(fr) + 1]
        self._lengths: dict = {}  # VRU id -> length (m) at the last predictor call
        self._headings: dict = {}  # VRU id -> tracked heading (rad) at the last predictor call

    def _predict(self, context, ego, t_s: float) -> bool:
        tracks = context.tracks
        self._lengths = dict(zip(tracks.actor_ids, tracks.length_m))
        self._headings = dict(zip(tracks.actor_ids, tracks.heading_rad[-1]))
        return super()._predict(context, ego, t_s)

    def plan(self, context, ego, route, t_s: float) -> PlanResult:
        cfg = self.config
        predicted = False
        if self._ticks % cfg.predict_every == 0 or self.last_prediction is None:
            predicted = self._predict(context, ego, t_s)
        self._ticks += 1
        limit = route.speed_limit_at(ego.s_m)
        stop_m = self._signal_stop_m(context, ego, route)
        s, v, a = self._rollouts(ego, limit, self._lead_vehicle(context, ego, route), stop_m)
        occ = self._occupancy(ego, route, t_s, s, v)
        collide = occ["collide"]
        if collide.min() < 1.0 - 1e-6:  # the least likely to collide, then the best score
            cand = collide <= collide.min() + 1e-6
            scores = self._scores(s, v, a, collide, occ["ttc"], cand)
            top = scores[cand].max()
            best = next(i for i in self._rank if cand[i] and scores[i] >= top - cfg.score_tol)
        else:  # every proposal collides for sure: the latest first collision, then the slowest
            scores = np.zeros(len(collide))
            best = max(reversed(self._rank), key=lambda i: occ["first"][i])
        self.last_scores = scores
        accel = float(np.clip(a[best, 0], -cfg.emergency_decel_mps2, cfg.max_accel_mps2))
        full = self._rank[0]  # the highest speed target
        if s[best, -1] < s[full, -1] - 1e-6 and (collide[full] > 0 or occ["ttc"][full] > 0):
            p_hit, p_viol = occ["p_hit"][full], occ["p_viol"][full]  # (K,)
            j = max(range(p_hit.size), key=lambda k: (p_hit[k], p_viol[k]))
            s_near = float(occ["s_near"][j])
            return PlanResult(accel, "yield", s_near if np.isfinite(s_near) else np.nan,
                              str(occ["ids"][j]), predicted, int(occ["mode"][j]),
                              float(p_hit[j] if p_hit[j] > 0 else p_viol[j]))
        sig = None if stop_m is None else stop_accel(ego.speed_mps, stop_m, cfg)
        if sig is not None and sig <= accel + 1e-9:
            mode = "signal"
        elif accel >= cfg.max_accel_mps2 * 0.5 and ego.speed_mps < limit:
            mode = "cruise"
        else:
            mode = "follow"
        return PlanResult(accel, mode, np.nan, "", predicted)

    def _rollouts(self, ego, limit: float, lead, stop_m):
        """(s (P, N+1) m, v (P, N+1) m/s, a (P, N) m/s^2): each proposal rolled out N steps, in
        the order of `proposal_names`."""
        cfg = self.config
        n, fr = cfg.steps, np.asarray(cfg.speed_fractions, np.float64)
        p = fr.size + 2
        s, v, a = np.zeros((p, n + 1)), np.zeros((p, n + 1)), np.zeros((p, n))
        s[:, 0], v[:, 0] = ego.s_m, ego.speed_mps
        target = fr * limit
        brake = np.array([cfg.comfort_decel_mps2, cfg.emergency_decel_mps2])
        for k in range(n):
            vk, travelled = v[:, k], s[:, k] - ego.s_m
            gap = None if lead is None else lead[0] + lead[1] * k * DT_S - travelled  # held at its speed
            ahead = None if lead is None else (gap[:fr.size], lead[1])
            follow = idm_accel(vk[:fr.size], target, ahead, cfg, free_floor=-cfg.comfort_decel_mps2)
            stops = -brake if lead is None else np.minimum(
                -brake, idm_accel(vk[fr.size:], limit, (gap[fr.size:], lead[1]), cfg))
            acc = np.concatenate([follow, stops])
            if stop_m is not None:  # the stop line is a standing lead
                acc = np.minimum(acc, [stop_accel(float(x), float(stop_m - d), cfg)
                                       for x, d in zip(vk, travelled)])
            acc = np.clip(acc, -cfg.emergency_decel_mps2, cfg.max_accel_mps2)
            a[:, k] = acc = np.maximum(acc, -vk / DT_S)  # a stop, not a reverse
            v[:, k + 1] = vk + acc * DT_S
            s[:, k + 1] = s[:, k] + vk * DT_S + 0.5 * acc * DT_S ** 2
        return s, v, a

    @property
    def proposal_names(self) -> tuple[str, ...]:
        return tuple(f"v{f:g}" for f in self.config.speed_fractions) + ("stop", "emergency")

    def _occupancy(self, ego, route, t_s: float, s, v) -> dict:
        """The rollouts (P proposals) against the predicted VRU modes: `collide` and `ttc` (P,)
        the probabilities of some collision / TTC violation (module docstring), `first` (P,) the
        first colliding step (inf: none), `p_hit` / `p_viol` (P, K) per actor, `mode` (K,) each
        actor's most likely mode colliding with (else violating) the full-speed rollout, `s_near`
        (K,) the arc length of each actor's nearest predicted point in the corridor ahead (inf:
        none), `ids`."""
        cfg = self.config
        p, n1 = s.shape
        pred = self.last_prediction
        out = {"collide": np.zeros(p), "ttc": np.zeros(p), "first": np.full(p, np.inf),
               "p_hit": np.zeros((p, 0)), "p_viol": np.zeros((p, 0)), "mode": np.zeros(0, int),
               "s_near": np.zeros(0), "ids": np.zeros(0, object)}
        if pred is None or not pred.num:
            return out
        mm = pred.multimodal()
        shift = int(round((t_s - pred.t_s) / DT_S))
        h = min(mm.xy_m.shape[2] - shift, n1 - 1)
        if h <= 0:
            return out
        xy = mm.xy_m[:, :, shift:shift + h]  # (K, M, h, 2): index j is (j + 1) * DT_S from now
        k, m = xy.shape[:2]
        prob = np.where(mm.prob >= cfg.mode_min_prob, mm.prob, 0.0)  # (K, M)
        length = np.array([self._lengths.get(a, w) for a, w in zip(pred.actor_ids, pred.width_m)])
        half_l_vru, half_w_vru = (length / 2)[:, None, None], (pred.width_m / 2)[:, None, None]
        w_dir = self._directions(xy, pred.actor_ids)  # (K, M, h, 2) the VRU's heading per step
        behind_m = ego.length_m / 2 - cfg.rear_zone_m
        live = (prob > 0)[:, :, None]  # (K, M, 1)

        def in_box(centre_s, speed, moving_mps):  # (P, h') -> (P, K, M, h')
            n = centre_s.shape[1]
            c, u = self._box(route, centre_s, ego.length_m)  # (P, h', 2) each
            uu = u[:, None, None]  # (P, 1, 1, h', 2)
            rel = xy[None, :, :, h - n:] - c[:, None, None]  # VRU steps aligned to the ego's
            lon = (rel * uu).sum(-1)
            lat = rel[..., 1] * uu[..., 0] - rel[..., 0] * uu[..., 1]
            wd = w_dir[None, :, :, h - n:]
            cos = np.abs((wd * uu).sum(-1))  # the VRU box's extent along / across the ego's axes
            sin = np.abs(wd[..., 1] * uu[..., 0] - wd[..., 0] * uu[..., 1])
            ext_lat = sin * half_l_vru + cos * half_w_vru
            ext_lon = cos * half_l_vru + sin * half_w_vru
            return ((np.abs(lat) <= ego.width_m / 2 + cfg.margin_m + ext_lat) & (lon >= -behind_m)
                    & (lon <= ego.length_m / 2 + cfg.margin_m + ext_lon + cfg.front_buffer_m)
                    & live[None] & (speed > moving_mps)[:, None, None])

        ego_s, ego_v = s[:, 1:h + 1], v[:, 1:h + 1]  # (P, h) the ego at the predicted steps
        hit = in_box(ego_s, ego_v, cfg.moving_mps)
        viol = hit.copy()
        for j in range(1, min(int(round(cfg.ttc_s / DT_S)), h - 1) + 1):
            moved = in_box(ego_s[:, :h - j] + ego_v[:, :h - j] * j * DT_S, ego_v[:, :h - j],
                           cfg.ttc_moving_mps)  # the VRU j steps on against the box moved on j
            viol[..., :h - j] |= moved
        sv, lat = route.project(xy.reshape(-1, 2), ego.s_m - ego.length_m - 20.0,
                                float(s.max()) + ego.length_m + 20.0)
        sv, lat = sv.reshape(k, m, h), lat.reshape(k, m, h)
        corridor = ego.width_m / 2 + cfg.margin_m + np.maximum(half_l_vru, half_w_vru)
        lateral = (np.abs(lat) <= corridor) & live  # (K, M, h) in the corridor, for s_near
        p_hit = np.minimum((hit.any(axis=3) * prob[None]).sum(axis=2), 1.0)  # (P, K)
        p_viol = np.minimum((viol.any(axis=3) * prob[None]).sum(axis=2), 1.0)
        any_hit = hit.any(axis=(1, 2))  # (P, h)
        full = self._rank[0]
        mode = np.argmax(np.where(hit[full].any(axis=2), prob + 1.0, 0.0)
                         + np.where(viol[full].any(axis=2), prob, 0.0), axis=1)  # (K,)
        in_front = lateral & (sv > ego.s_m - ego.length_m / 2)
        out.update(collide=1.0 - np.prod(1.0 - p_hit, axis=1), ttc=1.0 - np.prod(1.0 - p_viol, axis=1),
                   first=np.where(any_hit.any(axis=1), np.argmax(any_hit, axis=1), np.inf),
                   p_hit=p_hit, p_viol=p_viol, mode=mode,
                   s_near=np.where(in_front, sv, np.inf).min(axis=(1, 2)),
                   ids=pred.actor_ids.astype(str))
        return out

    def _directions(self, xy, ids) -> np.ndarray:
        """(K, M, h, 2) unit heading of each predicted step: the direction of the predicted
        motion into it (from the step before; the first step from the second), the tracked
        heading where the VRU is predicted to (nearly) stand (< 0.05 m a step)."""
        d = np.diff(xy, axis=2)
        d = np.concatenate([d[:, :, :1], d], axis=2) if d.shape[2] else np.zeros_like(xy)
        norm = np.linalg.norm(d, axis=-1, keepdims=True)
        th = np.array([self._headings.get(a, 0.0) for a in ids])
        still = np.broadcast_to(np.stack([np.cos(th), np.sin(th)], -1)[:, None, None], xy.shape)
        return np.where(norm > 0.05, d / np.maximum(norm, 1e-9), still)

    @staticmethod
    def _box(route, centre_s, length_m: float):
        """(centre (..., 2), unit heading (..., 2)) of the ego's box at centroid arc lengths
        centre_s, placed as SUMO places a vehicle: its front and its back on the route, length_m
        of arc apart, the body the chord between them (so in a turn the body cuts inside the
        route polyline, as the ego's measured centroid does)."""
        front, back = route.point_at(centre_s + length_m / 2), route.point_at(centre_s - length_m / 2)
        u = front - back
        u = u / np.maximum(np.linalg.norm(u, axis=-1, keepdims=True), 1e-9)
        return (front + back) / 2, u

    def _scores(self, s, v, a, collide, ttc, cand) -> np.ndarray:
        """(P,) PDM-form scores; progress relative to the longest of the candidates `cand`."""
        cfg = self.config
        progress = s[:, -1] - s[:, 0]
        top = progress[cand].max()
        prog = np.ones_like(progress) if top < cfg.progress_min_m else np.clip(progress / top, 0, 1)
        moving = v[:, 1:] > 0  # the step that comes to rest is left out: 10 Hz cuts its end short
        comfort = ((np.where(moving, a, 0.0).min(axis=1) >= cfg.comfort_min_accel_mps2)
                   & (a.max(axis=1) <= cfg.comfort_max_accel_mps2)).astype(float)
        wsum = cfg.w_ttc + cfg.w_progress + cfg.w_comfort
        return (1.0 - collide) * (cfg.w_ttc * (1.0 - ttc) + cfg.w_progress * prog
                                  + cfg.w_comfort * comfort) / wsum
