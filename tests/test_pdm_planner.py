"""PdmPlanner (PDM-Closed-style scored IDM proposals) on the synthetic straight route of
test_planner: it slows for a VRU predicted to cross in front of the ego, keeps going for one
beside the path or crossing after the ego has passed, brakes hard for one standing close in the
path, follows a lead vehicle and stops for a red. The predictor is a controlled input (the
scripted stub of test_planner); no SUMO."""

import numpy as np
import pytest

from sim.closed_loop.pdm_planner import PLANNERS, PdmConfig, PdmPlanner, make_planner
from sim.closed_loop.planner import PredictivePlanner
from sim.types import HISTORY, ActorType, PredictionContext, SignalStates, Tracks
from tests.test_planner import ScriptedPredictor, WaitsOrCrosses, _context, _ego, _route


def test_slows_for_a_vru_predicted_to_cross_in_front():
    # 30 m ahead, 4 m left, crossing at 1.4 m/s: in the path at ~2.9 s, when the full-speed
    # rollout (10 m/s) is there
    planner = PdmPlanner(ScriptedPredictor([0.0, -1.4]))
    r = planner.plan(_context([80.0, 4.0]), _ego(), _route(), t_s=0.0)
    names = planner.proposal_names
    assert r.mode == "yield" and r.conflict_id == "p0"
    assert r.accel_mps2 < 0
    full = names.index("v1")
    assert planner.last_scores[full] == 0.0  # the full-speed rollout collides
    assert planner.last_scores.max() > 0.5
    assert 75.0 < r.conflict_s_m < 85.0


def test_keeps_going_for_a_vru_beside_the_path():
    planner = PdmPlanner(ScriptedPredictor([1.4, 0.0]))  # on the sidewalk, 4 m left
    r = planner.plan(_context([80.0, 4.0]), _ego(), _route(), t_s=0.0)
    assert r.mode in ("cruise", "follow") and r.accel_mps2 > 0
    assert not np.isfinite(r.conflict_s_m)
    assert planner.last_scores[planner.proposal_names.index("v1")] == pytest.approx(1.0)


def test_keeps_going_when_the_vru_crosses_after_the_ego_has_passed():
    planner = PdmPlanner(ScriptedPredictor([0.0, -1.4]))  # 8 m away: in the path at ~5.7 s
    r = planner.plan(_context([58.0, 8.0]), _ego(speed=12.0), _route(), t_s=0.0)
    assert r.mode != "yield" and r.accel_mps2 > -0.5


def test_brakes_hard_for_a_vru_standing_close_in_the_path():
    planner = PdmPlanner(ScriptedPredictor([0.0, 0.0]))
    r = planner.plan(_context([69.0, 0.0]), _ego(speed=12.0), _route(), t_s=0.0)
    # 16.5 m from the ego's front to the pedestrian's centre, 14.25 m to its grown box (margin
    # 0.5 + half length 0.25 + buffer 1.0): the comfortable stop (3 m/s^2) needs 24 m and
    # collides, the emergency stop (6 m/s^2) needs 12 m and does not
    names = planner.proposal_names
    assert planner.last_scores[names.index("stop")] == 0.0
    assert planner.last_scores[names.index("emergency")] > 0.0
    assert r.mode == "yield" and r.accel_mps2 == pytest.approx(-6.0)


def test_stops_for_a_red_signal():
    sig = SignalStates(np.array(["J"], object), np.array([3], np.int32), np.array(["r"]))
    planner = PdmPlanner(ScriptedPredictor([0.0, 0.0]))
    r = planner.plan(_context([200.0, 30.0], sig), _ego(speed=8.0), _route(stops=[(65.0, "J", 3)]),
                     t_s=0.0)
    assert r.mode == "signal" and r.accel_mps2 < 0
    s, v, _ = planner._rollouts(_ego(speed=8.0), 13.0, None, 65.0 - 52.5 - 1.0)
    assert (s[:, -1] + 2.5 <= 64.0 + 1e-6).all()  # no rollout's front runs the red
    assert (v[:, -1] == 0.0).all()


def test_a_vru_passing_a_standing_ego_is_no_collision_for_waiting():
    # a rider 1 m left of the standing ego's centre line, 3.5 m behind its centre, overtaking at
    # 4 m/s along its side: any proposal that moves meets it beside the body; waiting does not
    # (a contact while the ego stands is not the ego's), so waiting scores and is taken
    planner = PdmPlanner(ScriptedPredictor([4.0, 0.0]))
    r = planner.plan(_context([46.5, 1.0]), _ego(speed=0.0), _route(), t_s=0.0)
    names = planner.proposal_names
    assert planner.last_scores[names.index("stop")] > 0.5
    assert planner.last_scores[names.index("v1")] == 0.0
    assert r.accel_mps2 == 0.0 and r.mode == "yield"


def test_a_near_certain_multimodal_collision_is_not_driven_into():
    # both modes of the pedestrian collide with the full-speed rollout (it stands 40 m ahead in
    # the path, or walks across it); their probabilities sum to 1 only within 1e-6
    class AllHit(WaitsOrCrosses):
        def predict_modes(self, context, actor_ids):
            m = super().predict_modes(context, actor_ids)
            return type(m)(m.xy_m, m.prob * (1 - 1e-7))

    planner = PdmPlanner(AllHit(0.5))
    r = planner.plan(_context([90.0, 0.0]), _ego(speed=10.0), _route(), t_s=0.0)
    assert r.mode == "yield" and r.accel_mps2 < 0
    assert r.conflict_id == "p0" and r.conflict_mode in (0, 1) and 0.4 < r.conflict_prob <= 0.5


def test_a_likely_crossing_mode_slows_the_ego_and_names_the_mode():
    planner = PdmPlanner(WaitsOrCrosses(0.4))
    r = planner.plan(_context([80.0, 4.0]), _ego(), _route(), t_s=0.0)
    assert r.mode == "yield" and r.conflict_mode == 1 and r.conflict_prob == pytest.approx(0.4)
    assert r.accel_mps2 < 0


def test_ties_within_the_tolerance_go_to_the_highest_speed_target():
    # nothing to avoid, already at the limit: every IDM proposal ends within cm of the others
    # over 4 s only when it keeps speed; the full-speed one must win over a slower tie
    planner = PdmPlanner(ScriptedPredictor([0.0, 0.0]))
    r = planner.plan(_context([200.0, 30.0]), _ego(speed=13.0), _route(), t_s=0.0)
    assert r.accel_mps2 == pytest.approx(0.0, abs=1e-9) and r.mode == "follow"
    lenient = PdmPlanner(ScriptedPredictor([0.0, 0.0]), PdmConfig(score_tol=0.5))
    r = lenient.plan(_context([200.0, 30.0]), _ego(speed=13.0), _route(), t_s=0.0)
    assert r.accel_mps2 == pytest.approx(0.0, abs=1e-9)  # still the fastest of the tied


def _lead_context(gap_m, v_lead):
    t = HISTORY + 1
    xy = np.zeros((t, 2, 2))
    xy[:, 0] = [200.0, 30.0]  # a pedestrian far away
    xy[:, 1] = [50.0 + 2.5 + 2.5 + gap_m, 0.0]  # a vehicle ahead on the route
    vel = np.zeros((t, 2, 2))
    vel[:, 1, 0] = v_lead
    tracks = Tracks(np.array(["p0", "v0"], object),
                    np.array([ActorType.PEDESTRIAN, ActorType.VEHICLE], np.int8),
                    np.array([0.5, 5.0]), np.array([0.6, 1.8]), np.arange(t) * 0.1,
                    np.ones((t, 2), bool), xy, vel, np.zeros((t, 2, 2)), np.zeros((t, 2)),
                    np.zeros((t, 2)))
    ctx = _context([200.0, 30.0])
    return PredictionContext(ctx.hdmap, tracks, SignalStates.empty())


def test_follows_a_slower_lead_vehicle_like_the_baseline():
    for gap, v_lead in ((25.0, 9.0), (30.0, 10.0), (8.0, 5.0)):  # unsaturated, and clipped
        ctx = _lead_context(gap_m=gap, v_lead=v_lead)
        pdm = PdmPlanner(ScriptedPredictor([0.0, 0.0])).plan(ctx, _ego(speed=10.0), _route(), 0.0)
        base = PredictivePlanner(ScriptedPredictor([0.0, 0.0])).plan(ctx, _ego(speed=10.0),
                                                                      _route(), 0.0)
        # the full-speed proposal's first step is the baseline's IDM (clipped the same way)
        assert pdm.accel_mps2 == pytest.approx(base.accel_mps2, abs=1e-9), (gap, v_lead)
        assert pdm.mode == "follow"


def test_rollouts_never_reverse_and_reach_their_targets():
    planner = PdmPlanner(ScriptedPredictor([0.0, 0.0]), PdmConfig(horizon_s=6.0))
    s, v, a = planner._rollouts(_ego(speed=2.0), 13.0, None, None)
    assert (v >= -1e-12).all() and (np.diff(s, axis=1) >= -1e-12).all()
    assert v[planner.proposal_names.index("stop"), -1] == 0.0
    assert v[planner.proposal_names.index("v1"), -1] > 10.0  # toward the 13 m/s limit


def test_make_planner_and_config_checks():
    assert isinstance(make_planner("yield", ScriptedPredictor([0, 0]), 10.0), PredictivePlanner)
    assert isinstance(make_planner("pdm", ScriptedPredictor([0, 0]), 2.0), PdmPlanner)
    assert set(PLANNERS) == {"yield", "pdm"}
    with pytest.raises(ValueError, match="planner"):
        make_planner("lattice", ScriptedPredictor([0, 0]), 10.0)
    with pytest.raises(ValueError, match="horizon_s"):
        PdmConfig(horizon_s=0.0)
    with pytest.raises(ValueError, match="speed_fractions"):
        PdmConfig(speed_fractions=())


def test_run_spec_planner_keeps_the_baselines_ids_and_stored_specs():
    from metrics.closed_loop.batch_exec import _spec_dict
    from metrics.closed_loop.run import RunSpec

    base, pdm = RunSpec("zebra", 0, "cv"), RunSpec("zebra", 0, "cv", planner="pdm")
    assert base.run_id == "zebra_s000_cv" and pdm.run_id == "zebra_s000_cv_pdm"
    assert "planner" not in _spec_dict(base)  # a result stored before the field still matches
    assert _spec_dict(pdm)["planner"] == "pdm" and _spec_dict(pdm) != _spec_dict(base)
    with pytest.raises(ValueError, match="RunSpec.planner"):
        RunSpec("zebra", 0, "cv", planner="lattice")


@pytest.mark.sumo
@pytest.mark.slow
def test_a_pdm_run_in_sumo_drives_the_oracle_passes_and_the_scored_run():
    """right_hook seed 0, the replay oracle with the PDM planner: its passes reach a fixed point
    like the baseline's (gap 0 after at most 3 passes), the ego makes progress and the run
    records its planner."""
    from metrics.closed_loop.run import RunSpec, run_closed_loop

    m = run_closed_loop(RunSpec("right_hook", 0, "oracle", duration_s=30.0, warmup_s=20.0,
                                planner="pdm")).metrics
    assert m["planner"] == "pdm" and m["ticks"] > 0
    assert m["oracle_passes_used"] <= 3 and m["oracle_replay_gap_max_m"] < 0.5
    assert m["distance_m"] > 20.0


def test_the_egos_box_follows_the_route_as_sumo_places_a_vehicle():
    from sim.closed_loop.ego import EgoRoute

    # straight along +x to (50, 0), a right turn of radius 8 m about (50, -8), then down -y
    arc = np.linspace(np.pi / 2, 0.0, 20)
    xy = np.concatenate([np.stack([np.linspace(0, 50, 26), np.zeros(26)], 1)[:-1],
                         np.stack([50 + 8 * np.cos(arc), -8 + 8 * np.sin(arc)], 1)[:-1],
                         np.stack([np.full(21, 58.0), np.linspace(-8, -50, 21)], 1)])
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))])
    route = EgoRoute(("e",), ("e_0",), xy, s, np.full(len(xy) - 1, 13.0), np.zeros(0),
                     np.zeros(0, object), np.zeros(0, np.int32), np.zeros(0))
    centre, u = PdmPlanner._box(route, np.array([[20.0, 50.0 + 2 * np.pi]]), 5.0)
    assert centre[0, 0] == pytest.approx([20.0, 0.0]) and u[0, 0] == pytest.approx([1.0, 0.0])
    # half way round the turn the body is the chord from its back to its front, both on the
    # arc (2.5 m of arc either side of 45 deg): heading -45 deg, the centroid inside the turn
    half = 2.5 / 8.0
    pts = [np.array([50 + 8 * np.cos(a), -8 + 8 * np.sin(a)]) for a in (np.pi / 4 - half,
                                                                          np.pi / 4 + half)]
    assert u[0, 1] == pytest.approx([np.sqrt(0.5), -np.sqrt(0.5)], abs=0.02)
    assert centre[0, 1] == pytest.approx((pts[0] + pts[1]) / 2, abs=0.05)
    _, lat = route.project(centre[0, 1:], 40.0, 70.0)
    assert lat[0] < -0.3  # right of the route = inside a right turn (8 (1 - cos 0.3125) = 0.39 m)


def test_a_rider_alongside_is_narrow_and_a_crossing_one_is_long():
    # a 1.8 m x 0.6 m rider 1.9 m left of the ego's centre line, 15 m ahead: riding along the
    # ego (half extent across it 0.3 m: 1.9 > 0.9 + 0.5 + 0.3) it is beside the box; the same
    # rider crossing (half extent across 0.9 m) at that spot would be in it
    planner = PdmPlanner(ScriptedPredictor([0.0, 0.0]))
    planner._headings = {"p0": 0.0}
    along = np.array([[[[65.0, 1.9]] * 3]])  # (K=1, M=1, h=3, 2), standing: tracked heading 0
    assert planner._directions(along, ["p0"])[0, 0, 0] == pytest.approx([1.0, 0.0])
    crossing = along + np.array([0.0, -0.2])[None, None, None] * np.arange(3)[None, None, :, None]
    assert planner._directions(crossing, ["p0"])[0, 0, 1] == pytest.approx([0.0, -1.0])
    for heading, expect_hit in ((0.0, False), (-np.pi / 2, True)):  # standing, along / across
        ctx = _context([65.0, 1.9])
        ctx.tracks.length_m[:] = 1.8  # a bicycle's box
        ctx.tracks.heading_rad[:] = heading
        p = PdmPlanner(ScriptedPredictor([0.0, 0.0]))
        p.plan(ctx, _ego(speed=10.0), _route(), t_s=0.0)
        s, v, _ = p._rollouts(_ego(speed=10.0), 13.0, None, None)
        occ = p._occupancy(_ego(speed=10.0), _route(), 0.0, s, v)
        assert bool(occ["collide"][p.proposal_names.index("v1")] > 0) is expect_hit, heading
