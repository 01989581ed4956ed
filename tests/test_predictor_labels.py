"""Predictor labels, `LABEL@SPEC` (predictor.predictors): two predictors of one factory in one
command, keyed by their labels in metrics.evaluate, metrics.replay, metrics.closed_loop.batch (run ids,
runs.parquet, summary.md, resume, recordings) and metrics.closed_loop.compare (--baselines)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from predictor.baselines import ConstantVelocityPredictor
from predictor.predictors import (PredictorSpec, PredictorSpecError, make_predictor,
                                  make_predictors, spec_label)


# ----------------------------------------------------------------------------- parsing

@pytest.mark.parametrize("spec, label, name, arg", [
    ("cv", None, "cv", None),
    ("fmnet=runs/x", None, "fmnet", "runs/x"),
    ("uni@fmnet=runs/x", "uni", "fmnet", "runs/x"),
    (" fmnet_mtp3 @ fmnet = runs/mm400_mtp3 ", "fmnet_mtp3", "fmnet", "runs/mm400_mtp3"),
    ("a-1@cv", "a-1", "cv", None),
    ("mine@my_preds:make=0.5", "mine", "my_preds:make", "0.5"),
    ("fmnet=runs/a@b", None, "fmnet", "runs/a@b"),  # an '@' after '=' belongs to the PATH
    ("x@fmnet=runs/a@b", "x", "fmnet", "runs/a@b"),
])
def test_label_prefix_is_parsed(spec, label, name, arg):
    parsed = PredictorSpec.parse(spec)
    assert (parsed.label, parsed.name, parsed.arg) == (label or name, name, arg)
    assert spec_label(spec) == (label or name)


@pytest.mark.parametrize("spec, needle", [
    ("@cv", "label '' must be letters, digits, '_' and '-' only"),
    ("a b@cv", "label 'a b' must be"),
    ("a/b@cv", "label 'a/b' must be"),
    ("a.b@cv", "label 'a.b' must be"),
    ("é@cv", "label 'é' must be"),
    ("a@", "no predictor after 'a@'"),
    ("a@ =x", "empty predictor spec"),
    ("a@b@cv", "one LABEL@ prefix only"),
])
def test_bad_labels_are_one_line_errors_naming_the_spec(spec, needle):
    for call in (spec_label, PredictorSpec.parse, make_predictor, lambda s: make_predictors([s])):
        with pytest.raises(PredictorSpecError) as e:
            call(spec)
        assert needle in str(e.value) and "\n" not in str(e.value)
        assert repr(spec.strip()) in str(e.value) or repr(spec) in str(e.value)


def test_two_labels_of_one_factory_are_built_apart():
    got = make_predictors(["a@cv", "b@cv", "cv"])
    assert list(got) == ["a", "b", "cv"]
    assert all(isinstance(p, ConstantVelocityPredictor) for p in got.values())
    assert got["a"] is not got["b"]
    assert isinstance(make_predictor("a@cv"), ConstantVelocityPredictor)


def test_a_label_twice_or_a_label_that_is_another_predictor_is_refused():
    with pytest.raises(PredictorSpecError, match=r"'a' given more than once .*LABEL@SPEC"):
        make_predictors(["a@cv", "a@ukf"])
    with pytest.raises(PredictorSpecError, match=r"'cv' given more than once"):
        make_predictors(["cv", "cv@cv"])  # same label either way
    with pytest.raises(PredictorSpecError, match=r"'ukf@cv': label 'ukf' is the name of another"):
        make_predictors(["ukf@cv"])  # would put cv's numbers in ukf's rows
    assert list(make_predictors(["cv@cv"])) == ["cv"]  # its own name is fine


def test_external_spec_takes_a_label():
    got = make_predictors(["ex1@examples.stop_or_go:make=0.3",
                           "ex2@examples.stop_or_go:make=0.6"])
    assert list(got) == ["ex1", "ex2"]
    with pytest.raises(PredictorSpecError, match=r"given more than once"):
        make_predictors(["examples.stop_or_go:make=0.3", "examples.stop_or_go:make=0.6"])


def test_cli_refusals_exit_2_with_one_line(tmp_path, capsys):
    from metrics.closed_loop.batch import main as batch_main
    from metrics.evaluate import main as eval_main

    assert batch_main(["--out", str(tmp_path / "o"), "--predictors", "a b@cv"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("metrics.batch: --predictors: predictor spec 'a b@cv'") and "\n" not in err
    assert eval_main(["--data", str(tmp_path), "--predictors", "a@cv", "a@cv", "--out",
                      str(tmp_path / "e")]) == 2
    err = capsys.readouterr().err.strip()
    assert "'a' given more than once" in err and "\n" not in err


# ----------------------------------------------------------------------------- closed_loop_compare

def _runs_parquet(path, values: dict) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    from metrics.closed_loop.compare import METRICS

    keys = list(values)
    cols = {"run_id": [f"{k[0]}_s{k[1]:03d}_{k[2]}" for k in keys],
            "scenario": [k[0] for k in keys], "seed": [k[1] for k in keys],
            "predictor": [k[2] for k in keys], "status": ["ok"] * len(keys)}
    for m, _, _ in METRICS:
        cols[m] = [float(values[k].get(m, 0.0)) for k in keys]
    path.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.table(cols), path / "runs.parquet")


@pytest.mark.slow
def test_compare_pairs_against_any_label_with_baselines(tmp_path, capsys):
    from metrics.closed_loop.compare import METRICS, main

    vals = {}
    for sd in range(5):
        vals[("a", sd, "ukf")] = {"hard_brakes": 9.0, "travel_time_s": 50.0}
        vals[("a", sd, "fmnet_uni")] = {"hard_brakes": 6.0 + sd, "travel_time_s": 50.0}
        vals[("a", sd, "fmnet_mtp3")] = {"hard_brakes": 4.0 + sd, "travel_time_s": 51.0}
    _runs_parquet(tmp_path / "b", vals)
    assert main([str(tmp_path / "b"), "--out", str(tmp_path / "c"), "--baselines",
                 "fmnet_uni", "--goal-predictor", "fmnet_mtp3"]) == 0
    md = (tmp_path / "c" / "paired.md").read_text()
    assert "## Against fmnet_uni" in md and "## Against ukf" not in md
    row = next(ln for ln in md.splitlines() if ln.startswith("| fmnet_mtp3 |"))
    hard = row.split("|")[2 + [m for m, _, _ in METRICS].index("hard_brakes")]
    assert hard.strip().startswith("-2.00 [-2.00, -2.00] n=5")  # always 2 fewer, same seeds
    assert "ratio fmnet_mtp3 / ukf" in md  # the goal checked for the named label
    capsys.readouterr()
    assert main([str(tmp_path / "b"), "--out", str(tmp_path / "d")]) == 2  # cv is not there
    err = capsys.readouterr().err.strip()
    assert "--baselines: cv not in" in err and "labels there: ukf, fmnet_uni, fmnet_mtp3" in err
    assert main([str(tmp_path / "b"), "--out", str(tmp_path / "d"), "--refs", "ukf"]) == 0
    # several goal labels: one goal section each, in the order given
    assert main([str(tmp_path / "b"), "--out", str(tmp_path / "e"), "--refs", "ukf",
                 "--goal-predictor", "fmnet_uni", "fmnet_mtp3"]) == 0
    md = (tmp_path / "e" / "paired.md").read_text()
    goals = [ln for ln in md.splitlines() if ln.startswith("## Goal:")]
    assert goals == ["## Goal: fmnet_uni <= 0.5 x UKF's VRU conflicts or hard brakes at <= 1.05 x "
                     "travel time", "## Goal: fmnet_mtp3 <= 0.5 x UKF's VRU conflicts or hard "
                     "brakes at <= 1.05 x travel time"]
    assert "ratio fmnet_uni / ukf" in md and "ratio fmnet_mtp3 / ukf" in md


# ----------------------------------------------------------------------------- real runs

@pytest.mark.sumo
def test_evaluate_and_replay_key_by_label(tiny_dataset, tmp_path):
    from metrics.evaluate import EvalConfig, evaluate
    from metrics.replay import ReplayConfig, replay
    from sim.rerun import read_recording

    cfg = EvalConfig(tiny_dataset, split="all", stride=40, max_samples=30)
    res = evaluate(cfg, make_predictors(["a@cv", "b@cv"]), progress=False)
    rows = {(r["actor_type"], r["predictor"]): r for r in res.summary_rows()}
    assert {p for _, p in rows} == {"a", "b"}
    for (t, p), r in rows.items():
        if p == "a":
            b = rows[(t, "b")]
            assert {k: v for k, v in r.items() if k != "predictor"} == \
                {k: v for k, v in b.items() if k != "predictor"}
    rrd = tmp_path / "r.rrd"
    out = replay(ReplayConfig(tiny_dataset, "urban_grid_s000", rrd, predictors=("a@cv", "b@cv"),
                              start_frame=150, frames=40, every=10, radius_m=0.0, max_rasters=0))
    assert list(out["scores"]) == ["a", "b"] and out["scores"]["a"] == out["scores"]["b"]
    assert out["scores"]["a"]["n"] > 0
    ents = set(read_recording(rrd))
    assert {"/world/predictions/a", "/world/predictions/b"} <= ents


@pytest.mark.sumo
@pytest.mark.slow
def test_batch_with_two_labels_of_one_predictor_gives_identical_rows(tmp_path):
    import pyarrow.parquet as pq

    from metrics.closed_loop.batch import main
    from sim.rerun import read_recording

    out = tmp_path / "batch"
    argv = ["--scenarios", "urban_grid", "--seeds", "0", "--predictors", "a@cv", "b@cv",
            "--duration", "15", "--warmup", "30", "--workers", "1", "--out", str(out),
            "--rrd-dir", str(out / "rrd")]
    assert main(argv) == 0
    runs = pq.read_table(out / "runs.parquet").to_pydict()
    assert runs["predictor"] == ["a", "b"] and runs["predictor_spec"] == ["a@cv", "b@cv"]
    assert runs["run_id"] == ["urban_grid_s000_a", "urban_grid_s000_b"]
    timing = {"run_id", "predictor", "predictor_spec", "wall_s", "rtf", "latency_median_ms",
              "latency_p99_ms", "latencies_s"}
    for k in set(runs) - timing:  # the same simulation and predictor: the same numbers
        a, b = runs[k]
        assert a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b)), k
    assert runs["ticks"] == [150, 150] and runs["status"] == ["ok", "ok"]
    preds = pq.read_table(out / "predictions.parquet").to_pydict()
    assert set(preds["predictor"]) == {"a", "b"}
    per = {p: [(f, i, e) for f, i, e, q in zip(preds["frame"], preds["actor_id"], preds["ade_m"],
                                                preds["predictor"]) if q == p] for p in "ab"}
    assert per["a"] == per["b"] and len(per["a"]) == runs["n_scored_all"][0] > 0
    md = (out / "summary.md").read_text()
    line = {p: next(ln for ln in md.splitlines() if ln.startswith(f"| {p} |")) for p in "ab"}
    assert line["a"].split("|")[2:19] == line["b"].split("|")[2:19]  # runs .. speed, not latency
    for p in "ab":  # the recording names its predictions by the label
        ents = set(read_recording(out / "rrd" / f"urban_grid_s000_{p}.rrd"))
        assert f"/world/predictions/{p}" in ents
    stored = json.loads((out / "runs" / "urban_grid_s000_a.json").read_text())
    assert stored["spec"]["predictor"] == "a@cv"
    mtime = (out / "runs" / "urban_grid_s000_a.json").stat().st_mtime_ns
    assert main(argv) == 0  # resume: both skipped, keyed by label
    assert (out / "runs" / "urban_grid_s000_a.json").stat().st_mtime_ns == mtime
    assert "0 ran, 0 failed, 2 skipped" in (out / "summary.md").read_text()
    np.testing.assert_array_equal(pq.read_table(out / "runs.parquet")["ticks"].to_numpy(),
                                  [150, 150])
