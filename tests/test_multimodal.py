"""Multimodal predictions end to end: the `sim.types.MultiModal` protocol and its one adapter,
the MTP / spread heads and their loss, the multimodal metrics, and the fmnet predictor serving
an MTP checkpoint. No SUMO (the metrics are checked on hand-made arrays)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from metrics.scoring.displacement import (ade, fde, mode_calibration, modal_metrics,
                                  modal_summary_rows)
from predictor.models import build_model, load_checkpoint, mtp_loss, point_nll, save_checkpoint
from predictor.models.checkpoint import head_of
from sim.types import HORIZON, MultiModal, Prediction, predict_modes

T = (np.arange(HORIZON) + 1.0) * 0.1  # (60,) s


def _line(v):
    """(60, 2) positions of a walk at velocity v (m/s) from the origin."""
    return np.asarray(v, float)[None] * T[:, None]


def _two_modes(k=3, p=(0.7, 0.3), spread=None, kind=""):
    xy = np.stack([np.stack([_line([1, 0]), _line([0, 1])])] * k)  # (K, 2, 60, 2)
    return MultiModal(xy, np.tile(p, (k, 1)), spread, kind)


# ----------------------------------------------------------------------------- protocol

def test_multimodal_validates_shapes_probabilities_and_finiteness():
    _two_modes().validate()
    _two_modes(spread=np.full((3, 2, HORIZON), 0.5), kind="laplace").validate()
    bad = {
        "prob.*sum to 1": _two_modes(p=(0.7, 0.2)),
        "prob.*>= 0": _two_modes(p=(1.2, -0.2)),
        "xy_m: shape": MultiModal(np.zeros((3, 2, 59, 2)), np.full((3, 2), 0.5)),
        "prob: shape": MultiModal(np.zeros((3, 2, HORIZON, 2)), np.full((3, 3), 1 / 3)),
        "xy_m: non-finite": MultiModal(np.full((1, 1, HORIZON, 2), np.nan), np.ones((1, 1))),
        "spread_m: spreads must be": _two_modes(spread=np.zeros((3, 2, HORIZON)), kind="laplace"),
        "spread_kind": _two_modes(spread=np.ones((3, 2, HORIZON)), kind="cauchy"),
        "without spread_m": _two_modes(kind="gaussian"),
        "xy_m: dtype float32": MultiModal(np.zeros((1, 1, HORIZON, 2), np.float32), np.ones((1, 1))),
    }
    for msg, mm in bad.items():
        with pytest.raises(ValueError, match=msg):
            mm.validate()


def test_most_likely_mode_and_prediction_from_modes():
    mm = _two_modes(p=(0.3, 0.7))
    np.testing.assert_array_equal(mm.best_mode, [1, 1, 1])
    np.testing.assert_array_equal(mm.most_likely_xy_m[0], _line([0, 1]))
    ids, typ, w = np.array(["a", "b", "c"], object), np.zeros(3, np.int8), np.full(3, 0.5)
    pred = Prediction.from_modes(2.0, ids, typ, w, mm)
    pred.validate()
    assert pred.modes is mm and pred.multimodal() is mm
    uni = Prediction.from_modes(2.0, ids, typ, w, MultiModal.unimodal(mm.most_likely_xy_m))
    assert uni.modes is None and uni.multimodal().num_modes == 1
    with pytest.raises(ValueError, match="most likely mode"):
        Prediction(2.0, ids, typ, w, mm.xy_m[:, 0].copy(), mm).validate()


class _Uni:
    name = "uni"

    def __init__(self, out):
        self.out = out

    def predict(self, context, actor_ids):
        return self.out


class _Modal(_Uni):
    def predict_modes(self, context, actor_ids):
        return self.out


def test_predict_modes_adapts_unimodal_and_checks_multimodal():
    xy = np.stack([_line([1, 0]), _line([0, 2])])
    mm = predict_modes(_Uni(xy), None, ["a", "b"])
    assert mm.num_modes == 1 and (mm.prob == 1.0).all()
    np.testing.assert_array_equal(mm.most_likely_xy_m, xy)
    with pytest.raises(ValueError, match=r"'uni': predict returned shape \(2, 60, 2\), expected "
                                         r"\(3, 60, 2\)"):
        predict_modes(_Uni(xy), None, ["a", "b", "c"])
    assert predict_modes(_Modal(_two_modes()), None, ["a", "b", "c"]).num_modes == 2
    with pytest.raises(ValueError, match="predict_modes returned ndarray"):
        predict_modes(_Modal(xy), None, ["a", "b"])
    with pytest.raises(ValueError, match="'uni': MultiModal.prob"):
        predict_modes(_Modal(_two_modes(p=(0.5, 0.6))), None, ["a", "b", "c"])
    with pytest.raises(ValueError, match="3 predictions for 2 actors"):
        predict_modes(_Modal(_two_modes()), None, ["a", "b"])


# ----------------------------------------------------------------------------- metrics

def test_modal_metrics_hand_computed():
    gt = _line([0, 1])[None] + np.array([0.0, 3.0])  # (1, 60, 2): mode 1 shifted 3 m
    valid = np.ones((1, HORIZON), bool)
    mm = _two_modes(k=1, p=(0.75, 0.25))
    out = modal_metrics(mm.xy_m, mm.prob, gt, valid)
    e1_ade, _ = ade(mm.xy_m[:, 1], gt, valid)
    e1_fde, _ = fde(mm.xy_m[:, 1], gt, valid)
    assert out["min_ade"][0][0] == pytest.approx(3.0) == pytest.approx(e1_ade[0])
    assert out["min_fde"][0][0] == pytest.approx(3.0) == pytest.approx(e1_fde[0])
    assert out["closest"][0][0] == 1 and out["miss"][0][0] == 1.0  # 3 m > 2 m
    assert out["brier_min_fde"][0][0] == pytest.approx(3.0 + 0.75 ** 2)
    assert not out["nll"][1].any()  # no spread, no NLL
    # incomplete ground truth: sequence metrics do not count the sample
    part = valid.copy()
    part[0, -1] = False
    assert not modal_metrics(mm.xy_m, mm.prob, gt, part)["min_ade"][1].any()


def test_modal_metrics_of_one_mode_are_the_unimodal_ones():
    rng = np.random.default_rng(0)
    pred, gt = rng.normal(size=(5, HORIZON, 2)), rng.normal(size=(5, HORIZON, 2))
    valid = np.ones((5, HORIZON), bool)
    out = modal_metrics(pred[:, None], np.ones((5, 1)), gt, valid)
    np.testing.assert_allclose(out["min_ade"][0], ade(pred, gt, valid)[0])
    np.testing.assert_allclose(out["min_fde"][0], fde(pred, gt, valid)[0])
    np.testing.assert_allclose(out["brier_min_fde"][0], fde(pred, gt, valid)[0])


@pytest.mark.parametrize("kind", ["gaussian", "laplace"])
def test_nll_is_the_mixture_likelihood(kind):
    gt = _line([1, 0])[None] + np.array([0.3, 0.4])  # 0.5 m off mode 0 at every step
    valid = np.ones((1, HORIZON), bool)
    s = 0.5
    mm = _two_modes(k=1, p=(0.6, 0.4), spread=np.full((1, 2, HORIZON), s), kind=kind)
    got = modal_metrics(mm.xy_m, mm.prob, gt, valid, spread_m=mm.spread_m, spread_kind=kind)
    r1 = np.linalg.norm(gt[0] - mm.xy_m[0, 1], axis=-1)
    logf = {"gaussian": lambda r: -np.log(2 * np.pi * s * s) - r * r / (2 * s * s),
            "laplace": lambda r: -np.log(2 * np.pi * s * s) - r / s}[kind]
    mix = np.log(0.6 * np.exp(logf(np.full(HORIZON, 0.5)).sum()) + 0.4 * np.exp(logf(r1).sum()))
    assert got["nll"][1][0] and got["nll"][0][0] == pytest.approx(-mix / HORIZON)
    # the torch loss uses the same densities
    torch_nll = point_nll(torch.tensor(0.5), torch.tensor(s), kind)
    assert float(torch_nll) == pytest.approx(-logf(0.5))


def test_mode_calibration_rewards_honest_probabilities():
    rng = np.random.default_rng(1)
    n = 4000
    p0 = rng.uniform(0, 1, n)
    honest = (rng.uniform(0, 1, n) >= p0).astype(int)  # mode 0 closest with probability p0
    probs = [np.array([a, 1 - a]) for a in p0]
    ece, rows = mode_calibration(probs, honest)
    assert ece < 0.03 and sum(r["n"] for r in rows) == 2 * n
    overconfident = [np.array([1.0, 0.0]) if a > 0.5 else np.array([0.0, 1.0]) for a in p0]
    assert mode_calibration(overconfident, honest)[0] > 0.2
    assert np.isnan(mode_calibration([], [])[0])


def test_modal_summary_rows():
    mm = _two_modes(k=4)
    gt = np.stack([_line([1, 0])] * 2 + [_line([0, 1])] * 2)
    m = modal_metrics(mm.xy_m, mm.prob, gt, np.ones((4, HORIZON), bool))
    rows = modal_summary_rows(m, num_modes=np.full(4, 2), prob=list(mm.prob),
                              actor_type=["pedestrian"] * 4, predictor=["x"] * 4,
                              cluster=["a", "b", "c", "d"])
    assert len(rows) == 1 and rows[0]["n"] == 4 and rows[0]["modes"] == 2
    assert rows[0]["min_ade"] == pytest.approx(0.0) and rows[0]["miss"] == 0.0
    assert rows[0]["brier_min_fde"] == pytest.approx((0.3 ** 2 * 2 + 0.7 ** 2 * 2) / 4)
    assert np.isnan(rows[0]["nll"])


# ----------------------------------------------------------------------------- models

def test_heads_shapes_and_the_unimodal_head_is_unchanged():
    uni = build_model("fmnet", state_dim=5, input_size=64)
    mtp = build_model("fmnet", state_dim=5, input_size=64, modes=3, spread="laplace")
    assert uni.config()["modes"] == 1 and mtp.config() | {"modes": 1, "spread": "none"} == uni.config()
    assert {k for k in uni.state_dict() if k.startswith("head.")} == {
        "head.fc1.weight", "head.fc1.bias", "head.fc2.weight", "head.fc2.bias"}
    x, st = torch.rand(2, 3, 64, 64), torch.rand(2, 5)
    assert uni(x, st).shape == (2, HORIZON, 2)
    out = mtp.forward_modes(x, st)
    assert out.xy.shape == (2, 3, HORIZON, 2) and out.logits.shape == (2, 3)
    assert out.spread.shape == (2, 3, HORIZON) and (out.spread > 0).all()
    best = out.logits.argmax(1)
    torch.testing.assert_close(mtp(x, st), out.xy[torch.arange(2), best])
    with pytest.raises(ValueError, match="spread"):
        build_model("fmnet", state_dim=5, input_size=64, spread="cauchy")
    with pytest.raises(ValueError, match="modes"):
        build_model("resnet18", state_dim=5, input_size=64, modes=0)


@pytest.mark.slow
def test_checkpoint_records_the_head(tmp_path):
    mtp = build_model("alexnet", state_dim=5, input_size=64, modes=2, spread="gaussian")
    ckpt = load_checkpoint(save_checkpoint(tmp_path / "m.pt", mtp))
    assert head_of(ckpt.config) == (2, "gaussian")
    assert ckpt.model.modes == 2 and ckpt.model.spread == "gaussian"
    assert head_of({"arch": "fmnet"}) == (1, "none")  # written before heads existed


def test_mtp_loss_trains_the_best_mode_and_classifies_it():
    xy = torch.zeros(1, 2, HORIZON, 2, requires_grad=True)
    with torch.no_grad():
        xy[0, 1] += 1.0  # mode 1 is 1 m off; mode 0 matches the target exactly
    logits = torch.zeros(1, 2, requires_grad=True)
    out = mtp_loss(xy, logits, torch.zeros(1, HORIZON, 2))
    assert int(out["best"][0]) == 0 and float(out["ade"]) == pytest.approx(0.0)
    assert float(out["classification"].detach()) == pytest.approx(np.log(2))
    out["loss"].backward()
    assert xy.grad[0, 1].abs().sum() == 0  # the other mode gets no regression gradient
    assert logits.grad[0, 0] < 0 < logits.grad[0, 1]  # pushed towards the best mode


@pytest.mark.slow
def test_mtp_head_learns_two_futures_that_one_mode_averages():
    """Half the samples go left, half right, from the same input: M = 1 (ADE loss) learns the
    mean (straight on, ~1.5 m ADE); M = 2 (MTP loss, relaxed winner-takes-all so that the mode
    that starts farther is not left unused) learns both (minADE near 0), p = 0.5 each."""
    from predictor.models.heads import make_head
    from predictor.models.losses import ade_loss

    torch.manual_seed(0)
    target = torch.from_numpy(np.stack([_line([1, 1]), _line([1, -1])] * 16)).float()  # (32, 60, 2)
    feats = torch.ones(32, 4)
    res = {}
    for m in (1, 2):
        head = make_head(4, HORIZON, modes=m)
        opt = torch.optim.Adam(head.parameters(), lr=1e-2)
        for _ in range(300):
            out = head.forward_modes(feats)
            loss = (ade_loss(out.xy[:, 0], target) if m == 1
                    else mtp_loss(out.xy, out.logits, target, relax=0.05)["loss"])
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            out = head.forward_modes(feats)
            d = torch.linalg.vector_norm(out.xy - target[:, None], dim=-1).mean(-1)  # (32, M)
            res[m] = float(d.min(dim=1).values.mean())
            if m == 2:
                p = torch.softmax(out.logits, 1)
                assert torch.allclose(p, torch.full_like(p, 0.5), atol=0.1)
    assert res[1] > 1.0 and res[2] < 0.2, res


def test_fmnet_predictor_serves_an_mtp_checkpoint(tmp_path):
    from predictor.data import STATE_DIM
    from predictor.fmnet_predictor import RasterNetPredictor
    from predictor.raster import get_preset, num_channels, scaled
    from tests.test_predictors import LIVE, context

    rc = scaled(get_preset("paper"), 64)
    model = build_model("fmnet", in_channels=num_channels(rc), state_dim=STATE_DIM,
                        input_size=64, modes=3, spread="laplace")
    save_checkpoint(tmp_path / "best.pt", model)
    (tmp_path / "run.json").write_text(json.dumps({"config": {
        "raster": "paper", "raster_size": 64, "actor_type": "pedestrian"}}))
    p = RasterNetPredictor(tmp_path)
    assert (p.modes, p.spread_kind) == (3, "laplace")
    ctx = context()
    mm = p.predict_modes(ctx, LIVE)
    mm.validate()
    assert mm.xy_m.shape == (2, 3, HORIZON, 2) and mm.spread_m.shape == (2, 3, HORIZON)
    np.testing.assert_allclose(p.predict(ctx, LIVE), mm.most_likely_xy_m, atol=1e-4)
    # near the actor at the first step (actor -> world frame for every mode)
    now = ctx.tracks.xy_m[-1, ctx.tracks.index_of(LIVE)]
    assert np.linalg.norm(mm.xy_m[:, :, 0] - now[:, None], axis=-1).max() < 20.0
    assert predict_modes(p, ctx, []).num == 0


def test_train_an_mtp_fmnet_with_spread_and_serve_it(tmp_path, one_torch_thread):
    """predictor.train --modes 3 --spread gaussian on tiny code-written shards: the run logs the
    multimodal validation, the checkpoint records the head, `fmnet=RUN` serves the modes, and a
    resume of the run with other head options is refused."""
    from predictor.predictors import make_predictor
    from predictor.train import TrainConfig, TrainError, train
    from tests.test_data import TINY, write_toy_shard
    from tests.test_predictors import LIVE, context

    data = tmp_path / "data"
    for seed in (0, 1, 2):
        write_toy_shard(data, seed=seed)
    cfg = TrainConfig(str(data), str(tmp_path / "run"), raster_size=TINY, iterations=4,
                      batch=4, val_every=2, log_every=1, workers=0, val_seeds=(1,),
                      test_seeds=(2,), val_max_samples=8, lr=1e-3, modes=3,
                      spread="gaussian")
    train(cfg, progress=False)
    rows = [json.loads(r) for r in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    val = [r for r in rows if "val_ade" in r]
    assert val and all(r["val_min_ade"] <= r["val_ade"] * (1 + 1e-5) for r in val)
    assert all(np.isfinite(r["loss"]) for r in rows)
    run = json.loads((tmp_path / "run" / "run.json").read_text())
    assert (run["model_config"]["modes"], run["model_config"]["spread"]) == (3, "gaussian")
    assert head_of(load_checkpoint(tmp_path / "run" / "best.pt").config) == (3, "gaussian")
    import dataclasses

    with pytest.raises(TrainError, match="--resume: modes was 3"):
        train(dataclasses.replace(cfg, iterations=6, modes=2), resume=True, progress=False)
    p = make_predictor(f"fmnet={tmp_path / 'run'}")
    mm = predict_modes(p, context(), LIVE)
    assert mm.num_modes == 3 and mm.spread_kind == "gaussian"


def test_paired_comparison_verdicts_come_from_the_interval():
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "mtp_vs_unimodal.py"
    spec = importlib.util.spec_from_file_location("mtp_vs_unimodal", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(0)
    a, b = {}, {}
    for i in range(200):
        key = ("s", i, f"p{i % 40}")
        base = {m: float(rng.uniform(1, 2)) for m, _ in mod.METRICS}
        a[key] = {"actor_type": "pedestrian", **base}
        b[key] = {"actor_type": "pedestrian", **base,
                  "min_ade": base["min_ade"] - 0.3, "ade": base["ade"] + rng.normal(0, 0.01)}
    rows = {r["metric"]: r for r in mod.compare(a, b)}
    assert rows["minADE_M"]["verdict"] == "B lower"
    assert rows["minADE_M"]["diff"] == pytest.approx(-0.3)
    assert rows["ADE most likely"]["verdict"] == "no difference at 95 %"
    with pytest.raises(SystemExit, match="share no sample"):
        mod.compare(a, {("t", 0, "x"): b[("s", 0, "p0")]})
