"""metrics.compare_offline: paired differences from errors.parquet files written by
metrics.evaluate's own writer, their pairing by sample, the actor clusters, the verdicts and the
command's bad-input handling."""

import json
import subprocess
import sys

import numpy as np
import pytest

from metrics.compare_offline import CompareError, load_errors, paired_rows, verdicts
from metrics.evaluate import EvalConfig, write_outputs
from tests.eval_results import constant_errors


def _errors(tmp_path, by_pred, name="e", **columns):
    """errors.parquet of pedestrians with constant per-step errors {predictor: (k,) m}, written
    by metrics.evaluate's writer; the k samples of every predictor are the same samples."""
    out = tmp_path / name
    k = len(next(iter(by_pred.values())))
    columns.setdefault("actor_id", [f"a{i}" for i in range(k)] * len(by_pred))
    columns.setdefault("frame", list(range(k)) * len(by_pred))
    write_outputs(constant_errors(by_pred, **columns), out, EvalConfig(out), ["--x"])
    return out / "errors.parquet"


def test_a_subject_better_by_a_constant_is_lower_at_every_metric(tmp_path):
    ref = np.linspace(0.5, 2.0, 12)
    f = _errors(tmp_path, {"fmnet": ref - 0.1, "cv": ref})
    rows = paired_rows(load_errors([f]), "fmnet", ["cv"])
    assert [r.metric for r in rows] == ["ade", "de_1s", "de_5s", "fde_6s"]
    for r in rows:
        assert (r.n, r.actors) == (12, 12)
        assert r.diff == pytest.approx(-0.1, abs=1e-5) and r.lo == pytest.approx(-0.1, abs=1e-5)
        assert r.hi == pytest.approx(-0.1, abs=1e-5) and r.reading == "fmnet lower"
        assert r.subject_mean == pytest.approx(ref.mean() - 0.1, abs=1e-5)
    (v,) = verdicts(rows, "fmnet")
    assert v.startswith("pedestrian: fmnet vs cv: better at every metric")


def test_samples_pair_by_key_not_by_row_order(tmp_path):
    """cv's rows are written in reverse sample order: pairing by row would give a spread of
    differences around 0; pairing by (shard, frame, actor) gives exactly +0.3."""
    ref = np.arange(1.0, 9.0)
    ids = [f"a{i}" for i in range(8)]
    f = _errors(tmp_path, {"fmnet": ref + 0.3, "cv": ref[::-1]},
                actor_id=ids + ids[::-1], frame=list(range(8)) + list(range(8))[::-1])
    rows = paired_rows(load_errors([f]), "fmnet", ["cv"])
    assert all(r.diff == pytest.approx(0.3, abs=1e-5) and r.reading == "fmnet higher" for r in rows)
    assert verdicts(rows, "fmnet")[0].endswith(
        "worse at ADE 6 s, DE@1s, DE@5s, FDE@6s (95 % intervals over 8 paired samples of 8 actors).")


def test_intervals_resample_actors_and_mixed_signs_are_not_resolved(tmp_path):
    """Two actors seen 6 times each, one better, one worse by the same amount: the mean is 0 and
    the interval over the two actors spans both signs."""
    f = _errors(tmp_path, {"fmnet": [1.0] * 6 + [3.0] * 6, "cv": [2.0] * 12},
                actor_id=(["p0"] * 6 + ["p1"] * 6) * 2)
    (row, *_), = [paired_rows(load_errors([f]), "fmnet", ["cv"])]
    assert (row.n, row.actors) == (12, 2) and row.diff == pytest.approx(0.0, abs=1e-5)
    assert row.lo == pytest.approx(-1.0, abs=1e-5) and row.hi == pytest.approx(1.0, abs=1e-5)
    assert row.reading == "no difference at 95 %"
    assert "not resolved at ADE 6 s" in verdicts(paired_rows(load_errors([f]), "fmnet", ["cv"]),
                                                  "fmnet")[0]


def test_two_files_concatenate_and_shared_shards_are_refused(tmp_path):
    a = _errors(tmp_path, {"fmnet": [1.0, 1.0], "cv": [2.0, 2.0]}, name="a", shard=["s1"] * 4)
    b = _errors(tmp_path, {"fmnet": [1.0, 1.0], "cv": [3.0, 3.0]}, name="b", shard=["s2"] * 4)
    (row, *_) = paired_rows(load_errors([a, b]), "fmnet", ["cv"])
    assert row.n == 4 and row.diff == pytest.approx(-1.5, abs=1e-5)
    with pytest.raises(CompareError, match=r"shard 's1' is also in"):
        load_errors([a, a])


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "metrics.compare_offline", *args], cwd=cwd,
                          capture_output=True, text=True)


def test_the_command_writes_its_page_and_json(tmp_path):
    f = _errors(tmp_path, {"fmnet": [1.0, 1.2, 0.8], "cv": [2.0, 2.5, 1.5], "ukf": [1.0, 1.2, 0.8]})
    r = _cli("--errors", str(f), "--against", "cv", "ukf", "--out", "page.md", "--json",
             "rows.json", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    page = (tmp_path / "page.md").read_text()
    assert "| pedestrian | cv | ADE 6 s | 3 | 3 | 1.000 | 2.000 | -1.000 [" in page
    assert "- pedestrian: fmnet vs ukf: not resolved at ADE 6 s, DE@1s, DE@5s, FDE@6s" in page
    rows = json.loads((tmp_path / "rows.json").read_text())["rows"]
    assert len(rows) == 8 and rows[0]["reference"] == "cv" and rows[0]["n"] == 3


@pytest.mark.parametrize("args, message", [
    (["--errors", "nope.parquet"], "--errors nope.parquet: no such file"),
    (["--errors", "bad.parquet"], "--errors bad.parquet: not a readable parquet file"),
    (["--errors", "E", "--subject", "mtp"], "predictor 'mtp' is not in the errors"),
    (["--errors", "E", "--against", "fmnet"], "the subject cannot be its own reference"),
])
def test_bad_input_is_one_line_exit_2_and_nothing_written(tmp_path, args, message):
    f = _errors(tmp_path, {"fmnet": [1.0], "cv": [2.0]})
    (tmp_path / "bad.parquet").write_text("not parquet")
    args = [str(f) if a == "E" else a for a in args]
    r = _cli(*args, "--out", "page.md", cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.count("\n") == 1
    assert r.stderr.startswith("metrics.compare_offline: ") and message in r.stderr
    assert not (tmp_path / "page.md").exists()
