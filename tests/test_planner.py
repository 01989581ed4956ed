"""PredictivePlanner on a synthetic straight route: it yields for a VRU predicted to cross the
corridor in front of the ego, and not for one walking parallel outside it. The predictor is a
controlled input here (a stub implementing the Predictor protocol); no SUMO."""

import numpy as np
import pytest

from sim.closed_loop.ego import EgoRoute
from sim.closed_loop.env import EgoState
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.closed_loop.planner import DEFAULT_PLANNER, PlannerConfig, PredictivePlanner
from sim.types import HISTORY, HORIZON, ActorType, PredictionContext, SignalStates, Tracks


def _route(length_m=300.0, stops=()):
    xy = np.stack([np.linspace(0, length_m, 31), np.zeros(31)], 1)
    s = xy[:, 0].copy()
    return EgoRoute(("e",), ("e_0",), xy, s, np.full(30, 13.0), np.array([st[0] for st in stops]),
                    np.array([st[1] for st in stops], dtype=object),
                    np.array([st[2] for st in stops], dtype=np.int32), np.zeros(0))


def _context(ped_xy, signals=None):
    t, n = HISTORY + 1, 1
    xy = np.repeat(np.asarray(ped_xy, float)[None, None], t, 0)
    tracks = Tracks(np.array(["p0"], object), np.array([ActorType.PEDESTRIAN], np.int8),
                    np.array([0.5]), np.array([0.6]), np.arange(t) * 0.1, np.ones((t, n), bool),
                    xy, np.zeros((t, n, 2)), np.zeros((t, n, 2)), np.zeros((t, n)), np.zeros((t, n)))
    hdmap = HDMap({}, Centerlines.from_list([], []), StopLines.empty())
    return PredictionContext(hdmap, tracks, signals or SignalStates.empty())


class ScriptedPredictor:
    """Predicts a straight walk from the current position with a fixed velocity."""

    name = "scripted"

    def __init__(self, vel_mps):
        self.vel = np.asarray(vel_mps, float)
        self.calls = 0

    def predict(self, context, actor_ids):
        self.calls += 1
        cols = context.tracks.index_of(actor_ids)
        t = (np.arange(HORIZON) + 1) * 0.1
        return context.tracks.xy_m[-1, cols][:, None] + self.vel * t[None, :, None]


def _ego(speed=10.0, s=50.0):
    return EgoState(np.array([s, 0.0]), 0.0, speed, 0.0, s, 5.0, 1.8)


def test_yields_for_crossing_vru():
    # pedestrian 4 m left of the path, 30 m ahead, walking across at 1.4 m/s: reaches the path
    # in ~3 s, when the ego (10 m/s) would be there
    planner = PredictivePlanner(ScriptedPredictor([0.0, -1.4]))
    r = planner.plan(_context([80.0, 4.0]), _ego(), _route(), t_s=0.0)
    assert r.mode == "yield" and r.conflict_id == "p0"
    assert 75.0 < r.conflict_s_m < 85.0
    assert r.accel_mps2 < -1.0
    assert len(planner.latencies_s) == 1 and planner.latencies_s[0] >= 0


def test_does_not_yield_for_parallel_vru_outside_corridor():
    planner = PredictivePlanner(ScriptedPredictor([1.4, 0.0]))  # on the sidewalk, 4 m left
    r = planner.plan(_context([80.0, 4.0]), _ego(), _route(), t_s=0.0)
    assert r.mode in ("cruise", "follow") and r.accel_mps2 > 0
    assert not np.isfinite(r.conflict_s_m)


def test_timing_aware_no_conflict_when_vru_crosses_after_ego_passed():
    # crosses 30 m ahead but only in ~5.7 s (starts 8 m away): the ego is long past by then
    planner = PredictivePlanner(ScriptedPredictor([0.0, -1.4]))
    r = planner.plan(_context([58.0, 8.0]), _ego(speed=12.0), _route(), t_s=0.0)
    assert r.mode != "yield"


def test_emergency_brake_for_vru_standing_in_path_close():
    planner = PredictivePlanner(ScriptedPredictor([0.0, 0.0]))
    r = planner.plan(_context([60.0, 0.0]), _ego(speed=12.0), _route(), t_s=0.0)
    assert r.mode == "yield"
    assert r.accel_mps2 == pytest.approx(-DEFAULT_PLANNER.emergency_decel_mps2)


def test_prediction_reused_between_ticks():
    pred = ScriptedPredictor([0.0, -1.4])
    planner = PredictivePlanner(pred, PlannerConfig(predict_hz=2.0))
    for k in range(10):
        planner.plan(_context([80.0, 4.0]), _ego(), _route(), t_s=k * 0.1)
    assert pred.calls == 2


def test_stops_at_red_signal():
    sig = SignalStates(np.array(["J"], object), np.array([3], np.int32), np.array(["r"]))
    planner = PredictivePlanner(ScriptedPredictor([1.4, 0.0]))
    r = planner.plan(_context([80.0, 4.0], sig), _ego(speed=8.0), _route(stops=[(65.0, "J", 3)]),
                     t_s=0.0)
    assert r.mode == "signal" and r.accel_mps2 < 0


def test_config_rejects_bad_rate():
    with pytest.raises(ValueError, match="predict_hz"):
        PlannerConfig(predict_hz=3.0)


class WaitsOrCrosses:
    """Two modes per actor: stays where it is (p = 1 - p_cross) or walks across the road at
    1.4 m/s (p_cross); `predict` gives the most likely mode, as the protocol asks."""

    name = "waits_or_crosses"

    def __init__(self, p_cross):
        self.p_cross = p_cross

    def predict_modes(self, context, actor_ids):
        from sim.types import MultiModal

        cols = context.tracks.index_of(actor_ids)
        now = context.tracks.xy_m[-1, cols][:, None]  # (K, 1, 2)
        t = (np.arange(HORIZON) + 1) * 0.1
        waits = np.repeat(now, HORIZON, axis=1)
        crosses = now + np.array([0.0, -1.4]) * t[None, :, None]
        prob = np.tile([1.0 - self.p_cross, self.p_cross], (len(cols), 1))
        return MultiModal(np.stack([waits, crosses], axis=1), prob)

    def predict(self, context, actor_ids):
        return self.predict_modes(context, actor_ids).most_likely_xy_m


def test_waits_or_crosses_prediction_makes_the_planner_yield():
    ctx, ego, route = _context([80.0, 4.0]), _ego(), _route()
    # the most likely mode alone (waits on the kerb) is no conflict: a unimodal planner drives on
    only_likely = PredictivePlanner(ScriptedPredictor([0.0, 0.0])).plan(ctx, ego, route, t_s=0.0)
    assert only_likely.mode in ("cruise", "follow") and only_likely.accel_mps2 > 0
    # with the "crosses" mode at p = 0.4 the planner yields to that mode, weighted by p
    r = PredictivePlanner(WaitsOrCrosses(0.4)).plan(ctx, ego, route, t_s=0.0)
    assert r.mode == "yield" and r.conflict_id == "p0" and r.conflict_mode == 1
    assert r.conflict_prob == pytest.approx(0.4) and 75.0 < r.conflict_s_m < 85.0
    full = PredictivePlanner(ScriptedPredictor([0.0, -1.4])).plan(ctx, ego, route, t_s=0.0)
    assert full.accel_mps2 < r.accel_mps2 < 0  # p = 0.4 < full_yield_prob: a softer stop
    # as likely as full_yield_prob: the full stop of a certain crossing
    r_half = PredictivePlanner(WaitsOrCrosses(0.5)).plan(ctx, ego, route, t_s=0.0)
    assert r_half.accel_mps2 == pytest.approx(full.accel_mps2)
    # below mode_min_prob the crossing is not a possible path
    r_low = PredictivePlanner(WaitsOrCrosses(0.05)).plan(ctx, ego, route, t_s=0.0)
    assert r_low.mode in ("cruise", "follow") and r_low.conflict_mode == -1
    pred = PredictivePlanner(WaitsOrCrosses(0.4))
    pred.plan(ctx, ego, route, t_s=0.0)
    assert pred.last_prediction.modes.num_modes == 2
    pred.last_prediction.validate()


def test_unimodal_predictor_plans_as_one_mode_of_probability_one():
    r = PredictivePlanner(ScriptedPredictor([0.0, -1.4])).plan(_context([80.0, 4.0]), _ego(),
                                                               _route(), t_s=0.0)
    assert r.conflict_mode == 0 and r.conflict_prob == 1.0
    with pytest.raises(ValueError, match="mode_min_prob"):
        PlannerConfig(mode_min_prob=1.5)
