"""Every registered predictor honours the `sim.types.Predictor` contract, and the registry's
`make_predictors` / `predict_hz_of` (one label policy, one rate attribute for every caller).

The conformance test runs over `predictor.predictors.list_predictors()`: a predictor registered
without an entry in SPECS fails it. fmnet and social_lstm load the checkpoints shipped in models/;
the context (a small map, a walking pedestrian, a cyclist, a car, a pedestrian lost one tick ago)
is built in code.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from predictor import predictors as registry
from predictor.baselines import ConstantVelocityPredictor
from predictor.predictors import (DEFAULT_PREDICT_HZ, PredictorSpecError, list_predictors,
                                make_predictor, make_predictors, predict_hz_of, spec_label)
from tests.map_fixtures import tiny_map
from sim.types import DT_S, HISTORY, HORIZON, ActorType, PredictionContext, SignalStates, Tracks

MODELS = Path(__file__).resolve().parent.parent / "models"
SPECS = {"cv": "cv", "ukf": "ukf", "oracle": "oracle",
         "fmnet": f"fmnet={MODELS / 'fmnet_pedestrian'}",
         "fmnet_onnx": f"fmnet_onnx={MODELS / 'fmnet_pedestrian'}",
         "social_lstm": f"social_lstm={MODELS / 'social_lstm'}",
         "degraded_oracle": "degraded_oracle=heading:10"}  # a fixed heading error: deterministic
NAMES = {"cv": "cv", "ukf": "ukf", "oracle": "oracle", "fmnet": "fmnet", "fmnet_onnx": "fmnet",
         "social_lstm": "social_lstm", "degraded_oracle": "degraded_oracle"}  # (fmnet: the arch)
RATES_HZ = {"cv": 10.0, "ukf": 10.0, "oracle": 10.0, "fmnet": 2.0, "fmnet_onnx": 2.0,
            "social_lstm": DEFAULT_PREDICT_HZ, "degraded_oracle": 10.0}  # social_lstm sets none: the registry's default

# id, type, xy at the current tick (m), velocity (m/s), valid at the current tick
ACTORS = [("ped_a", ActorType.PEDESTRIAN, (30.0, 5.0), (1.3, 0.0), True),
          ("bike_b", ActorType.BICYCLE, (60.0, 2.0), (-4.0, 0.0), True),
          ("car_c", ActorType.VEHICLE, (10.0, -2.0), (8.0, 0.0), True),
          ("ped_gone", ActorType.PEDESTRIAN, (50.0, 5.0), (0.0, -1.0), False)]
LIVE = ["ped_a", "bike_b"]


def context() -> PredictionContext:
    """HISTORY + 1 ticks of straight constant-velocity motion for ACTORS."""
    t = HISTORY + 1
    lag_s = (np.arange(t) - (t - 1)) * DT_S  # (T,) <= 0
    now = np.array([a[2] for a in ACTORS])
    vel = np.array([a[3] for a in ACTORS])
    xy = now[None] + lag_s[:, None, None] * vel[None]  # (T, N, 2)
    valid = np.ones((t, len(ACTORS)), bool)
    valid[-1] = [a[4] for a in ACTORS]
    heading = np.arctan2(vel[:, 1], vel[:, 0])
    tracks = Tracks(np.array([a[0] for a in ACTORS], dtype=object),
                    np.array([a[1] for a in ACTORS], np.int8),
                    np.array([0.5, 1.8, 4.5, 0.5]), np.array([0.5, 0.6, 1.8, 0.5]),
                    20.0 + lag_s, valid, xy, np.repeat(vel[None], t, 0),
                    np.zeros((t, len(ACTORS), 2)), np.repeat(heading[None], t, 0),
                    np.zeros((t, len(ACTORS))))
    tracks.validate()
    return PredictionContext(tiny_map(), tracks, SignalStates.empty())


class StraightOn:
    """FutureSource: each actor keeps its velocity (all steps valid)."""

    def future_xy(self, ctx, ids):
        cols = ctx.tracks.index_of(ids)
        t = (np.arange(HORIZON) + 1.0) * DT_S
        xy = (ctx.tracks.xy_m[-1, cols][:, None] + ctx.tracks.vel_mps[-1, cols][:, None]
              * t[None, :, None])
        return xy, np.ones((len(ids), HORIZON), bool)


@pytest.fixture(scope="module")
def built() -> dict:
    return make_predictors((SPECS[n] for n in list_predictors() if n in SPECS), truth=StraightOn())


def _straight_on(ids) -> np.ndarray:
    return StraightOn().future_xy(context(), ids)[0]


@pytest.mark.parametrize("name", list_predictors())
def test_predictor_conforms_to_the_protocol(name, built):
    assert name in SPECS, f"registered predictor {name!r} has no entry in SPECS of this test"
    p, ctx = built[name], context()
    out = p.predict(ctx, LIVE)
    assert out.shape == (2, HORIZON, 2) and out.dtype == np.float64 and np.isfinite(out).all()
    now = ctx.tracks.xy_m[-1, :2]
    step_m = np.linalg.norm(out[:, 0] - now, axis=-1)
    assert (step_m < 1.0).all(), f"{name}: first step {step_m} m from the actor (0.1 s later)"
    assert np.linalg.norm(out[:, -1] - now, axis=-1).max() < 60.0
    swapped = p.predict(ctx, LIVE[::-1])
    np.testing.assert_allclose(swapped[::-1], out, atol=1e-4)  # ids, not positions, pick rows
    assert p.last_latency_s >= 0.0
    assert p.name == NAMES[name]


@pytest.mark.parametrize("name", list_predictors())
def test_predictor_empty_ids_give_an_empty_batch(name, built):
    out = built[name].predict(context(), [])
    assert out.shape == (0, HORIZON, 2) and out.dtype == np.float64


@pytest.mark.parametrize("name", list_predictors())
def test_predictor_rejects_unknown_and_untracked_ids(name, built):
    p, ctx = built[name], context()
    with pytest.raises(KeyError, match="nope"):
        p.predict(ctx, ["ped_a", "nope"])
    with pytest.raises(ValueError, match="ped_gone"):
        p.predict(ctx, ["ped_a", "ped_gone"])


@pytest.mark.parametrize("name", list_predictors())
def test_predict_hz_is_the_predictors_own(name, built):
    assert predict_hz_of(built[name]) == RATES_HZ[name]


def test_predict_hz_default_for_a_predictor_without_one():
    class Bare:
        name = "bare"

    assert predict_hz_of(Bare()) == DEFAULT_PREDICT_HZ == 10.0


# ----------------------------------------------------------------------------- make_predictors

def test_make_predictors_labels_are_names_in_order():
    got = make_predictors(["ukf", " cv ", "oracle"])
    assert list(got) == ["ukf", "cv", "oracle"]
    np.testing.assert_allclose(got["cv"].predict(context(), LIVE), _straight_on(LIVE))
    with pytest.raises(RuntimeError, match="not bound"):  # no truth given: the oracle is unbound
        got["oracle"].predict(context(), LIVE)
    bound = make_predictors(["oracle", "cv"], truth=StraightOn())
    np.testing.assert_array_equal(bound["oracle"].predict(context(), LIVE), _straight_on(LIVE))
    assert spec_label("fmnet=runs/x") == "fmnet" and spec_label(" cv ") == "cv"


def test_make_predictors_refuses_a_name_twice_before_building(monkeypatch):
    built = []
    monkeypatch.setattr(registry, "_REGISTERED", dict(registry._REGISTERED))
    registry.register_predictor("_counted")(
        lambda arg: built.append(arg) or ConstantVelocityPredictor())
    with pytest.raises(PredictorSpecError, match=r"'_counted' given more than once") as e:
        make_predictors(["_counted", "cv", "_counted"])
    assert built == [] and "\n" not in str(e.value)


def test_make_predictors_wraps_load_errors_in_one_line(tmp_path, monkeypatch):
    monkeypatch.setattr(registry, "_REGISTERED", dict(registry._REGISTERED))

    def broken(arg):
        raise RuntimeError("bad\nmagic number")

    registry.register_predictor("_broken")(broken)
    with pytest.raises(PredictorSpecError, match=r"^_broken: RuntimeError: bad magic number$"):
        make_predictors(["cv", "_broken"])
    with pytest.raises(PredictorSpecError, match="unknown predictor 'nope'"):
        make_predictors(["nope"])
    with pytest.raises(PredictorSpecError, match="empty predictor spec"):
        make_predictors(["cv", " "])
    np.testing.assert_allclose(make_predictor("cv").predict(context(), LIVE), _straight_on(LIVE))


def test_a_spec_is_parsed_once_into_label_name_and_arg():
    from predictor.predictors import PredictorSpec

    assert PredictorSpec.parse(" uni@fmnet = runs/a@b ") == PredictorSpec(
        "uni", "fmnet", "runs/a@b", "uni@fmnet = runs/a@b")
    ext = PredictorSpec.parse("my_mod:make=0.3")
    assert (ext.label, ext.name, ext.arg, ext.is_external) == ("my_mod:make", "my_mod:make", "0.3",
                                                               True)
    assert PredictorSpec.parse(ext) is ext  # a parsed spec passes through
    for bad, why in (("a b@cv", "label 'a b'"), ("x@", "no predictor after"),
                     ("a@b@cv", "one LABEL@"), ("cv=", "empty PATH"), ("=x", "empty predictor")):
        with pytest.raises(PredictorSpecError, match=why):
            PredictorSpec.parse(bad)


def test_the_factory_table_names_every_builtin_and_its_factory():
    import importlib

    for name, (module, function) in registry.FACTORIES.items():
        assert callable(getattr(importlib.import_module(module), function)), name
    assert set(registry.FACTORIES) == set(SPECS)  # the conformance tests cover every row
    assert type(make_predictor(SPECS["fmnet"])).__name__ == "RasterNetPredictor"
    with pytest.raises(ValueError, match="already registered"):
        registry.register_predictor("fmnet")(lambda arg: None)
