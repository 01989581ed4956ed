"""metrics.evaluate end to end on a tiny generated dataset, and its tables and errors.parquet on
known errors."""

import dataclasses
import json
import subprocess
import sys

import cv2
import numpy as np
import pyarrow.parquet as pq
import pytest

from metrics.evaluate import EvalConfig, write_outputs
from tests.eval_results import constant_errors as _res


def summarize_errors(res, **kw):
    return res.summary_rows(**kw)


def test_summary_hand_computed():
    rows = summarize_errors(_res({"a": [1.0, 3.0], "b": [0.5, 0.5]}))
    by = {r["predictor"]: r for r in rows}
    assert by["a"]["ade"] == pytest.approx(2.0) and by["a"]["fde6"] == pytest.approx(2.0)
    assert by["b"]["de1"] == pytest.approx(0.5) and by["b"]["n"] == 2
    assert by["a"]["ade_lo"] <= 2.0 <= by["a"]["ade_hi"]


def test_incomplete_ground_truth_is_not_counted():
    res = _res({"a": [1.0, 100.0]})
    res.valid[1, 30:] = False
    (row,) = summarize_errors(res)
    assert row["n"] == 1 and row["ade"] == pytest.approx(1.0)


def test_bootstrap_clusters_are_actors_of_a_shard():
    """Two actors seen 5 times each: the interval resamples the two actors, so it spans both
    actors' errors; the same id in another shard is another actor."""
    res = _res({"a": [1.0] * 5 + [3.0] * 5}, shard=["s1"] * 5 + ["s2"] * 5, actor_id=["p0"] * 10)
    (row,) = summarize_errors(res, seed=0)
    assert (row["ade_lo"], row["ade_hi"]) == pytest.approx((1.0, 3.0))
    res = dataclasses.replace(res, shard=np.array(["s1"] * 10, object))  # one actor: no spread
    (row,) = summarize_errors(res, seed=0)
    assert row["ade_lo"] == row["ade_hi"] == pytest.approx(2.0)


def test_outputs_parquet_columns_are_the_table_metrics(tmp_path):
    res = _res({"a": [1.0, 2.0, 4.0]}, frame=[10] * 3, actor_id=["p0", "p1", "p2"],
               latency_s={"a": (0.001,)})
    res.err_m[0, 9], res.err_m[1, 49], res.err_m[1, 59] = 5.0, 6.0, 8.0
    res.valid[2, 40:] = False
    res.err_m[2, 40:] = 0.0
    write_outputs(res, tmp_path, EvalConfig(tmp_path), ["--x"])
    t = pq.read_table(tmp_path / "errors.parquet").to_pydict()
    np.testing.assert_allclose(t["ade"][:2], [(59 + 5) / 60, (58 * 2 + 6 + 8) / 60], rtol=1e-6)
    assert (t["de_1s"][0], t["de_5s"][1], t["fde_6s"][1]) == (5.0, 6.0, 8.0)
    assert t["complete"] == [True, True, False] and np.isnan(t["ade"][2])
    assert np.isnan(t["fde_6s"][2]) and t["de_1s"][2] == 4.0 and np.isnan(t["err_per_step"][2][40])
    md = (tmp_path / "results.md").read_text()
    assert "| pedestrian | a | 2 | 1.617 [" in md  # (64 + 130) / 60 / 2: the incomplete one is out
    assert json.loads((tmp_path / "eval.json").read_text())["summary"][0]["n"] == 2


@pytest.mark.sumo
@pytest.mark.slow
def test_cli_end_to_end(tiny_dataset, tmp_path):
    out = tmp_path / "eval"
    r = subprocess.run([sys.executable, "-m", "metrics.evaluate", "--data", str(tiny_dataset),
                        "--test-seeds", "1", "--predictors", "cv", "ukf", "oracle", "--out",
                        str(out), "--no-progress", "--stride", "20"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    md = (out / "results.md").read_text()
    assert "| pedestrian | cv |" in md and "| bicycle | oracle |" in md
    table = pq.read_table(out / "errors.parquet").to_pydict()
    assert set(table["shard"]) == {"urban_grid_s001"}  # only the test seed
    oracle = np.array(table["ade"])[np.array(table["predictor"]) == "oracle"]
    assert np.allclose(oracle, 0.0)
    cv = np.array(table["ade"])[np.array(table["predictor"]) == "cv"]
    assert cv.mean() > 0.1
    ped_cv = (np.array(table["predictor"]) == "cv") & (np.array(table["actor_type"]) == "pedestrian")
    ade = np.array(table["ade"], dtype=float)[ped_cv]
    line = next(ln for ln in md.splitlines() if ln.startswith("| pedestrian | cv |"))
    n, mean = line.split(" | ")[2:4]
    assert int(n) == np.isfinite(ade).sum() > 0  # the table is the parquet's rows
    assert float(mean.split()[0]) == pytest.approx(np.nanmean(ade), abs=1e-3)
    png = cv2.imread(str(out / "error_vs_horizon.png"))
    assert png.shape == (440, 1210, 3) and png.std() > 0  # two panels (5.5 x 4 in at 110 dpi)
    doc = json.loads((out / "eval.json").read_text())
    assert doc["shards"] == ["urban_grid_s001"] and doc["config"]["stride"] == 20
    assert {(r["actor_type"], r["predictor"]) for r in doc["summary"]} == {
        (t, p) for t in ("pedestrian", "bicycle") for p in ("cv", "ukf", "oracle")}


def test_cli_bad_predictor(tmp_path):
    """Specs are checked before the data is read: no dataset needed."""
    r = subprocess.run([sys.executable, "-m", "metrics.evaluate", "--data", str(tmp_path / "d"),
                        "--split", "all", "--predictors", "nope", "--out", str(tmp_path / "e")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "nope" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()


def test_eval_result_checks_its_columns_and_takes_rows():
    res = _res({"a": [1.0, 2.0], "b": [3.0, 4.0]})
    with pytest.raises(ValueError, match="predictor has 3 rows, err_m 4"):
        dataclasses.replace(res, predictor=np.array(["a"] * 3, dtype=object))
    with pytest.raises(ValueError, match="valid"):
        dataclasses.replace(res, valid=np.ones((4, 59), bool))
    sub = res.take([3, 0])
    assert list(sub.predictor) == ["b", "a"] and sub.err_m[:, 0].tolist() == [4.0, 1.0]
    assert res.take(np.array([False, True, False, True])).err_m[:, 5].tolist() == [2.0, 4.0]
    assert list(res.sample_keys[:2]) == ["s/0/a0", "s/0/a1"] and res.actor_keys[3] == "s/a3"
    assert not res.is_multimodal and res.modal is None
    with pytest.raises(ValueError, match="no modal scores"):
        res.modal_rows()
