"""`fmnet=FOLDER` of runs: one model per actor type, each actor routed to its type's model.

The runs are tiny real checkpoints (randomly initialised FMNets, 32 px rasters, different seeds so
their outputs differ) written in code; the context is tests.test_predictors' (a pedestrian, a
cyclist, a car)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from predictor.by_type import ByTypePredictor
from predictor.data import STATE_DIM
from predictor.fmnet_predictor import RasterNetPredictor, find_runs
from predictor.models import build_model, save_checkpoint
from predictor.raster import get_preset, num_channels, scaled
from predictor.predictors import PredictorSpecError, make_predictor, make_predictors
from sim.types import HORIZON, predict_modes
from tests.test_predictors import context

SIZE = 32


def write_run(run_dir, actor_type: str, *, seed: int, modes: int = 1, spread: str = "none"):
    """A predictor.train-shaped run directory: best.pt of a seeded random FMNet + run.json."""
    torch.manual_seed(seed)
    rc = scaled(get_preset("paper"), SIZE)
    model = build_model("fmnet", fusion="spatial", in_channels=num_channels(rc),
                        state_dim=STATE_DIM, input_size=SIZE, modes=modes, spread=spread)
    run_dir.mkdir(parents=True)
    save_checkpoint(run_dir / "best.pt", model)
    (run_dir / "run.json").write_text(json.dumps({"config": {
        "raster": "paper", "raster_size": SIZE, "actor_type": actor_type}}))
    return run_dir


@pytest.fixture(autouse=True)
def _one_thread(one_torch_thread):
    yield


@pytest.fixture
def folder(tmp_path):
    """models-like folder: pedestrian, bicycle and vehicle runs plus a non-run subfolder."""
    root = tmp_path / "models"
    write_run(root / "fmnet_pedestrian", "pedestrian", seed=1)
    write_run(root / "fmnet_bicycle", "bicycle", seed=2)
    write_run(root / "fmnet_vehicle", "vehicle", seed=3)
    (root / "social_lstm").mkdir()
    (root / "social_lstm" / "config.json").write_text("{}")  # no run.json: skipped
    return root


def test_each_actor_gets_its_own_types_model_in_request_order(folder):
    routed = make_predictor(f"fmnet={folder}")
    assert isinstance(routed, ByTypePredictor) and routed.name == "fmnet"
    assert set(routed.actor_types) == {"pedestrian", "bicycle", "vehicle"}
    assert routed.predict_hz == 2.0 and (routed.modes, routed.spread_kind) == (1, "")
    ctx = context()
    own = {t: make_predictor(f"fmnet={folder / f'fmnet_{t}'}") for t in routed.actor_types}
    ids = ["bike_b", "car_c", "ped_a"]
    out = routed.predict(ctx, ids)
    assert out.shape == (3, HORIZON, 2) and out.dtype == np.float64
    np.testing.assert_array_equal(out[0], own["bicycle"].predict(ctx, ["bike_b"])[0])
    np.testing.assert_array_equal(out[1], own["vehicle"].predict(ctx, ["car_c"])[0])
    np.testing.assert_array_equal(out[2], own["pedestrian"].predict(ctx, ["ped_a"])[0])
    # the models differ, so a wrong route would show: the pedestrian model on the cyclist
    assert np.abs(own["pedestrian"].predict(ctx, ["bike_b"])[0] - out[0]).max() > 1e-3
    assert routed.last_latency_s > 0
    mm = predict_modes(routed, ctx, ids)
    assert mm.num_modes == 1
    np.testing.assert_array_equal(mm.most_likely_xy_m, out)
    assert routed.predict(ctx, []).shape == (0, HORIZON, 2)
    assert predict_modes(routed, ctx, []).num == 0


def test_multimodal_per_type_models_route_modes_and_spreads(tmp_path):
    root = tmp_path / "models"
    ped = write_run(root / "p", "pedestrian", seed=1, modes=3, spread="laplace")
    bike = write_run(root / "b", "bicycle", seed=2, modes=3, spread="laplace")
    routed = make_predictor(f"fmnet={root}")
    ctx = context()
    mm = predict_modes(routed, ctx, ["ped_a", "bike_b"])  # validated by the adapter
    assert (mm.num_modes, mm.spread_kind) == (3, "laplace")
    for row, (run, aid) in enumerate(((ped, "ped_a"), (bike, "bike_b"))):
        ref = make_predictor(f"fmnet={run}").predict_modes(ctx, [aid])
        np.testing.assert_array_equal(mm.xy_m[row], ref.xy_m[0])
        np.testing.assert_array_equal(mm.prob[row], ref.prob[0])
        np.testing.assert_array_equal(mm.spread_m[row], ref.spread_m[0])


def test_a_single_run_keeps_meaning_one_model_for_every_actor(folder):
    p = make_predictor(f"fmnet={folder / 'fmnet_pedestrian'}")
    assert isinstance(p, RasterNetPredictor)
    assert p.predict(context(), ["ped_a", "bike_b", "car_c"]).shape == (3, HORIZON, 2)


def test_actor_type_without_a_model_is_a_one_line_error(tmp_path):
    root = tmp_path / "models"
    write_run(root / "fmnet_pedestrian", "pedestrian", seed=1)
    write_run(root / "fmnet_bicycle", "bicycle", seed=2)
    routed = make_predictor(f"fmnet={root}")
    want = (r"^no model for actor type 'vehicle' \(actor 'car_c'\); "
            r"models: bicycle=.*fmnet_bicycle, pedestrian=.*fmnet_pedestrian$")
    with pytest.raises(ValueError, match=want) as e:
        routed.predict(context(), ["ped_a", "car_c"])
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="'vehicle'"):
        routed.predict_modes(context(), ["car_c"])


def test_two_runs_of_one_type_are_refused(tmp_path):
    root = tmp_path / "models"
    write_run(root / "a", "pedestrian", seed=1)
    write_run(root / "b", "pedestrian", seed=2)
    with pytest.raises(PredictorSpecError,
                       match=r"two runs for actor type 'pedestrian': .*a and .*b \(keep one"):
        make_predictors([f"fmnet={root}"])


def test_folder_without_runs_and_models_of_different_heads_are_refused(tmp_path):
    (tmp_path / "empty" / "sub").mkdir(parents=True)
    with pytest.raises(PredictorSpecError, match="neither a predictor.train run"):
        make_predictor(f"fmnet={tmp_path / 'empty'}")
    root = tmp_path / "mixed"
    write_run(root / "p", "pedestrian", seed=1)
    write_run(root / "b", "bicycle", seed=2, modes=3)
    with pytest.raises(PredictorSpecError,
                       match=r"differ in their head \(bicycle: M=3.*pedestrian: M=1"):
        make_predictor(f"fmnet={root}")
    bad = tmp_path / "bad"
    write_run(bad / "x", "tram", seed=1)
    with pytest.raises(ValueError, match="unknown actor type 'tram'"):
        find_runs(bad)


@pytest.mark.slow
def test_onnx_runs_one_network_per_type(folder):
    pytest.importorskip("onnxruntime")
    routed = make_predictor(f"fmnet_onnx={folder}")
    ctx = context()
    ids = ["ped_a", "bike_b"]
    np.testing.assert_allclose(routed.predict(ctx, ids),
                               make_predictor(f"fmnet={folder}").predict(ctx, ids), atol=1e-3)
