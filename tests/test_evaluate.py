"""metrics.evaluate end to end on a tiny generated dataset, and its tables and errors.parquet on
known errors."""

import json
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest

from metrics.evaluate import EvalConfig, summarize_errors, write_outputs


def _res(errors_by_pred: dict, valid=None):
    preds, err = [], []
    for name, e in errors_by_pred.items():
        preds += [name] * len(e)
        err.append(np.repeat(np.asarray(e, dtype=float)[:, None], 60, axis=1))
    err = np.concatenate(err)
    valid = np.ones_like(err, dtype=bool) if valid is None else valid
    n = len(preds)
    return {"err": err, "valid": valid, "actor_type": ["pedestrian"] * n, "predictor": preds,
            "scenario": ["s"] * n}


def test_summary_hand_computed():
    rows = summarize_errors(_res({"a": [1.0, 3.0], "b": [0.5, 0.5]}))
    by = {r["predictor"]: r for r in rows}
    assert by["a"]["ade"] == pytest.approx(2.0) and by["a"]["fde6"] == pytest.approx(2.0)
    assert by["b"]["de1"] == pytest.approx(0.5) and by["b"]["n"] == 2
    assert by["a"]["ade_lo"] <= 2.0 <= by["a"]["ade_hi"]


def test_incomplete_ground_truth_is_not_counted():
    res = _res({"a": [1.0, 100.0]})
    res["valid"][1, 30:] = False
    (row,) = summarize_errors(res)
    assert row["n"] == 1 and row["ade"] == pytest.approx(1.0)


def test_bootstrap_clusters_are_actors_of_a_shard():
    """Two actors seen 5 times each: the interval resamples the two actors, so it spans both
    actors' errors; the same id in another shard is another actor."""
    res = _res({"a": [1.0] * 5 + [3.0] * 5})
    res["shard"], res["actor_id"] = ["s1"] * 5 + ["s2"] * 5, ["p0"] * 10
    (row,) = summarize_errors(res, seed=0)
    assert (row["ade_lo"], row["ade_hi"]) == pytest.approx((1.0, 3.0))
    res["shard"] = ["s1"] * 10  # one actor: no spread at all
    (row,) = summarize_errors(res, seed=0)
    assert row["ade_lo"] == row["ade_hi"] == pytest.approx(2.0)


def test_outputs_parquet_columns_are_the_table_metrics(tmp_path):
    res = _res({"a": [1.0, 2.0, 4.0]})
    res["err"][0, 9], res["err"][1, 49], res["err"][1, 59] = 5.0, 6.0, 8.0
    res["valid"][2, 40:] = False
    res["err"][2, 40:] = 0.0
    n = len(res["predictor"])
    res |= {"shard": ["s"] * n, "frame": [10] * n, "actor_id": ["p0", "p1", "p2"],
            "latency_s": {"a": [0.001]}, "shards": ["s"]}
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
    assert (out / "error_vs_horizon.png").stat().st_size > 1000
    assert json.loads((out / "eval.json").read_text())["shards"] == ["urban_grid_s001"]


@pytest.mark.sumo
def test_cli_bad_predictor(tiny_dataset, tmp_path):
    r = subprocess.run([sys.executable, "-m", "metrics.evaluate", "--data", str(tiny_dataset),
                        "--split", "all", "--predictors", "nope", "--out", str(tmp_path / "e")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "nope" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "e").exists()
