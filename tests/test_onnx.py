"""ONNX export + onnxruntime (predictor.models.onnx_export, the `fmnet_onnx` predictor) against
torch: every compared network, and the shipped FMNet on predicted world positions."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from predictor.models import build_model
from predictor.models.onnx_export import OnnxModel, _MatrixAdaptivePool, export_onnx, onnx_session
from predictor.predictors import make_predictor
from sim.dataset import Shard
from tests.test_data import write_toy_shard

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "models" / "fmnet_pedestrian"
CASES = [("fmnet", "spatial"), ("fmnet", "concat"), ("alexnet", "concat"), ("resnet18", "concat"),
         ("mobilenet_v2_0.5", "concat"), ("mnasnet_0.5", "concat")]


def _inputs(batch, size=64, state_dim=9, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(batch, 3, size, size, generator=g), torch.randn(batch, state_dim, generator=g)


@pytest.mark.parametrize("arch,fusion,head_form",  # alexnet's 57M-weight export: seconds
                         [pytest.param(a, f, "paper", marks=pytest.mark.slow if a == "alexnet" else ())
                          for a, f in CASES]
                         + [("fmnet", "spatial", "legacy"), ("fmnet", "concat", "legacy")])
def test_every_network_exports_and_matches_torch_at_any_batch(arch, fusion, head_form):
    torch.manual_seed(0)
    model = build_model(arch, fusion=fusion, state_dim=9, input_size=64, head_form=head_form).eval()
    runner = OnnxModel(model, threads=1)
    for batch in (2, 5):  # exported at batch 2; the batch dimension is free
        raster, state = _inputs(batch, seed=batch)
        with torch.inference_mode():
            want = model(raster, state)
        got = runner(raster, state)
        assert got.shape == want.shape == (batch, 60, 2)
        assert float((got - want).abs().max()) <= 1e-4, (arch, fusion, batch)
    assert runner.arch == model.arch  # attributes of the torch model pass through


@pytest.mark.slow
def test_matrix_pool_equals_adaptive_pooling_and_exports():
    """AlexNet's 6 x 6 adaptive pool does not divide 8 x 8 (300 px) or 1 x 1 maps: the export
    uses the equivalent matrix form, which must equal PyTorch's windows."""
    x = torch.randn(2, 4, 8, 5)
    for out in ((6, 6), (3, 2), (8, 5)):
        want = torch.nn.AdaptiveAvgPool2d(out)(x)
        assert torch.allclose(_MatrixAdaptivePool((8, 5), out)(x), want, atol=1e-6)
    model = build_model("alexnet", fusion="concat", state_dim=9, input_size=300).eval()
    raster, state = _inputs(1, size=300)
    with torch.inference_mode():
        want = model(raster, state).numpy()
    got = onnx_session(export_onnx(model, raster, state), threads=1).run(
        None, {"raster": raster.numpy(), "state": state.numpy()})[0]
    assert np.abs(got - want).max() <= 1e-4
    assert isinstance(model.backbone.net.avgpool, torch.nn.AdaptiveAvgPool2d)  # model untouched


def test_shipped_fmnet_onnx_predicts_the_torch_positions(tmp_path):
    """Parity on the shipped 64 px pedestrian model, through the predictor registry: max |delta|
    of predicted world positions <= 1e-4 m for every pedestrian of several frames."""
    shard = Shard.open(write_toy_shard(tmp_path, seed=3, num_peds=6))
    torch_pred = make_predictor(f"fmnet={SHIPPED}")
    onnx_pred = make_predictor(f"fmnet_onnx={SHIPPED}")
    assert type(onnx_pred.model).__name__ == "OnnxModel" and onnx_pred.name == "fmnet"
    worst, n = 0.0, 0
    for frame in (20, 45, 70):
        ctx = shard.context(frame)
        ids = [a for a, t in zip(ctx.tracks.actor_ids, ctx.tracks.actor_type) if t == 0]
        a, b = torch_pred.predict(ctx, ids), onnx_pred.predict(ctx, ids)
        assert a.shape == b.shape == (len(ids), 60, 2)
        worst, n = max(worst, float(np.abs(a - b).max())), n + len(ids)
    assert n >= 12 and worst <= 1e-4, worst
