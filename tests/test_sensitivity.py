"""The sensitivity sweep (metrics/closed_loop/sensitivity*.py): levels, verdicts, the page on a
hand-built runs table, the cause classifier, and one small real-SUMO sweep (slow)."""

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from metrics.closed_loop.sensitivity import LEVELS, Level, level_specs, main, sweep_specs
from metrics.closed_loop.sensitivity_causes import causes_markdown, classify, summarise_vru
from metrics.closed_loop.sensitivity_page import SCORES, axis_curve, verdict, write_page
from predictor.predictors import make_predictors, spec_label


def test_levels_are_the_issue_grid_and_their_specs_build():
    assert [lv.value for lv in LEVELS["noise"]] == [0, 0.1, 0.25, 0.5, 1.0]
    assert [lv.value for lv in LEVELS["latency"]] == [0, 0.3, 1.0, 2.0]  # 2: past the 1 s buffer
    assert [lv.value for lv in LEVELS["heading"]] == [0, 15, 45]
    assert [lv.value for lv in LEVELS["drop"]] == [0, 0.1, 0.3, 1.0]  # 1: blind to motion
    assert [lv.value for lv in LEVELS["noise_persistent"]] == [0, 0.1, 0.25, 0.5, 1.0]
    specs = level_specs()
    assert specs[0] == "oracle" and len(specs) == 17 and len(set(map(spec_label, specs))) == 17
    built = make_predictors(specs)  # unbound; labels unique
    assert built["noise_0p25"].degradation.noise_k_mps == 0.25
    assert built["noise_0p25"].degradation.noise_tau_s == 0.0
    persistent = built["noise_persistent_0p25"].degradation
    assert (persistent.noise_k_mps, persistent.noise_tau_s) == (0.25, 2.0)
    assert built["drop_0p3"].degradation.drop_frac == 0.3
    assert built["drop_1"].degradation.drop_frac == 1.0
    runs = sweep_specs(["a", "b"], [0, 1], duration_s=5, warmup_s=2)
    assert len(runs) == 68 and runs[0].predictor == "oracle"
    assert {r.oracle_passes for r in runs} == {3}


def _curve(means, lo_hi):
    lv = [Level("noise", v, "m/s") for v in (0, 0.1, 0.5, 1)]
    return [(lv[0], 0.0, 0.0, 0.0, 0.0, 0)] + [
        (lv[i + 1], 1.0, m, lo, hi, 10) for i, (m, (lo, hi)) in enumerate(zip(means, lo_hi))]


def test_verdict_says_monotone_and_where_resolved():
    s = verdict(_curve([0.1, 0.5, 1.0], [(-0.1, 0.3), (0.1, 0.9), (0.5, 1.5)]), "conflicts", -1)
    assert "monotone, worsening" in s and "resolved from 0.5 m/s" in s and "every higher" in s
    assert "n = 10 pairs" in s  # fewer than compare.MIN_PAIRS: said to be indicative
    s = verdict(_curve([0.1, -0.2, 0.3], [(-0.1, 0.3), (-0.5, 0.1), (-0.2, 0.8)]), "x", -1)
    assert "not monotone" in s and "resolved at no level" in s
    s = verdict(_curve([-0.1, -0.3, -0.4], [(-0.2, -0.01), (-0.5, 0.1), (-0.7, -0.1)]), "pdm", 1)
    assert "worsening" in s and "from 0.1 m/s" in s and "not at every higher" in s
    s = verdict(_curve([0.0, 0.0, 0.0], [(0, 0), (0, 0), (0, 0)]), "coll", -1)
    assert "flat" in s


def _runs_table(path):
    """Two scenarios x 6 seeds: conflicts grow with noise k (2 per m/s), ADE = k."""
    rows = {c: [] for c in ("run_id", "scenario", "seed", "predictor", "status", "ade_all_m",
                            "n_scored_all", "min_ttc_conflict_s", "vru_encounters")}
    for m, _, _ in SCORES:
        if m != "min_ttc_capped_s":
            rows[m] = []
    rng = np.random.default_rng(0)
    for sc in ("s1", "s2"):
        for seed in range(6):
            base = rng.integers(0, 3)
            for lv in LEVELS["noise"]:
                rows["run_id"].append(f"{sc}_{seed}_{lv.label}")
                rows["scenario"].append(sc)
                rows["seed"].append(seed)
                rows["predictor"].append(lv.label)
                rows["status"].append("ok")
                rows["ade_all_m"].append(lv.value + 0.01)
                rows["n_scored_all"].append(100)
                rows["min_ttc_conflict_s"].append(float("inf"))
                rows["vru_encounters"].append(2)
                for m, _, _ in SCORES:
                    if m != "min_ttc_capped_s":
                        rows[m].append(float(base + 2 * lv.value * (m == "conflicts")))
    pq.write_table(pa.table(rows), path)


@pytest.mark.slow
def test_page_on_a_hand_built_table(tmp_path):
    _runs_table(tmp_path / "runs.parquet")
    page = write_page(tmp_path / "runs.parquet", tmp_path / "page", levels={"noise": LEVELS["noise"]},
                      scale="test scale", seed=0)
    text = page.read_text()
    assert "test scale" in text and (tmp_path / "page" / "sensitivity.png").is_file()
    assert "**VRU conflicts (proximity)** on noise: monotone, worsening with the degradation; resolved " \
           "from 0.1 m/s" in text
    assert "**hard brakes** on noise: flat" in text
    assert ("Safety scores that worsen monotonically with every degradation (only diagnostic "
            "axes here, so those are judged) and are resolved between the oracle and the last "
            "level of a noise axis: on the means (the mean paired difference never moves toward "
            "better from one level to the next) **VRU conflicts (proximity) (resolved on noise)**"
            ) in text
    assert "sensitivity_trend.py) **VRU conflicts (proximity) (resolved on noise)**." in text
    assert ("- TTC conflicts (TTC < 1 s, ego moving): means worsen monotonically on no axis "
            "(of noise); within the pairs' noise on no axis (not on noise: slope +0.000 "
            "[+0.000, +0.000] a level, last level not resolved worse, n = 12, below 20: "
            "indicative); not resolved at noise 1 m/s") in text
    from metrics.closed_loop.sensitivity_page import load_rows
    from metrics.closed_loop.compare import paired_table

    rows = load_rows(tmp_path / "runs.parquet")
    curve = axis_curve(paired_table(rows, "oracle", seed=0, metrics=SCORES), LEVELS["noise"],
                       "conflicts", rows)
    np.testing.assert_allclose([c[2] for c in curve], [0, 0.2, 0.5, 1.0, 2.0])
    np.testing.assert_allclose([c[1] for c in curve], [0.01, 0.11, 0.26, 0.51, 1.01])


def _tick(**kw):
    t = {"frame": 10, "ego_speed_mps": 5.0, "gap_m": 1.0, "ttc_s": 0.8, "lon_m": 5.0,
         "lat_m": 0.0, "half_corridor_m": 1.7, "rear_m": -2.4, "miss_1s_m": 0.0, "hit": False}
    t.update(kw)
    return t


def test_cause_classifier_takes_the_first_cause_that_fits():
    assert classify([_tick(ego_speed_mps=0.0)], None) == "ego_stopped"
    assert classify([_tick(miss_1s_m=0.8)], None) == "replay_diverged"
    assert classify([_tick(lat_m=3.0), _tick(lon_m=-4.0)], None) == "beside_path"
    assert classify([_tick()], 5) == "yielded_late"
    assert classify([_tick()], None) == "not_yielded"
    assert classify([_tick(miss_1s_m=float("nan"))], 20) == "not_yielded"  # yielded after it


def test_causes_page_counts_causes_and_places_the_collisions():
    moving = [_tick(frame=f, mode="yield", yielding_to=True, hit_ego_speed_mps=float("nan"))
              for f in (10, 11)] + [_tick(frame=f, hit=True, hit_ego_speed_mps=v, mode="yield",
                                          yielding_to=True, hit_lon_lat_m=at)
                                    for f, v, at in ((12, 0.0, [2.6, 0.0]), (13, 3.0, [0.7, 1.7]),
                                                     (20, 3.0, [2.4, 0.2]))]  # a second contact, front
    beside = [_tick(lat_m=3.0, ttc_s=float("inf"), mode="cruise", yielding_to=False,
                    hit_ego_speed_mps=float("nan"))]
    ids = {"run_id": "right_hook_s000_oracle", "scenario": "right_hook", "seed": 0}
    vrus = [summarise_vru(moving, 9, vru="p0", **ids), summarise_vru(beside, None, vru="p1", **ids)]
    assert [v["cause"] for v in vrus] == ["yielded_late", "beside_path"]
    assert [v["in_path_moving_ticks"] for v in vrus] == [5, 0]
    assert vrus[0]["hit_kinds"] == ["front", "lateral", "stopped_ego"]
    assert vrus[0]["hit_at_fault"]  # its second contact starts as a front hit while moving
    first_only = summarise_vru(moving[:-1], 9, vru="p0", **ids)  # one contact, begun standing
    assert not first_only["hit_at_fault"]
    assert [v["ttc_conflict"] for v in vrus] == [True, False]
    assert vrus[0]["hit_at"]["frame"] == 12 and vrus[1]["hit_at"] is None
    assert vrus[0]["max_hit_ego_speed_mps"] == 3.0 and np.isnan(vrus[1]["max_hit_ego_speed_mps"])
    run = {"run_id": ids["run_id"], "scenario": ids["scenario"], "vrus": vrus,
           "rerun_conflicts": 2, "row_conflicts": 2,
           "rerun_vru_collisions": 1, "row_vru_collisions": 1, "at_fault_vru_collisions": 1,
           "vru_encounters": 3, "vru_in_corridor": 2, "online_ade_m": 0.05, "fill_frac": 0.0}
    text = causes_markdown([run])
    assert "| right_hook | 1 | 3.0 | 0 | 2 | 0 | 0 | 1 | 1 | 0 | yielded_late 1 |" in text
    assert "never in the ego's path while it moved (>= 0.5 m/s): 1 of 2; TTC conflicts" in text
    assert "the runs' `ttc_conflicts`): 1 of 2." in text
    assert "| right_hook_s000_oracle | p0 | yielded_late | 0.0 | 3.0 | +5.0 | +0.0 | yield | yes | " \
        "front, lateral, stopped_ego | yes |" in text


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    assert main(["--scenarios", "no_such_scenario", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no_such_scenario" in err
    assert main(["--seeds", "x", "--out", str(tmp_path / "o")]) == 2
    assert main(["--workers", "0", "--out", str(tmp_path / "o")]) == 2


@pytest.mark.slow
@pytest.mark.sumo
def test_small_real_sweep_writes_the_page(tmp_path):
    out = tmp_path / "sweep"
    rc = main(["--scenarios", "right_hook", "--seeds", "0", "--axes", "heading",
               "--duration", "6", "--warmup", "3", "--out", str(out)])
    assert rc == 0
    rows = pq.read_table(out / "runs.parquet").to_pydict()
    assert sorted(rows["predictor"]) == ["heading_15", "heading_45", "oracle"]
    ade = dict(zip(rows["predictor"], rows["ade_all_m"]))
    text = (out / "sensitivity.md").read_text()
    assert "**PDM score** on heading:" in text and "1 scenarios (right_hook) x 1 seeds" in text
    if np.isfinite(ade["oracle"]):  # predictions scored: the heading error shows in the ADE
        assert ade["oracle"] < ade["heading_15"] < ade["heading_45"]


def test_cause_recorder_compares_a_prediction_with_the_frame_it_was_made_for():
    """The planner predicts at frame f (before the step), the recorder sees the env at f + 1:
    an exact prediction of a 5 m/s rider must miss by 0 at 1 s, not by one tick (0.5 m), which
    is what labelled conflicts of exact replays `replay_diverged`."""
    import types

    from metrics.closed_loop.sensitivity_causes import LOOK_AHEAD, CauseRecorder
    from sim.closed_loop.env import EgoState
    from sim.types import DT_S, HORIZON, ActorStates, ActorType, Prediction

    def rider_x(frame):
        return 5.0 * DT_S * frame

    ego = EgoState(np.array([0.0, 1.5]), 0.0, 0.0, 0.0, 0.0, 5.0, 1.8)  # beside the rider's path
    rec, env = CauseRecorder(), types.SimpleNamespace(ego=ego, collision_events=[])
    for f in range(-20, 5):  # the planner's frame
        pred = Prediction(f * DT_S, np.array(["bike_0"], object),
                          np.array([ActorType.BICYCLE], np.int8), np.array([0.6]),
                          np.array([[[rider_x(f + h + 1), 0.0] for h in range(HORIZON)]]))
        env.frame = f + 1  # after the step
        env.tick = types.SimpleNamespace(actors=ActorStates(
            np.array(["bike_0"], object), np.array([ActorType.BICYCLE], np.int8),
            np.array([[rider_x(f + 1), 0.0]]), np.zeros(1), np.full(1, 5.0), np.full(1, 1.8),
            np.full(1, 0.6)))
        plan = types.SimpleNamespace(mode="follow", conflict_id="", predicted=True)
        rec.on_tick(env, plan, types.SimpleNamespace(last_prediction=pred))
    misses = [t["miss_1s_m"] for t in rec.events["bike_0"] if np.isfinite(t["miss_1s_m"])]
    assert len(misses) >= 25 - LOOK_AHEAD - 1 and max(misses) < 1e-9


def _trend_rows(values_by_seed):
    """A runs table of the noise axis: values_by_seed[seed] = the score at each level."""
    rows = {"scenario": [], "seed": [], "predictor": [], "x": []}
    for seed, values in enumerate(values_by_seed):
        for lv, v in zip(LEVELS["noise"], values):
            rows["scenario"].append("s")
            rows["seed"].append(seed)
            rows["predictor"].append(lv.label)
            rows["x"].append(v)
    return rows


def test_trend_resolves_a_monotone_worsening_within_the_noise_of_its_pairs():
    from metrics.closed_loop.sensitivity_trend import axis_trend

    from metrics.closed_loop.sensitivity_page import _shape

    rng = np.random.default_rng(5)
    # worse (higher) by 1 a level past the mild one, whose mean wanders a little below the oracle
    grows = [list(np.array([0, -0.05, 1, 2, 3]) + np.r_[0, rng.normal(0, 0.5, 4)])
             for _ in range(20)]
    means = np.mean(grows, axis=0)
    assert means[1] < 0  # so the test on the means fails ...
    curve = [(lv, 0.0, float(m), 0.0, 0.0, 20) for lv, m in zip(LEVELS["noise"], means)]
    assert _shape(curve, -1) == "not monotone"
    t = axis_trend(_trend_rows(grows), LEVELS["noise"], "x", -1, seed=0)  # ... and this one passes
    assert t.worsens and t.lo > 0 and t.end_worse and t.n == 20 and not t.reversals
    assert 0.6 < t.slope < 1.0  # least-squares slope of 0, -0.05, 1, 2, 3 over ranks 0..4: 0.8
    # a resolved trend whose last level is not resolved worse than the oracle does not pass
    back = [[0, 2, 3, 1, 0.1 * (-1) ** s] for s in range(20)]
    t = axis_trend(_trend_rows(back), LEVELS["noise"], "x", -1, seed=0)
    assert not t.end_worse and not t.worsens
    # the same data is an improvement for a score where higher is better
    assert not axis_trend(_trend_rows(grows), LEVELS["noise"], "x", +1, seed=0).worsens
    # a resolved step toward better fails the test even when the overall slope is resolved
    dip = [[0, 1, 3, 1, 4] for _ in range(20)]
    t = axis_trend(_trend_rows(dip), LEVELS["noise"], "x", -1, seed=0)
    assert t.lo > 0 and t.reversals == ("0.25 -> 0.5 m/s",) and not t.worsens
    # a score that does not respond at all: slope 0, not worsening
    flat = [[1, 1, 1, 1, 1] for _ in range(20)]
    t = axis_trend(_trend_rows(flat), LEVELS["noise"], "x", -1, seed=0)
    assert t.slope == 0 and not t.worsens
    # a pair that misses a level is left out of the slope
    part = _trend_rows(grows)
    part["x"][0] = None
    assert axis_trend(part, LEVELS["noise"], "x", -1, seed=0).n == 19


def test_error_persistence_tells_a_fresh_error_from_a_persisting_one(tmp_path):
    from metrics.closed_loop.error_persistence import fde_lag_correlation, main as persistence_main

    rng = np.random.default_rng(0)
    rows = {"run_id": [], "predictor": [], "frame": [], "actor_id": [], "fde_m": []}
    slow = np.cumsum(rng.normal(0, 0.1, 400))  # a random walk: each call's error is the last's
    for label, fde in (("fresh", rng.normal(3, 1, 400)), ("persisting", 3 + slow)):
        for f, e in enumerate(fde):
            rows["run_id"].append("r")
            rows["predictor"].append(label)
            rows["frame"].append(f)
            rows["actor_id"].append(f"a{f // 200}")  # two actors of 200 frames each
            rows["fde_m"].append(float(e))
    pq.write_table(pa.table(rows), tmp_path / "predictions.parquet")
    got = fde_lag_correlation(tmp_path / "predictions.parquet", lag_s=0.5)
    assert abs(got["fresh"][0]) < 0.2 and got["persisting"][0] > 0.8
    assert got["fresh"][1] == 2 * (200 - 5)  # pairs 5 frames apart within each actor only
    assert persistence_main([str(tmp_path / "nothing.parquet")]) == 2


def test_safety_headline_leaves_the_diagnostic_fresh_noise_out(tmp_path):
    """A score that worsens with persistent noise and not with fresh noise passes the headline,
    which names the fresh-noise axis as diagnostic; without the persistent axis it would not."""
    from metrics.closed_loop.compare import paired_table
    from metrics.closed_loop.sensitivity_page import safety_summary

    levels = {"noise": LEVELS["noise"], "noise_persistent": LEVELS["noise_persistent"]}
    rows = {"scenario": [], "seed": [], "predictor": [], "run_id": [], "ade_all_m": [],
            "n_scored_all": []}
    for m, _, _ in SCORES:
        rows[m] = []
    rng = np.random.default_rng(0)
    for seed in range(20):
        for axis, lvs in levels.items():
            for i, lv in enumerate(lvs):
                if lv.value == 0 and axis == "noise_persistent":
                    continue  # one oracle run per pair
                rows["scenario"].append("s")
                rows["seed"].append(seed)
                rows["predictor"].append(lv.label)
                rows["run_id"].append(f"{seed}_{lv.label}")
                rows["ade_all_m"].append(lv.value)
                rows["n_scored_all"].append(10)
                for m, _, better in SCORES:
                    worse = i + rng.normal(0, 0.3) if axis == "noise_persistent" else 0.0
                    rows[m].append(float(-better * worse))
    table = paired_table(rows, "oracle", seed=0, metrics=SCORES)
    text = safety_summary(table, levels, rows, seed=0)
    assert "every degradation but noise (diagnostic" in text
    assert "VRU collisions (any) (resolved on noise_persistent)" in text.split("\n")[0]
    assert "not resolved at noise 1 m/s" in text  # the diagnostic axis is still reported
    alone = safety_summary(table, {"noise": LEVELS["noise"]}, rows, seed=0)
    assert "**none**" in alone.split("\n")[0]  # with only the diagnostic axis it is judged
    assert "only diagnostic axes here" in alone.split("\n")[0]
    # a score resolved only on the diagnostic axis does not pass
    swap = {"noise_persistent": "noise", "noise": "noise_persistent"}
    swapped = dict(rows, predictor=[swap.get(p.rsplit("_", 1)[0], "") + "_" + p.rsplit("_", 1)[1]
                                    if p != "oracle" else p for p in rows["predictor"]])
    table = paired_table(swapped, "oracle", seed=0, metrics=SCORES)
    text = safety_summary(table, levels, swapped, seed=0)
    assert text.split("\n")[0].count("**none**") == 2
    assert "resolved at noise 1 m/s; not resolved at noise_persistent 1 m/s" in text  # read
