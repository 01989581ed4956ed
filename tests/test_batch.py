"""`python -m metrics.batch`: seed parsing, bad input rejected before any run (exit 2, one line),
and an end-to-end tiny batch (SUMO) producing Parquet, the Markdown table and plots."""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from metrics.closed_loop.batch import BatchInputError, main, markdown_table, parse_seeds, summarize_runs
from metrics.closed_loop.run import RunResult, RunSpec


def test_parse_seeds_ranges_and_lists():
    assert parse_seeds(["0..3"]) == [0, 1, 2, 3]
    assert parse_seeds(["5", "1..2", "2", "7,8"]) == [5, 1, 2, 7, 8]
    for bad in (["a"], ["3..1"], ["-1"], ["1..x"]):
        with pytest.raises(BatchInputError):
            parse_seeds(bad)


@pytest.mark.parametrize("args, needle", [
    (["--predictors", "nope"], "unknown predictor 'nope'"),
    (["--predictors", "fmnet=/no/such/run"], "does not exist"),
    (["--predictors", "fmnet"], "needs a path"),
    (["--scenarios", "no_such_scenario"], "unknown scenario"),
    (["--seeds", "4..2"], "--seeds"),
    (["--workers", "0"], "--workers: must be in 1..256, got 0"),
    (["--workers", "257"], "--workers: must be in 1..256, got 257"),
])
def test_bad_input_exits_2_with_one_line(tmp_path, capsys, args, needle):
    rc = main(["--out", str(tmp_path / "o"), *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and needle in err and "\n" not in err
    assert not (tmp_path / "o").exists()


def test_wrong_kind_of_checkpoint_exits_2(tmp_path, capsys):
    run = tmp_path / "run"
    run.mkdir()
    (run / "best.pt").write_bytes(b"not a checkpoint")
    (run / "run.json").write_text(json.dumps({"config": {"raster": "paper", "actor_type": "pedestrian"}}))
    rc = main(["--out", str(tmp_path / "o"), "--predictors", f"fmnet={run}"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("metrics.batch: --predictors:") and "\n" not in err


def test_a_predictor_name_given_twice_exits_2(tmp_path, capsys):
    rc = main(["--out", str(tmp_path / "o"), "--predictors", "cv", "ukf", " cv"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "'cv' given more than once" in err and "\n" not in err


def run_result(predictor: str, seed: int, preds: dict, lat_ms, **metrics) -> RunResult:
    base = {"predictor": predictor, "vru_collisions": 0, "other_collisions": 0, "conflicts": 0,
            "hard_brakes": 0, "min_vru_gap_m": np.inf, "completed": False,
            "travel_time_s": 10.0, "mean_speed_mps": 1.0, "sim_s": 10.0, "wall_s": 1.0}
    table = {k: np.asarray(preds.get(k, []), dtype=object if k == "actor_type" else float)
             for k in ("actor_type", "ade_m", "fde_m")}
    return RunResult(RunSpec("urban_grid", seed, predictor), base | metrics, table,
                     np.asarray(lat_ms, float) / 1e3)


def test_summary_pools_predictions_and_aggregates_runs():
    cv1 = run_result("cv", 0, {"actor_type": ["pedestrian", "pedestrian", "bicycle"],
                               "ade_m": [1.0, 2.0, 3.0], "fde_m": [2.0, 4.0, 6.0]}, [1, 2, 3],
                     vru_collisions=1, conflicts=2, hard_brakes=1, min_vru_gap_m=0.5,
                     completed=True, travel_time_s=40.0, mean_speed_mps=2.0, sim_s=10.0,
                     wall_s=2.0)
    cv2 = run_result("cv", 1, {"actor_type": ["pedestrian"], "ade_m": [4.0], "fde_m": [8.0]},
                     [4], conflicts=1, hard_brakes=2, min_vru_gap_m=1.5, mean_speed_mps=5.0,
                     sim_s=30.0, wall_s=2.0, travel_time_s=60.0)  # timed out at 60 s
    ukf = run_result("ukf", 0, {}, [], min_vru_gap_m=3.0)
    cv, uk = summarize_runs([cv1, ukf, cv2])
    assert (cv["predictor"], cv["runs"], uk["predictor"], uk["runs"]) == ("cv", 2, "ukf", 1)
    assert cv["ade_pedestrian_m"] == pytest.approx(7 / 3)  # pooled, not a mean of run means
    assert cv["fde_pedestrian_m"] == pytest.approx(14 / 3) and cv["n_pedestrian"] == 3
    assert cv["ade_bicycle_m"] == 3.0 and cv["n_bicycle"] == 1
    assert (cv["vru_collisions"], cv["conflicts"], cv["hard_brakes"]) == (1, 3, 3)
    assert cv["min_vru_gap_m"] == 0.5 and cv["completed"] == 1
    assert cv["travel_time_s"] == 50.0  # a timed-out run counts with its episode length
    assert cv["mean_speed_mps"] == pytest.approx((2.0 * 10 + 5.0 * 30) / 40)  # time-weighted
    assert cv["latency_median_ms"] == pytest.approx(2.5) and cv["rtf"] == pytest.approx(10.0)
    assert np.isnan(uk["ade_pedestrian_m"]) and uk["n_pedestrian"] == 0
    assert uk["travel_time_s"] == 10.0 and np.isnan(uk["latency_p99_ms"])
    lines = markdown_table([cv, uk]).splitlines()
    assert lines[2].startswith(
        "| cv | 2 | 2.33 | 4.67 | 3.00 | 6.00 | 1 | 3 | 0.50 | 3 | 1 | 50.0 |")
    assert lines[3].startswith("| ukf | 1 | nan | nan | nan | nan | 0 | 0 | 3.00 | 0 | 0 | 10.0 |")


def test_an_out_that_cannot_be_written_exits_2_before_any_run(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    rc = main(["--out", str(blocker / "o"), "--predictors", "cv"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == f"metrics.batch: --out {blocker / 'o'}: {blocker} is a file, not a folder"
    rc = main(["--out", str(blocker), "--predictors", "cv"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err == f"metrics.batch: --out {blocker}: {blocker} is a file, not a folder"


def test_cli_help_and_no_traceback():
    out = subprocess.run([sys.executable, "-m", "metrics.batch", "--out", "/tmp/x",
                          "--predictors", "bogus"], capture_output=True, text=True, timeout=120)
    assert out.returncode == 2 and "Traceback" not in out.stderr


@pytest.mark.sumo
@pytest.mark.slow
def test_end_to_end_tiny_batch(tmp_path):
    import pyarrow.parquet as pq

    out = tmp_path / "batch"
    rc = main(["--scenarios", "urban_grid", "--seeds", "0", "--predictors", "cv", "ukf",
               "--duration", "8", "--warmup", "5", "--workers", "2", "--out", str(out),
               "--rrd-dir", str(out / "rrd")])
    assert rc == 0
    runs = pq.read_table(out / "runs.parquet").to_pydict()
    assert runs["predictor"] == ["cv", "ukf"] and runs["predict_hz"] == [10.0, 10.0]
    assert runs["run_id"] == ["urban_grid_s000_cv", "urban_grid_s000_ukf"]
    assert runs["ticks"] == [80, 80] and runs["sim_s"] == [8.0, 8.0]
    # urban_grid seed 0 (the motion-layer world: SUMO at 0.05 s half-steps), 8 s after a 5 s
    # warm-up: the ego drives 57.6 m, meets no VRU, brakes never; both predictors give the same
    # drive (nothing to react to), the same values
    for k, want in (("vru_collisions", 0), ("other_collisions", 0), ("conflicts", 0),
                    ("hard_brakes", 0), ("conflict_ticks", 0), ("vru_encounters", 0),
                    ("predict_calls", 21), ("n_scored_all", 0), ("n_scored_pedestrian", 0),
                    ("completed", False), ("timed_out", 1), ("status", "ok"), ("error", "")):
        assert runs[k] == [want, want], k
    for k, want in (("min_vru_gap_m", 13.471787141247269), ("max_decel_mps2", 0.0),
                    ("progress", 0.09958245059220269), ("pdm_score", 0.6248260210800844),
                    ("distance_m", 57.55533459377261), ("mean_speed_mps", 7.194416824221577),
                    ("travel_time_s", 8.0)):
        assert runs[k] == pytest.approx([want, want], rel=1e-9), k
    for i in range(2):
        assert runs["distance_m"][i] == pytest.approx(runs["mean_speed_mps"][i] * runs["sim_s"][i])
        assert runs["wall_s"][i] > 0 and runs["rtf"][i] == pytest.approx(8.0 / runs["wall_s"][i])
        lat_s = np.array(runs["latencies_s"][i])  # one per predict call, each timed by the predictor
        assert len(lat_s) == 21 and (lat_s > 0).all() and lat_s.max() < 1.0
        assert runs["latency_median_ms"][i] == pytest.approx(np.median(lat_s) * 1e3)
        assert runs["latency_p99_ms"][i] == pytest.approx(np.quantile(lat_s, 0.99) * 1e3)
        assert math.isnan(runs["oracle_fill_frac"][i]) and math.isnan(runs["ade_pedestrian_m"][i])
    preds = pq.read_table(out / "predictions.parquet")
    assert preds.num_rows == 0  # no 6 s future complete within 8 s for these VRUs
    assert preds.column_names == ["run_id", "predictor", "frame", "actor_id", "actor_type",
                                  "ade_m", "fde_m"]
    md = (out / "summary.md").read_text()
    for i, name in enumerate(runs["predictor"]):
        row = next(ln for ln in md.splitlines() if ln.startswith(f"| {name} |"))
        cells = [c.strip() for c in row.strip("|").split("|")]
        assert cells[1] == "1" and cells[2] == f"{runs['ade_pedestrian_m'][i]:.2f}"
        assert cells[6] == str(runs["vru_collisions"][i])
        assert cells[9] == str(runs["hard_brakes"][i])
    assert sorted(p.name for p in (out / "rrd").glob("*.rrd")) == [
        "urban_grid_s000_cv.rrd", "urban_grid_s000_ukf.rrd"]
    from sim.rerun import read_recording

    entities = {k.lstrip("/") for k in read_recording(out / "rrd" / "urban_grid_s000_cv.rrd")}
    for e in ("world/actors/gt", "world/actors/tracked", "world/predictions/cv"):
        assert any(k.startswith(e) for k in entities), e
    assert any(k.startswith("rasters/") for k in entities)  # VRUs near the ego as images
    import cv2

    # figsize (in) x 120 dpi; a plot with bars and text is not one flat colour
    for png, hw in (("ade_by_type.png", (420, 720)), ("safety.png", (360, 1080)),
                    ("latency.png", (360, 600))):
        img = cv2.imread(str(out / png))
        assert img is not None and img.shape == (*hw, 3) and img.std() > 10, png


TINY = dict(duration_s=3.0, warmup_s=2.0)


@pytest.mark.sumo
@pytest.mark.slow
def test_a_crash_is_recorded_the_rest_finish_and_a_rerun_skips_finished_runs(tmp_path):
    import pyarrow.parquet as pq

    from metrics.closed_loop.batch import write_results
    from metrics.closed_loop.batch_exec import execute, failure_path, load_failure, load_result

    good = RunSpec("zebra", 0, "cv", **TINY)
    bad = RunSpec("no_such_scenario", 0, "cv", **TINY)  # raises inside its run
    summary = execute([bad, good], tmp_path, workers=2, progress=False)
    assert (summary.ran, summary.failed, summary.skipped) == (1, 1, 0)
    assert "unknown scenario 'no_such_scenario'" in load_failure(tmp_path, bad)
    first = load_result(tmp_path, good)
    assert first is not None and first.metrics["ticks"] == 30 and load_result(tmp_path, bad) is None
    mtime = (tmp_path / "runs" / f"{good.run_id}.json").stat().st_mtime_ns
    again = execute([bad, good], tmp_path, workers=2, progress=False)
    assert (again.ran, again.failed, again.skipped) == (0, 1, 1)  # failures are retried
    assert (tmp_path / "runs" / f"{good.run_id}.json").stat().st_mtime_ns == mtime
    assert "1 failed, 1 skipped" in again.line()
    longer = RunSpec("zebra", 0, "cv", duration_s=4.0, warmup_s=2.0)  # another spec: not skipped
    assert load_result(tmp_path, longer) is None
    write_results([first], tmp_path / "w", failures=[(bad, load_failure(tmp_path, bad))],
                  counts=again.line())
    rows = pq.read_table(tmp_path / "w" / "runs.parquet").to_pydict()
    assert rows["status"] == ["ok", "failed"] and rows["run_id"][1] == bad.run_id
    assert "unknown scenario" in rows["error"][1] and rows["ticks"] == [30, None]
    md = (tmp_path / "w" / "summary.md").read_text()
    assert again.line() in md and "runs without a VRU encounter: " in md
    assert failure_path(tmp_path, good).exists() is False


@pytest.mark.sumo
@pytest.mark.slow
def test_a_run_past_the_time_limit_is_killed_and_recorded(tmp_path):
    from metrics.closed_loop.batch_exec import execute, load_failure

    spec = RunSpec("zebra", 1, "cv", duration_s=60.0, warmup_s=2.0)
    summary = execute([spec], tmp_path, run_timeout_s=1.0, progress=False)
    assert (summary.ran, summary.failed) == (0, 1)
    assert load_failure(tmp_path, spec).startswith("TimeoutError: run exceeded the per-run limit")
