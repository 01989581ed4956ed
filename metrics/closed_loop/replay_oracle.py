"""The closed-loop oracle's truth: recordings of passes over the same scenario and seed, the
iterated replay that binds the oracle to them, and how far a recording is from what happened
(`metrics.closed_loop.run`'s module docstring says how the loop uses them).

`RecordedFuture` answers an oracle from a recording {frame: {VRU id: (2,) xy}};
`record_pass` drives and records one pass; `ReplayGap` measures a recording against a pass;
`oracle_record` iterates the passes to a fixed point (or `RunSpec.oracle_passes`).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.types import HORIZON

__all__ = ["RecordedFuture", "ReplayGap", "record_pass", "oracle_record"]


@dataclasses.dataclass(frozen=True)
class RecordedFuture:
    """FutureSource (predictor.baselines.oracle) over a recording {frame: {VRU id: (2,) xy}}:
    the future of a context is read at env.frame + 1 .. + HORIZON of the running `env`."""

    record: dict
    env: object

    def future_xy(self, context, actor_ids) -> tuple[np.ndarray, np.ndarray]:
        frame = self.env.frame
        xy = np.zeros((len(actor_ids), HORIZON, 2))
        valid = np.zeros((len(actor_ids), HORIZON), bool)
        for h in range(HORIZON):
            at = self.record.get(frame + h + 1, {})
            for k, a in enumerate(actor_ids):
                if a in at:
                    xy[k, h], valid[k, h] = at[a], True
        return xy, valid


def record_pass(env, planner, seed: int, *, radius_m: float, bound_to: dict | None = None
                 ) -> tuple[dict, "ReplayGap"]:
    """({frame: {VRU id: (2,) xy}}, replay gap) of one pass of `env` (closed here) driven by
    `planner`, recorded up to HORIZON + 1 frames past its end. The gap: between `bound_to`'s and
    the actual positions of the VRUs within `radius_m` of the ego while it drove
    (`ReplayGap`; exact without `bound_to`); see the module docstring."""
    record: dict[int, dict] = {}
    gap = ReplayGap(bound_to, radius_m)
    try:
        env.reset(seed=seed)
        done, left = False, HORIZON + 1
        while left > 0:
            if not done:
                _, _, term, trunc, _ = env.step(planner.act(env))
                done = term or trunc
                tick = env.tick
                gap.add(env)
            else:  # keep SUMO running so the last predictions have a future
                tick = env.world.step()
                left -= 1
            a = tick.actors
            vru = a.is_vru
            record[tick.frame] = dict(zip(a.actor_ids[vru], a.xy_m[vru]))
    finally:
        env.close()
    return record, gap


class ReplayGap:
    """Distance between a recording's and the actual position of every VRU within `radius_m`
    of the ego, accumulated per tick (`add(env)`): mean_m, max_m (0.0 when none or no record)
    and unmatched (VRU ticks the recording lacks: the oracle held a position there)."""

    def __init__(self, record: dict | None, radius_m: float):
        self.record, self.radius_m = record, radius_m
        self._sum, self._n, self.max_m, self.unmatched = 0.0, 0, 0.0, 0

    @property
    def is_exact(self) -> bool:
        """The recording said exactly what happened near the ego (a fixed point)."""
        return self.max_m == 0.0 and self.unmatched == 0

    def add(self, env) -> None:
        if self.record is None or env.ego is None:
            return
        a = env.tick.actors
        near = a.is_vru & (np.linalg.norm(a.xy_m - env.ego.xy_m, axis=1) <= self.radius_m)
        rec = self.record.get(env.tick.frame, {})
        for actor_id, xy in zip(a.actor_ids[near], a.xy_m[near]):
            if actor_id in rec:
                d = float(np.hypot(*(xy - rec[actor_id])))
                self._sum, self._n, self.max_m = self._sum + d, self._n + 1, max(self.max_m, d)
            else:
                self.unmatched += 1

    @property
    def mean_m(self) -> float:
        return self._sum / self._n if self._n else 0.0


def oracle_record(spec, env_config, predictor, hz: float) -> tuple[dict, int]:
    """(recording, passes driven) the oracle `predictor` of `spec` is bound to for its scored run:
    a first pass behind the cv predictor, then up to spec.oracle_passes - 1 passes of the
    oracle's own, all with spec.planner, each bound to the last recording; stops at a fixed point (a pass
    whose VRUs did exactly what the recording it was bound to says). Module docstring."""
    from predictor.baselines.cv import ConstantVelocityPredictor
    from predictor.predictors import bind_truth
    from sim.closed_loop.env import VRUHarnessEnv
    from sim.closed_loop.pdm_planner import make_planner
    from sim.closed_loop.planner import DEFAULT_PLANNER, PlannerConfig

    radius = PlannerConfig().radius_m
    record, _ = record_pass(VRUHarnessEnv(env_config),
                             make_planner(spec.planner, ConstantVelocityPredictor(),
                                          DEFAULT_PLANNER.predict_hz),
                             spec.seed, radius_m=radius)
    passes = 1
    while passes < spec.oracle_passes:
        env = VRUHarnessEnv(env_config)
        (bound,) = bind_truth({"p": predictor}, RecordedFuture(record, env)).values()
        planner = make_planner(spec.planner, bound, hz)
        nxt, gap = record_pass(env, planner, spec.seed, radius_m=radius, bound_to=record)
        passes += 1
        if gap.is_exact:  # a fixed point: the next pass would drive this one again
            return record, passes
        record = nxt
    return record, passes
