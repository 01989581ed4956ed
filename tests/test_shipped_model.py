"""The FMNet checkpoints shipped in models/ (one per VRU type) load, `fmnet=models` routes each
actor to its type's model, and each model beats constant velocity on its own type on a fresh seed.

The fresh-seed check is paired: FMNet and constant velocity are scored on the same samples
(every 10th frame of a 90 s `urban_grid` shard of seed 50, actors tracked over the whole 6 s
horizon), and the 95 % interval of the mean per-sample ADE difference, bootstrapped over actors
(`metrics.scoring.displacement.cluster_bootstrap_ci`), must lie below zero."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
MODELS = ROOT / "models"
SHIPPED = MODELS / "fmnet_pedestrian"
SHIPPED_BY_TYPE = {t: MODELS / f"fmnet_{t}" for t in ("pedestrian", "bicycle")}
MIN_SAMPLES = 100  # per type; fewer would make the interval meaningless


def test_shipped_checkpoint_loads():
    from predictor.predictors import make_predictor

    p = make_predictor(f"fmnet={SHIPPED}")
    assert p.actor_type == "pedestrian" and p.name == "fmnet"
    assert p.raster_config.size_px == 64


def test_shipped_models_load_one_per_type():
    from predictor.predictors import make_predictor

    for atype, run in SHIPPED_BY_TYPE.items():
        p = make_predictor(f"fmnet={run}")
        assert p.actor_type == atype and p.raster_config.size_px == 64
    routed = make_predictor(f"fmnet={MODELS}")  # what the demo uses; social_lstm/ is skipped
    assert sorted(routed.actor_types) == ["bicycle", "pedestrian"]
    assert {t: m.checkpoint_path.parent for t, m in routed.models.items()} == SHIPPED_BY_TYPE


@pytest.fixture(scope="module")
def fresh_eval(tmp_path_factory):
    """metrics.evaluate of `fmnet=models` and cv on pedestrians and bicyclists of seed 50, which
    was never used to train the shipped models (they saw seeds 0 and 1)."""
    from metrics.evaluate import EvalConfig, evaluate
    from predictor.predictors import make_predictors

    data = tmp_path_factory.mktemp("fresh") / "data"
    r = subprocess.run([sys.executable, "-m", "sim.generate", "--no-progress", "--scenario",
                        "urban_grid", "--seeds", "50", "--duration", "90", "--out", str(data)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    preds = make_predictors([f"fmnet={MODELS}", "cv"])
    return evaluate(EvalConfig(data, split="all", actor_types=("pedestrian", "bicycle"),
                               stride=10), preds, progress=False)


@pytest.mark.sumo
@pytest.mark.slow
@pytest.mark.parametrize("atype", ["pedestrian", "bicycle"])
def test_shipped_fmnet_beats_cv_on_its_own_type_on_a_fresh_seed(fresh_eval, atype):
    from metrics.scoring.displacement import cluster_bootstrap_ci

    res = fresh_eval
    pred, typ, key = res.predictor, res.actor_type, res.sample_keys
    f, c = (np.flatnonzero((pred == name) & (typ == atype)) for name in ("fmnet", "cv"))
    assert np.array_equal(key[f], key[c])  # the same samples, in the same order: paired
    full = res.complete[f] & res.complete[c]
    assert full.sum() >= MIN_SAMPLES, (atype, int(full.sum()))
    ade_f, ade_c = res.err_m[f][full].mean(axis=1), res.err_m[c][full].mean(axis=1)
    actors = res.actor_id[f][full]
    lo, hi = cluster_bootstrap_ci(ade_f - ade_c, actors, seed=0)
    msg = (f"{atype}: n={int(full.sum())} samples of {len(set(actors))} actors, FMNet ADE "
           f"{ade_f.mean():.3f} m, cv {ade_c.mean():.3f} m, paired diff "
           f"{(ade_f - ade_c).mean():+.3f} m [{lo:+.3f}, {hi:+.3f}]")
    print(msg)
    assert hi < 0.0, msg
