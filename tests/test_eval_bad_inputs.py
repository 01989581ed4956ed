"""Bad input to metrics.evaluate, metrics.replay and the predictor specs (issue 25): each is one
clear line naming the option, the file or the predictor, a non-zero exit and no traceback."""

from __future__ import annotations

import contextlib
import io
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from predictor.predictors import PredictorSpecError, make_predictors

FAST = settings(max_examples=40, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture])
ROOT = Path(__file__).resolve().parent.parent

BOOM = '''
import numpy as np


class Boom:
    name = "boom"

    def predict(self, context, actor_ids):
        raise RuntimeError("boom in predict")


def make(arg):
    return Boom()
'''


def _main(main, argv) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        code = main(argv)
    return code, err.getvalue()


def _one_line(code: int, stderr: str, *needles: str) -> None:
    assert code == 2, stderr
    assert len(stderr.strip().splitlines()) == 1 and "Traceback" not in stderr, stderr
    for needle in needles:
        assert needle in stderr, stderr


@FAST
@given(n=st.integers(max_value=0))
def test_evaluate_max_samples_must_be_at_least_one(tmp_path, n):
    from metrics.evaluate import main

    code, err = _main(main, ["--data", str(tmp_path / "d"), "--predictors", "cv",
                             f"--max-samples={n}", "--out", str(tmp_path / "o")])
    _one_line(code, err, "--max-samples must be >= 1", f"got {n}")
    assert not (tmp_path / "o").exists()


@FAST
@given(radius=st.sampled_from(["nan", "inf", "-inf", "NaN"]))
def test_replay_radius_must_be_finite(tmp_path, radius):
    from metrics.replay import main

    code, err = _main(main, ["--data", str(tmp_path), "--shard", "x", "--rrd",
                             str(tmp_path / "r.rrd"), f"--radius={radius}"])
    _one_line(code, err, "--radius must be a finite number of metres", f"got {float(radius)}")
    assert not (tmp_path / "r.rrd").exists()


def test_replay_radius_bounds_keep_their_meaning(tmp_path):
    from metrics.replay import ReplayConfig

    for r in (-1.0, 0.0, 50.0, 1e6):  # <= 0: every VRU; any finite radius is a radius
        assert ReplayConfig(tmp_path, "x", tmp_path / "r.rrd", radius_m=r).radius_m == r
    assert not math.isfinite(float("nan"))


@pytest.mark.parametrize("content", [b"{not json", b"\xff\xfe\x00binary", b"[1, 2]"])
def test_fmnet_run_json_that_is_not_json_names_the_file(tmp_path, content):
    run = tmp_path / "run"
    run.mkdir()
    (run / "best.pt").write_bytes(b"\0")
    (run / "run.json").write_bytes(content)
    with pytest.raises(PredictorSpecError) as e:
        make_predictors([f"fmnet={run}"])
    msg = str(e.value)
    assert str(run / "run.json") in msg and "\n" not in msg, msg
    assert "JSONDecodeError" not in msg and "UnicodeDecodeError" not in msg, msg
    from metrics.evaluate import main

    code, err = _main(main, ["--data", str(tmp_path / "d"), "--predictors", f"fmnet={run}",
                             "--out", str(tmp_path / "o")])
    _one_line(code, err, str(run / "run.json"))


@pytest.mark.sumo
def test_an_external_predictor_that_raises_is_named_by_its_label(tiny_dataset, tmp_path):
    from sim.dataset import list_shards

    (tmp_path / "boom_pred.py").write_text(BOOM)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp_path), str(ROOT)])}
    shard = list_shards(tiny_dataset)[0].name
    runs = {
        "evaluate": ["metrics.evaluate", "--data", str(tiny_dataset), "--split", "all",
                     "--stride", "40", "--max-samples", "5", "--out", str(tmp_path / "e")],
        "replay": ["metrics.replay", "--data", str(tiny_dataset), "--shard", shard,
                   "--frames", "20", "--radius", "0", "--rrd", str(tmp_path / "r.rrd")],
    }
    for tool, argv in runs.items():
        r = subprocess.run([sys.executable, "-m", *argv, "--no-progress", "--predictors", "cv",
                            "mine@boom_pred:make"], capture_output=True, text=True, timeout=300,
                           env=env, cwd=tmp_path)
        _one_line(r.returncode, r.stderr, "predictor 'mine' failed in predict",
                  "RuntimeError: boom in predict")
    assert not (tmp_path / "r.rrd").exists() and not (tmp_path / "e" / "results.md").exists()
