"""`python -m metrics.batch`: seed parsing, bad input rejected before any run (exit 2, one line),
and an end-to-end tiny batch (SUMO) producing Parquet, the Markdown table and plots."""

import json
import subprocess
import sys

import pytest

from metrics.batch import BatchInputError, main, parse_seeds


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
    assert runs["predictor"] == ["cv", "ukf"]
    for k in ("vru_collisions", "conflicts", "min_vru_gap_m", "hard_brakes", "latency_p99_ms",
              "rtf", "ade_pedestrian_m", "travel_time_s"):
        assert k in runs
    assert all(r > 0 for r in runs["rtf"]) and all(t == 80 for t in runs["ticks"])
    preds = pq.read_table(out / "predictions.parquet")
    assert set(preds.column_names) >= {"run_id", "actor_type", "ade_m", "fde_m"}
    md = (out / "summary.md").read_text()
    assert "| cv |" in md and "| ukf |" in md
    assert sorted(p.name for p in (out / "rrd").glob("*.rrd")) == [
        "urban_grid_s000_cv.rrd", "urban_grid_s000_ukf.rrd"]
    from sim.rerun_log import read_recording

    entities = {k.lstrip("/") for k in read_recording(out / "rrd" / "urban_grid_s000_cv.rrd")}
    for e in ("world/actors/gt", "world/actors/tracked", "world/predictions/cv"):
        assert any(k.startswith(e) for k in entities), e
    assert any(k.startswith("rasters/") for k in entities)  # VRUs near the ego as images
    for png in ("ade_by_type.png", "safety.png", "latency.png"):
        assert (out / png).stat().st_size > 1000
