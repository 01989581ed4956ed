"""Predictors from outside the project: `--predictors MODULE:FACTORY[=ARG]` loads a user's own
Predictor through `predictor.predictors` (the one entry point of evaluate / batch / replay), with
one-line errors; the example of docs/predictors.md (examples/stop_or_go.py) runs through
`metrics.evaluate` on a real generated dataset."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from predictor.predictors import PredictorSpecError, make_predictor, make_predictors, spec_label
from sim.types import HORIZON, Predictor, predict_modes

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A module `my_preds` outside the project, importable like any user code."""
    (tmp_path / "my_preds.py").write_text(textwrap.dedent('''
        import numpy as np

        class Still:
            name = "still"
            def __init__(self, arg):
                self.arg = arg
            def predict(self, context, actor_ids):
                cols = context.tracks.index_of(actor_ids)
                return np.repeat(context.tracks.xy_m[-1, cols][:, None], 60, axis=1)

        def make(arg):
            return Still(arg)

        def make_nothing(arg):
            return 42

        not_a_function = 3
        '''))
    (tmp_path / "broken_preds.py").write_text("import numpy as np\nraise RuntimeError('boom')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    return tmp_path


def test_external_factory_gets_its_arg_and_the_spec_name_is_the_label(user_module):
    p = make_predictor("my_preds:make=any text, not a path")
    assert isinstance(p, Predictor) and p.arg == "any text, not a path"
    assert make_predictor("my_preds:make").arg is None
    assert list(make_predictors(["cv", "my_preds:make=1"])) == ["cv", "my_preds:make"]
    assert spec_label("my_preds:make=1") == "my_preds:make"


@pytest.mark.parametrize("spec, msg", [
    ("no_such_module_xyz:make", r"module 'no_such_module_xyz' does not import "
                                r"\(ModuleNotFoundError: No module named 'no_such_module_xyz'\)"),
    ("broken_preds:make", r"module 'broken_preds' does not import \(RuntimeError: boom\)"),
    ("my_preds:missing", r"my_preds.missing is missing"),
    ("my_preds:not_a_function", r"my_preds.not_a_function is a int, not callable"),
    ("my_preds:make_nothing", r"make_nothing\(None\) returned a int, not a Predictor"),
    (":make", r"expected MODULE:FACTORY"),
])
def test_external_errors_are_one_line(user_module, spec, msg):
    with pytest.raises(PredictorSpecError, match=msg) as e:
        make_predictors([spec])
    assert "\n" not in str(e.value)


def test_cli_error_for_an_external_spec_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "metrics.evaluate", "--data", str(tmp_path),
                        "--split", "all", "--predictors", "cv", "no_such_module_xyz:make",
                        "--out", str(tmp_path / "e")], capture_output=True, text=True,
                       timeout=120, cwd=ROOT)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [
        "metrics.evaluate: --predictors: predictor 'no_such_module_xyz:make': module "
        "'no_such_module_xyz' does not import (ModuleNotFoundError: No module named "
        "'no_such_module_xyz')"]
    assert not (tmp_path / "e").exists()


def test_example_predictor_is_multimodal_with_a_spread():
    from tests.test_predictors import LIVE, context

    p = make_predictor("examples.stop_or_go:make=0.3")
    assert isinstance(p, Predictor)
    ctx = context()
    mm = predict_modes(p, ctx, LIVE)
    assert mm.xy_m.shape == (2, 2, HORIZON, 2) and mm.spread_kind == "laplace"
    np.testing.assert_allclose(mm.prob, [[0.7, 0.3]] * 2)
    np.testing.assert_array_equal(p.predict(ctx, LIVE), mm.xy_m[:, 0])
    # the stop mode stands still after STOP_TIME_S: its last two points coincide
    np.testing.assert_allclose(mm.xy_m[:, 1, -1], mm.xy_m[:, 1, -2])
    with pytest.raises(PredictorSpecError, match="ARG must be a probability"):
        make_predictors(["examples.stop_or_go:make=1.5"])


@pytest.mark.sumo
def test_example_runs_through_metrics_evaluate(tiny_dataset, tmp_path):
    from metrics.evaluate import EvalConfig, evaluate, write_outputs

    cfg = EvalConfig(tiny_dataset, split="all", stride=40, max_samples=60)
    uni = evaluate(cfg, make_predictors(["cv"]), progress=False)
    assert not uni.is_multimodal
    res = evaluate(cfg, make_predictors(["cv", "examples.stop_or_go:make=0.3"]), progress=False)
    assert res.is_multimodal
    md = write_outputs(res, tmp_path, cfg, ["--predictors", "cv", "examples.stop_or_go:make=0.3"])
    assert "### Multimodal scores" in md and "| examples.stop_or_go:make |" in md
    rows = {(r["actor_type"], r["predictor"]): r
            for r in json.loads((tmp_path / "eval.json").read_text())["multimodal"]}
    ex, cv = rows[("pedestrian", "examples.stop_or_go:make")], rows[("pedestrian", "cv")]
    assert ex["modes"] == 2 and cv["modes"] == 1
    # the most likely mode of the example is constant velocity: the paper's column is cv's
    assert ex["ade"] == pytest.approx(cv["ade"]) and cv["min_ade"] == pytest.approx(cv["ade"])
    assert ex["min_ade"] <= ex["ade"] and ex["min_fde"] <= cv["min_fde"]
    assert np.isfinite(ex["nll"]) and cv["nll"] is None  # no spread: no NLL (null in JSON)
    import pyarrow.parquet as pq

    t = pq.read_table(tmp_path / "errors.parquet").to_pydict()
    assert {"min_ade", "miss", "nll", "closest_mode", "num_modes"} <= set(t)
