"""The closed-loop run (metrics.closed_loop.run): online scoring, hard-brake / safety tally, the
replay oracle's fill fraction, the Recorder protocol and the predictor's own prediction rate.

Scorer, tally and oracle tests build their inputs in code; the run-loop tests drive a short real
SUMO episode (marked `sumo`, `slow`).
"""

from __future__ import annotations

import numpy as np
import pytest

from metrics.closed_loop.run import (HARD_BRAKE_MPS2, OnlineScorer, RecordedFuture, RunSpec, _Tally,
                                 run_closed_loop)
from predictor.baselines import ConstantVelocityPredictor, OraclePredictor
from predictor.predictors import PredictorSpecError
from sim.types import (HISTORY, HORIZON, ActorStates, ActorType, PredictionContext, SignalStates,
                       Tracks)

P, B, V = ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE


def states(frame: int, present: dict) -> ActorStates:
    """Actors {id: type} at x = frame * 0.1 m (y = 0), i.e. moving at 1 m/s along x."""
    ids = list(present)
    n = len(ids)
    return ActorStates(np.array(ids, dtype=object), np.array([present[a] for a in ids], np.int8),
                       np.tile([frame * 0.1, 0.0], (n, 1)).reshape(n, 2), np.zeros(n), np.ones(n),
                       np.ones(n), np.ones(n))


def prediction(f0: int, ids, offset_m: float) -> np.ndarray:
    """(K, H, 2) truth of `states` after f0, shifted by offset_m along y."""
    x = (f0 + 1 + np.arange(HORIZON)) * 0.1
    xy = np.stack([x, np.full(HORIZON, offset_m)], axis=1)
    return np.repeat(xy[None], len(ids), axis=0)


# ----------------------------------------------------------------------------- online scorer

def test_scorer_scores_a_prediction_only_once_its_future_is_observed():
    scorer = OnlineScorer()
    both = {"p": P, "b": B}
    scorer.observe(0, states(0, both))
    scorer.add(0, ["p", "b"], np.array([P, B], np.int8), prediction(0, ["p", "b"], 0.0))
    scorer.add(0, [], np.zeros(0, np.int8), np.zeros((0, HORIZON, 2)))  # nothing to queue
    for f in range(1, HORIZON):
        scorer.observe(f, states(f, both))
        if f == 1:
            scorer.add(1, ["p"], np.array([P], np.int8), prediction(1, ["p"], 0.5))
        scorer.score_ready(f)
        assert scorer.rows["ade_m"] == [], f"scored at frame {f} before frame {HORIZON}"
    scorer.observe(HORIZON, states(HORIZON, both))
    scorer.score_ready(HORIZON)
    assert scorer.rows["actor_id"] == ["p", "b"]  # frame 1's prediction needs frame 61
    scorer.observe(HORIZON + 1, states(HORIZON + 1, both))
    scorer.score_ready(HORIZON + 1)
    table = scorer.table()
    assert list(table["actor_id"]) == ["p", "b", "p"]
    assert list(table["actor_type"]) == ["pedestrian", "bicycle", "pedestrian"]
    assert table["frame"].dtype == np.int64 and list(table["frame"]) == [0, 0, 1]
    np.testing.assert_allclose(table["ade_m"], [0.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose(table["fde_m"], [0.0, 0.0, 0.5], atol=1e-12)


def test_scorer_values_and_masks_for_actors_that_leave():
    scorer = OnlineScorer()
    ids = ["p", "gone", "car"]
    pred = prediction(0, ids, 0.0)
    pred[0, :, 1] = np.linspace(0.0, 3.0, HORIZON)  # drifts off sideways up to 3 m
    scorer.add(0, ids, np.array([P, P, V], np.int8), pred)
    later = prediction(30, ["p"], 2.0)
    scorer.add(30, ["p"], np.array([P], np.int8), later)  # its future ends after the last frame
    for f in range(1, HORIZON + 21):  # the episode ends at frame 80
        present = {"p": P, "car": V} if f > 40 else {"p": P, "gone": P, "car": V}
        scorer.observe(f, states(f, present))
        scorer.score_ready(f)
    table = scorer.table()
    assert list(table["actor_id"]) == ["p"]  # "gone" left at frame 41, "car" is no VRU
    assert table["ade_m"][0] == pytest.approx(1.5) and table["fde_m"][0] == pytest.approx(3.0)
    assert len(scorer._pending) == 1  # frame 30's prediction waits for frame 90, never observed


# ----------------------------------------------------------------------------- tally

def info(accel: float, gap: float = 10.0, ttc: float = np.inf, vru=(), other=(), conflict=(),
         ttc_conflict=()):
    return {"ego_accel_mps2": accel, "min_vru_gap_m": gap, "min_vru_ttc_s": ttc,
            "vru_collisions": list(vru), "other_collisions": list(other),
            "conflict_ids": list(conflict), "ttc_conflict_ids": list(ttc_conflict)}


def test_tally_counts_each_episode_of_hard_braking_once():
    tally = _Tally()
    # braking episodes: [-5, -5], [-4.5], [-6]; -4.0 is not above the threshold
    for a in (-1.0, -5.0, -5.0, -2.0, -4.5, -3.0, -HARD_BRAKE_MPS2, -6.0, -6.0, 1.0):
        tally.add(info(a))
    assert tally.hard_brakes == 3
    assert tally.max_decel == 6.0


def test_tally_collisions_conflicts_and_minima():
    tally = _Tally()
    tally.add(info(0.0, gap=3.0, ttc=4.0, conflict=["p1"]))
    tally.add(info(0.0, gap=0.4, ttc=0.5, conflict=["p1", "p2"], vru=["p2"], ttc_conflict=["p2"]))
    tally.add(info(0.0, gap=2.0, other=["car9"], vru=["p2"], ttc_conflict=["p2"]))
    assert tally.vru_hits == {"p2"} and tally.other_hits == {"car9"}
    assert tally.conflict_ids == {"p1", "p2"} and tally.conflict_ticks == 2
    assert tally.ttc_conflict_ids == {"p2"} and tally.ttc_conflict_ticks == 2  # 0.2 s exposed
    assert tally.min_gap == 0.4 and tally.min_ttc == 0.5
    assert tally.hard_brakes == 0 and tally.max_decel == 0.0


# ----------------------------------------------------------------------------- replay oracle

class FakeEnv:
    frame = 100


def tracks_now(xy_now: dict) -> PredictionContext:
    ids = list(xy_now)
    t, n = HISTORY + 1, len(ids)
    xy = np.repeat(np.array([xy_now[a] for a in ids], float)[None], t, axis=0)
    tr = Tracks(np.array(ids, dtype=object), np.full(n, P, np.int8), np.ones(n), np.ones(n),
                np.arange(t) * 0.1, np.ones((t, n), bool), xy, np.zeros((t, n, 2)),
                np.zeros((t, n, 2)), np.zeros((t, n)), np.zeros((t, n)))
    return PredictionContext(None, tr, SignalStates.empty())


def test_replay_oracle_reads_the_recording_and_reports_its_fill_fraction():
    env = FakeEnv()
    # "a" recorded for 40 of the 60 future frames (then it left), "b" never recorded
    record = {f: {"a": np.array([float(f), 1.0])} for f in range(101, 141)}
    record[150] = {"c": np.array([0.0, 0.0])}
    oracle = OraclePredictor().with_truth(RecordedFuture(record, env))
    ctx = tracks_now({"a": (7.0, 7.0), "b": (3.0, 4.0)})
    out = oracle.predict(ctx, ["a", "b"])
    np.testing.assert_array_equal(out[0, :40, 0], np.arange(101, 141))
    np.testing.assert_array_equal(out[0, 40:], np.tile([140.0, 1.0], (20, 1)))  # held
    np.testing.assert_array_equal(out[1], np.tile([3.0, 4.0], (HORIZON, 1)))  # held at the track
    assert oracle.fill_fraction == pytest.approx((20 + 60) / 120)
    env.frame = 120  # the source follows the env's frame
    out = oracle.predict(ctx, ["a"])
    np.testing.assert_array_equal(out[0, :20, 0], np.arange(121, 141))
    assert oracle.fill_fraction == pytest.approx((20 + 60 + 40) / 180)


# ----------------------------------------------------------------------------- run loop (SUMO)

class ListRecorder:
    """A Recorder noting what the run loop calls."""

    def __init__(self):
        self.calls = []

    def on_reset(self, env) -> None:
        self.calls.append("reset")

    def on_tick(self, env, plan_result, planner) -> None:
        self.calls.append(("tick", planner.last_result.predicted))

    def close(self) -> None:
        self.calls.append("close")


def test_recorder_is_closed_when_the_predictor_is_bad():
    rec = ListRecorder()
    with pytest.raises(PredictorSpecError, match="nope"):
        run_closed_loop(RunSpec("urban_grid", 0, "nope"), recorder=rec)
    assert rec.calls == ["close"]


class FiveHz(ConstantVelocityPredictor):
    name = "cv5"
    predict_hz = 5.0


@pytest.mark.sumo
@pytest.mark.slow
def test_run_loop_calls_the_recorder_and_uses_the_predictors_rate(monkeypatch):
    from predictor import predictors as registry

    monkeypatch.setattr(registry, "_REGISTERED", dict(registry._REGISTERED))
    registry.register_predictor("_cv5")(lambda arg: FiveHz())
    rec = ListRecorder()
    res = run_closed_loop(RunSpec("urban_grid", 0, "_cv5", duration_s=4.0, warmup_s=5.0),
                          recorder=rec)
    m = res.metrics
    ticks = [c for c in rec.calls if c[0] == "tick"]
    assert rec.calls[0] == "reset" and rec.calls[-1] == "close" and len(ticks) == m["ticks"] == 40
    assert m["predict_hz"] == 5.0 and m["predictor"] == "_cv5" and res.spec.run_id.endswith("_cv5")
    calls = sum(1 for _, predicted in ticks if predicted)
    assert calls == m["predict_calls"] == res.latencies_s.size and calls <= 20
    assert np.isnan(m["oracle_fill_frac"])
    fixed = run_closed_loop(RunSpec("urban_grid", 0, "_cv5", 2.0, 5.0, predict_hz=10.0))
    assert fixed.metrics["predict_hz"] == 10.0  # the spec's rate wins


@pytest.mark.sumo
@pytest.mark.slow
def test_replay_oracle_run_beats_cv_online():
    # 15 s: on the motion-layer world no prediction of seed 0's first 10 s has its 6 s future
    # inside the run (measured: 0 scored; 288 in 15 s)
    cv = run_closed_loop(RunSpec("urban_grid", 0, "cv", duration_s=15.0, warmup_s=30.0)).metrics
    oracle = run_closed_loop(RunSpec("urban_grid", 0, "oracle", duration_s=15.0,
                                     warmup_s=30.0)).metrics
    assert oracle["predict_hz"] == 10.0 and 0.0 <= oracle["oracle_fill_frac"] < 0.5
    assert oracle["n_scored_all"] > 0 and cv["n_scored_all"] > 0
    assert oracle["ade_all_m"] < 0.5 * cv["ade_all_m"]
    assert np.isfinite(oracle["fde_all_m"])



@pytest.mark.sumo
@pytest.mark.slow
def test_an_ego_arriving_in_the_first_half_step_of_a_tick_ends_the_episode():
    """right_hook seed 0 with cv: on the motion-layer world SUMO runs two 0.05 s steps per tick
    and this ego leaves the network in the first of them. Reading only the last step's arrivals,
    the env missed it and the next setSpeed raised "Vehicle 'ego' is not known"; SumoWorld now
    collects arrivals (and collisions) over both steps (`tick_arrived_ids`)."""
    m = run_closed_loop(RunSpec("right_hook", 0, "cv", duration_s=60.0, warmup_s=20.0)).metrics
    assert m["completed"] and m["ticks"] < 600


@pytest.mark.sumo
@pytest.mark.slow
def test_iterated_replay_oracle_removes_the_replay_divergence():
    """red_runners seed 3: the VRUs behind the cv planner's ego (the first pass) move
    differently behind the oracle's (measured with riders who do not yield: up to 0.89 m, ADE
    0.014 m; with riders who yield 3.38 m; on SUMO's own world right_hook seed 0 diverged by up
    to 47 m); one more pass, bound to the recording behind the oracle's own ego, is a fixed
    point (gap 0)."""
    one = run_closed_loop(RunSpec("red_runners", 3, "oracle", duration_s=60.0, warmup_s=20.0,
                                  oracle_passes=1)).metrics
    four = run_closed_loop(RunSpec("red_runners", 3, "oracle", duration_s=60.0, warmup_s=20.0,
                                   oracle_passes=4)).metrics
    assert one["oracle_passes_used"] == 1 and one["oracle_passes_asked"] == 1
    assert one["oracle_replay_gap_max_m"] > 0.5 and one["ade_all_m"] > 0.01
    # pass 2 (bound to the cv pass) differs, pass 3 (bound to pass 2) repeats it: a fixed
    # point after 3 of the 4 passes asked, and the scored run is bound to pass 2's recording
    assert four["oracle_passes_used"] == 3 and four["oracle_passes_asked"] == 4
    assert four["oracle_replay_gap_max_m"] == 0.0 and four["oracle_replay_unmatched"] == 0
    assert four["ade_all_m"] < 0.01


def test_run_spec_refuses_oracle_passes_out_of_range():
    for bad in (0, 11, True, 2.5, "3"):
        with pytest.raises(ValueError, match="oracle_passes"):
            RunSpec("urban_grid", 0, "oracle", oracle_passes=bad)


def test_stored_specs_hold_oracle_passes_only_where_they_change_the_run():
    from metrics.closed_loop.batch_exec import _spec_dict

    assert _spec_dict(RunSpec("zebra", 0, "cv", oracle_passes=1)) == _spec_dict(RunSpec("zebra", 0, "cv"))
    assert _spec_dict(RunSpec("zebra", 0, "cv"))["oracle_passes"] is None
    assert _spec_dict(RunSpec("zebra", 0, "x@degraded_oracle=drop:0.1"))["oracle_passes"] == 3
    assert _spec_dict(RunSpec("zebra", 0, "oracle", oracle_passes=1)) != _spec_dict(RunSpec("zebra", 0, "oracle"))
    assert RunSpec("zebra", 0, "mine@my.module:factory").uses_oracle_passes  # may need truth


class _GapEnv:
    """What ReplayGap reads of an env: ego.xy_m, tick.frame, tick.actors."""

    def __init__(self, frame, ids, xy):
        import types

        self.ego = types.SimpleNamespace(xy_m=np.zeros(2))
        n = len(ids)
        self.tick = types.SimpleNamespace(frame=frame, actors=ActorStates(
            np.array(ids, object), np.full(n, ActorType.PEDESTRIAN, np.int8), np.asarray(xy, float),
            np.zeros(n), np.zeros(n), np.full(n, 0.5), np.full(n, 0.5)))


def test_replay_gap_mean_max_and_unmatched_within_the_radius():
    from metrics.closed_loop.replay_oracle import ReplayGap

    record = {5: {"a": np.array([1.0, 0.0]), "b": np.array([0.0, 3.0])},
              6: {"a": np.array([1.0, 0.0])}}
    gap = ReplayGap(record, radius_m=50.0)
    gap.add(_GapEnv(5, ["a", "b", "far"], [[1.0, 0.0], [0.0, 2.0], [80.0, 0.0]]))
    assert gap.is_exact is False and gap.max_m == 1.0 and gap.unmatched == 0  # far: outside
    gap.add(_GapEnv(6, ["a", "b"], [[1.0, 0.0], [0.0, 2.0]]))  # b is missing from frame 6
    assert gap.unmatched == 1 and gap.mean_m == pytest.approx(1.0 / 3)
    exact = ReplayGap(record, radius_m=50.0)
    exact.add(_GapEnv(6, ["a"], [[1.0, 0.0]]))
    assert exact.is_exact and exact.mean_m == 0.0
    held = ReplayGap(record, radius_m=50.0)
    held.add(_GapEnv(7, ["a"], [[1.0, 0.0]]))  # past the recording's end: held, not exact
    assert held.max_m == 0.0 and not held.is_exact


def _rows(values: dict) -> dict:
    """runs.parquet-like columns from {(scenario, seed, predictor): {metric: value}}."""
    from metrics.closed_loop.compare import METRICS

    keys = list(values)
    cols = {"scenario": [k[0] for k in keys], "seed": [k[1] for k in keys],
            "predictor": [k[2] for k in keys]}
    for m, _, _ in METRICS:
        cols[m] = [values[k].get(m, 0.0) for k in keys]
    return cols


def test_paired_differences_use_only_same_scenario_and_seed():
    from metrics.closed_loop.compare import bootstrap_mean_ci, paired_table

    vals = {}
    for sd in range(6):
        vals[("a", sd, "ukf")] = {"hard_brakes": 10.0 + sd}
        vals[("a", sd, "fmnet")] = {"hard_brakes": 7.0 + sd}  # always 3 fewer
    vals[("a", 9, "fmnet")] = {"hard_brakes": 100.0}  # no ukf partner: left out
    rows = _rows(vals)
    t = paired_table(rows, "ukf", seed=0)
    r = next(x for x in t if x["scenario"] == "a" and x["metric"] == "hard_brakes")
    assert (r["n"], r["mean"], r["lo"], r["hi"]) == (6, -3.0, -3.0, -3.0)
    m, lo, hi = bootstrap_mean_ci([0.0, 1.0, 2.0, 3.0], seed=1)
    assert m == 1.5 and 0.0 <= lo < 1.5 < hi <= 3.0
    assert bootstrap_mean_ci([0.0, 1.0, 2.0, 3.0], seed=1) == (m, lo, hi)  # seeded


def test_goal_verdict_is_computed_from_the_pairs():
    from metrics.closed_loop.compare import goal_check

    def batch(fm_brakes, fm_travel):
        vals = {}
        for sd in range(8):
            vals[("a", sd, "ukf")] = {"conflicts": 4.0, "hard_brakes": 10.0, "travel_time_s": 50.0}
            vals[("a", sd, "fmnet")] = {"conflicts": 4.0, "hard_brakes": fm_brakes + sd % 2,
                                        "travel_time_s": fm_travel}
        return _rows(vals)

    assert goal_check(batch(2.0, 51.0), seed=0, min_pairs=8)["verdict"] == "met"
    assert goal_check(batch(2.0, 60.0), seed=0, min_pairs=8)["verdict"] == "not met"  # 20 % slower
    assert goal_check(batch(9.0, 50.0), seed=0, min_pairs=8)["verdict"] == "not met"
    assert goal_check(batch(2.0, 51.0), seed=0)["verdict"].startswith("undecided")  # 8 < 20
    g = goal_check(batch(2.0, 51.0), seed=0)
    assert g["n"] == 8 and g["hard_brakes"][0] == pytest.approx(20 / 80)


def test_verdict_lines_say_better_worse_and_open_from_the_intervals():
    from metrics.closed_loop.compare import paired_table, verdict_lines

    vals = {}
    for sd in range(6):
        vals[("a", sd, "ukf")] = {"hard_brakes": 10.0, "progress": 0.8, "conflicts": 2.0}
        vals[("a", sd, "fmnet")] = {"hard_brakes": 7.0 + sd % 2,  # fewer brakes: better
                                    "progress": 0.7 - 0.01 * sd,  # less progress: worse
                                    "conflicts": 2.0 + (-1) ** sd}  # +-1: holds 0
    tables = {"ukf": paired_table(_rows(vals), "ukf", seed=0)}
    (line,) = verdict_lines(tables, ["fmnet"])
    better, worse = line.split("better at ")[1].split("; worse at ")
    assert better.startswith("hard brakes -2.50") and "progress" not in better
    assert worse.startswith("progress -0.13") and "VRU conflicts" in line.split("not resolved")[1]
    assert "VRU encounters" not in line  # a score without a direction gets no verdict
    assert "up to 6 pairs; fewer than 20 pairs" in line and "indicative only" in line
    assert verdict_lines(tables, ["nobody"]) == []


def test_exposure_lines_count_encounters_per_scenario():
    from metrics.closed_loop.compare import exposure_lines

    rows = {"scenario": ["a", "a", "b"], "vru_encounters": [2, 0, 5],
            "vru_in_corridor": [3, 1, 5]}
    lines = exposure_lines(rows)
    assert lines[2] == "| a | 2 | 1.0 | 2.0 | 50% |" and lines[3] == "| b | 1 | 5.0 | 5.0 | 100% |"


def test_a_stored_run_of_an_older_closed_loop_version_or_scenario_is_run_again(tmp_path):
    """A batch folder's results made by older code (another CLOSED_LOOP_VERSION, or none) or
    by a scenario file that has changed since are not reused: resume skips only runs of the
    same spec, version and scenario content."""
    import json

    from metrics.closed_loop import batch_exec
    from metrics.closed_loop.batch_exec import _spec_dict, load_result, result_path
    from metrics.closed_loop.run import CLOSED_LOOP_VERSION
    from sim.scenario.spec import SCENARIO_DIR as BUILTIN_DIR

    scenario = tmp_path / "zebra_copy.toml"
    text = (BUILTIN_DIR / "zebra.toml").read_text().replace('name = "zebra"', 'name = "zebra_copy"')
    scenario.write_text(text)
    spec = RunSpec(str(scenario), 0, "cv")
    stored = {"spec": _spec_dict(spec), "metrics": {}, "latencies_s": [],
              "predictions": {"frame": [], "actor_id": [], "actor_type": [], "ade_m": [],
                              "fde_m": []}}
    path = result_path(tmp_path / "batch", spec)
    assert path.parent == tmp_path / "batch" / "runs"  # a .toml path stays inside the folder
    assert path.name.startswith("zebra_copy-") and path.name.endswith("_s000_cv.json")
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps(stored))
    assert load_result(tmp_path / "batch", spec) is not None
    stored["spec"]["closed_loop_version"] = CLOSED_LOOP_VERSION - 1
    path.write_text(json.dumps(stored))
    assert load_result(tmp_path / "batch", spec) is None
    del stored["spec"]["closed_loop_version"]
    path.write_text(json.dumps(stored))
    assert load_result(tmp_path / "batch", spec) is None
    stored["spec"]["closed_loop_version"] = CLOSED_LOOP_VERSION
    path.write_text(json.dumps(stored))
    assert load_result(tmp_path / "batch", spec) is not None
    scenario.write_text(text.replace("[vru_motion]\nenabled = true", "[vru_motion]\nenabled = false"))
    batch_exec._scenario_sha256.cache_clear()  # a new process reads the edited file
    assert load_result(tmp_path / "batch", spec) is None
