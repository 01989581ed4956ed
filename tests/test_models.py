"""Tests of predictor.models: FMNet's Table I, fusion, backbones, registry, loss and checkpoints."""

from __future__ import annotations

import io
import re
from pathlib import Path

import numpy as np
import pytest
import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from predictor.models import (
    FMNET_SETTING,
    MODEL_NAMES,
    CheckpointError,
    FMNet,
    FMNetBlock,
    ade_loss,
    build_model,
    list_models,
    load_checkpoint,
    register_model,
    save_checkpoint,
)
from predictor.models.checkpoint import git_revision
from predictor.models.fmnet import fmnet

CASES = [(a, "concat") for a in MODEL_NAMES] + [("fmnet", "spatial")]
STATE_DIM = 5


def _inputs(batch: int, size: int, channels: int = 3, *, seed: int = 0):
    gen = torch.Generator().manual_seed(seed)
    return (
        torch.rand(batch, channels, size, size, generator=gen),
        torch.randn(batch, STATE_DIM, generator=gen),
    )


# ---------------------------------------------------------------- FMNet, Table I


def test_table_one_layer_shapes_at_300():
    net = fmnet().eval()
    shapes: dict[str, tuple[int, ...]] = {}
    named = {"stem_conv": net.stem_conv, "stem_dw": net.stem_dw, "last_conv": net.last_conv}
    named |= {f"block{i + 1}": stage for i, stage in enumerate(net.stages)}
    for name, module in named.items():
        module.register_forward_hook(lambda m, i, o, name=name: shapes.__setitem__(name, tuple(o.shape[1:])))
    with torch.no_grad():
        pooled = net(torch.rand(1, 3, 300, 300))
    assert shapes == {
        "stem_conv": (24, 150, 150),
        "stem_dw": (24, 75, 75),
        "block1": (12, 75, 75),
        "block2": (16, 38, 38),
        "block3": (32, 19, 19),
        "block4": (48, 19, 19),
        "block5": (80, 10, 10),
        "block6": (160, 10, 10),
        "last_conv": (640, 10, 10),
    }
    assert pooled.shape == (1, 640)


def test_table_one_rows_and_block_counts():
    assert FMNET_SETTING == ((6, 12, 2, 1), (6, 16, 3, 2), (6, 32, 4, 2), (6, 48, 3, 1), (6, 80, 3, 2), (6, 160, 1, 1))
    net = fmnet()
    assert [len(s) for s in net.stages] == [2, 3, 4, 3, 3, 1]
    first_strides = [s[0].stride for s in net.stages]
    assert first_strides == [1, 2, 2, 1, 2, 1]
    assert all(b.stride == 1 for s in net.stages for b in list(s)[1:])


def test_block_structure_matches_the_documented_reading():
    block = FMNetBlock(16, 32, expansion=6, stride=2)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in block.modules())
    assert block.dw.groups == 16 and block.dw.stride == (2, 2)  # depthwise in the narrow phase
    assert block.expand.out_channels == 96 and block.expand.bias is None
    biases = [n for n, _ in block.named_parameters() if n.endswith("bias")]
    assert biases == ["project.bias"]  # one bias, at the end of the block
    assert block.shortcut is not None and block.shortcut.stride == (2, 2)
    assert FMNetBlock(32, 32, expansion=6, stride=1).shortcut is None
    x = torch.rand(2, 16, 19, 19)
    assert block(x).shape == (2, 32, 10, 10)
    with pytest.raises(ValueError):
        FMNetBlock(16, 32, expansion=6, stride=3)


def test_fresh_block_is_its_residual_map():
    block = FMNetBlock(12, 12, expansion=6, stride=1)
    x = torch.randn(1, 12, 9, 9)
    assert torch.equal(block(x), x)  # zero-initialised projection
    pooled = FMNetBlock(12, 12, expansion=6, stride=2)
    assert pooled(x).shape == (1, 12, 5, 5)


@pytest.mark.parametrize("size", [64, 96, 299, 300, 301])
def test_stage_shape_matches_forward(size):
    net = fmnet()
    seen = {}
    net.stages[2].register_forward_hook(lambda m, i, o: seen.__setitem__("s3", tuple(o.shape[1:])))
    with torch.no_grad():
        net(torch.rand(1, 3, size, size))
    assert net.stage_shape(3, size) == seen["s3"]
    with pytest.raises(ValueError):
        net.stage_shape(7, size)


def test_params_and_flops_near_the_paper():
    net = fmnet().eval()
    params = sum(p.numel() for p in net.parameters())
    assert params == 562_200  # pinned: documented in predictor/models/fmnet.py
    assert abs(params / 558_000 - 1) < 0.15
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        net(torch.rand(1, 3, 300, 300))
    flops = counter.get_total_flops()  # 2 FLOPs per multiply-add
    assert abs(flops / 285e6 - 1) < 0.15
    assert flops == pytest.approx(311.0e6, rel=0.005)


# ---------------------------------------------------------------- models, fusion, registry


def test_registry_names_and_duplicates():
    assert MODEL_NAMES == ("fmnet", "alexnet", "resnet18", "mobilenet_v2_0.5", "mnasnet_0.5")
    assert list_models()[: len(MODEL_NAMES)] == list(MODEL_NAMES)
    with pytest.raises(ValueError, match="already registered"):
        register_model("fmnet")(fmnet)
    with pytest.raises(ValueError, match="unknown arch"):
        build_model("vgg", state_dim=3)


@pytest.mark.parametrize("arch", [a for a in MODEL_NAMES if a != "fmnet"])
def test_spatial_fusion_requires_fmnet(arch):
    with pytest.raises(ValueError, match="only defined for fmnet"):
        build_model(arch, fusion="spatial", state_dim=STATE_DIM)


def test_bad_build_arguments():
    with pytest.raises(ValueError, match="unknown fusion"):
        build_model("fmnet", fusion="late", state_dim=STATE_DIM)
    with pytest.raises(ValueError):
        build_model("fmnet", state_dim=STATE_DIM, horizon=0)


@pytest.mark.parametrize("arch,fusion", [  # alexnet: 57M weights initialised twice, seconds
    pytest.param(a, f, marks=pytest.mark.slow if a == "alexnet" else ()) for a, f in CASES])
def test_learned_colours_and_config_round_trip(arch, fusion):
    model = build_model(arch, fusion=fusion, in_channels=8, state_dim=STATE_DIM, horizon=12, input_size=64).eval()
    adapter = model.input_adapter
    assert isinstance(adapter, nn.Conv2d) and (adapter.in_channels, adapter.out_channels) == (8, 3)
    assert adapter.kernel_size == (1, 1) and adapter.bias is None
    raster, state = _inputs(2, 64, channels=8)
    with torch.no_grad():
        out = model(raster, state)
    assert out.shape == (2, 12, 2) and out.dtype == torch.float32 and torch.isfinite(out).all()
    assert (model.arch, model.fusion) == (arch, fusion)
    assert build_model(**model.config()).config() == model.config()


@pytest.mark.parametrize("fusion", ["concat", "spatial"])
def test_state_reaches_the_output(fusion):
    model = build_model("fmnet", fusion=fusion, state_dim=STATE_DIM, input_size=64).eval()
    raster, state = _inputs(1, 64)
    with torch.no_grad():
        a, b = model(raster, state), model(raster, state + 1.0)
    assert not torch.allclose(a, b)
    if fusion == "spatial":
        assert model.spatial.shape_chw == (32, 4, 4)


@pytest.mark.slow
@pytest.mark.parametrize("arch,fusion", CASES)
def test_each_model_overfits_a_tiny_batch(arch, fusion, one_torch_thread):
    torch.manual_seed(0)
    # AlexNet's paper-form head is a 9225 x 4096 layer (38M parameters): 150 Adam steps on it take
    # over a minute on one core, so its backbone is checked with the small legacy head
    form = "legacy" if arch == "alexnet" else "paper"
    model = build_model(arch, fusion=fusion, state_dim=STATE_DIM, horizon=10, input_size=64,
                        head_form=form)
    raster, state = _inputs(4, 64, seed=1)
    target = torch.cumsum(torch.randn(4, 10, 2, generator=torch.Generator().manual_seed(2)), dim=1)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
    model.train()
    first = None
    for _ in range(150):
        opt.zero_grad()
        loss = ade_loss(model(raster, state), target)
        loss.backward()
        opt.step()
        first = loss.item() if first is None else first
        if loss.item() < first / 10:
            break
    assert loss.item() < first / 10, f"{arch}/{fusion}: {first:.3f} -> {loss.item():.3f}"


# ---------------------------------------------------------------- loss


def test_ade_loss_values_and_mask():
    pred = torch.zeros(1, 3, 2)
    target = torch.tensor([[[3.0, 4.0], [0.0, 1.0], [float("nan"), 0.0]]])
    mask = torch.tensor([[True, True, False]])
    assert ade_loss(pred, target, mask).item() == pytest.approx(3.0)
    assert ade_loss(pred[:, :2], target[:, :2]).item() == pytest.approx(3.0)
    pred.requires_grad_(True)
    loss = ade_loss(pred, target, torch.zeros(1, 3, dtype=torch.bool))
    loss.backward()
    assert loss.item() == 0.0 and torch.isfinite(pred.grad).all()
    with pytest.raises(ValueError):
        ade_loss(torch.zeros(1, 3, 2), torch.zeros(1, 4, 2))
    with pytest.raises(ValueError):
        ade_loss(pred, target, torch.ones(3, dtype=torch.bool))


# ---------------------------------------------------------------- checkpoints


def _state_bytes(model: nn.Module) -> bytes:
    buf = io.BytesIO()
    torch.save({k: v.contiguous() for k, v in model.state_dict().items()}, buf)
    return buf.getvalue()


def test_checkpoint_round_trip_is_bit_exact(tmp_path):
    model = build_model("fmnet", fusion="spatial", state_dim=STATE_DIM, input_size=64)
    for p in model.parameters():  # move away from the zero init so the test sees real weights
        p.data.add_(0.01 * torch.randn_like(p))
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    raster, state = _inputs(2, 64)
    ade_loss(model(raster, state), torch.zeros(2, 60, 2)).backward()
    opt.step()
    path = save_checkpoint(tmp_path / "ckpt" / "m.pt", model, opt, extra={"epoch": 3, "note": "x"})
    assert [p.name for p in path.parent.iterdir()] == ["m.pt"]  # no temp file left behind
    loaded = load_checkpoint(path, expect_arch="fmnet")
    model.eval()
    with torch.no_grad():
        assert torch.equal(model(raster, state), loaded.model(raster, state))
    assert _state_bytes(model) == _state_bytes(loaded.model)
    assert loaded.config == model.config() and loaded.extra == {"epoch": 3, "note": "x"}
    assert loaded.optimizer_state["param_groups"][0]["lr"] == 1e-3
    assert re.fullmatch(r"([0-9a-f]{40}(-dirty)?)?", loaded.git_rev)  # '' outside a git checkout
    assert bool(loaded.git_rev) == bool(git_revision())


def test_checkpoint_of_another_arch_is_refused(tmp_path):
    path = save_checkpoint(tmp_path / "m.pt", build_model("mnasnet_0.5", state_dim=STATE_DIM, input_size=64))
    with pytest.raises(CheckpointError) as err:
        load_checkpoint(path, expect_arch="fmnet")
    msg = str(err.value)
    assert "mnasnet_0.5" in msg and "fmnet" in msg and str(path) in msg and "\n" not in msg


def test_missing_corrupt_and_foreign_files_raise(tmp_path):
    with pytest.raises(CheckpointError, match="not found"):
        load_checkpoint(tmp_path / "absent.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"\x00garbage" * 100)
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(corrupt)
    foreign = tmp_path / "foreign.pt"
    torch.save({"weights": torch.zeros(3)}, foreign)
    with pytest.raises(CheckpointError, match="not a"):
        load_checkpoint(foreign)
    good = save_checkpoint(tmp_path / "good.pt", build_model("fmnet", state_dim=STATE_DIM, input_size=64))
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:1000])
    with pytest.raises(CheckpointError):
        load_checkpoint(truncated)


def test_save_needs_a_config_and_plain_extra(tmp_path):
    with pytest.raises(CheckpointError, match="config"):
        save_checkpoint(tmp_path / "x.pt", nn.Linear(2, 2))
    model = build_model("fmnet", state_dim=STATE_DIM, input_size=64)
    with pytest.raises(CheckpointError, match=r"extra\['run'\]\['when'\]: object"):
        save_checkpoint(tmp_path / "y.pt", model, extra={"run": {"when": object()}})
    assert not (tmp_path / "y.pt").exists()


def test_fmnet_class_is_reusable_as_backbone():
    net = FMNet(((2, 8, 1, 2),), in_channels=1, stem_channels=4, last_channels=16)
    fmap = net.forward_features(torch.rand(2, 1, 32, 32))
    assert fmap.shape == (2, 16, 4, 4) and net.forward_head(fmap).shape == (2, 16)


# ---------------------------------------------------------------- head forms (paper / legacy)

EXPECT = Path(__file__).resolve().parent / "expect"
# the pedestrian FMNet shipped until 24 Dec 2026 (legacy head, config without head_form)
LEGACY_CKPT = EXPECT / "legacy_fmnet_pedestrian.pt"


def _head_params(model) -> int:
    return sum(p.numel() for m in model.fusion_modules() for p in m.parameters())


@pytest.mark.parametrize("head_form", ["paper", "legacy"])
@pytest.mark.parametrize("fusion", ["concat", "spatial"])
@pytest.mark.parametrize("modes,spread", [(1, "none"), (3, "none"), (2, "laplace"), (1, "gaussian")])
def test_head_forms_build_run_and_round_trip(tmp_path, head_form, fusion, modes, spread):
    model = build_model("fmnet", fusion=fusion, state_dim=STATE_DIM, input_size=64, modes=modes,
                        spread=spread, head_form=head_form).eval()
    for p in model.head.parameters():  # away from zero so a wrong rebuild shows
        p.data.add_(0.01 * torch.randn_like(p))
    raster, state = _inputs(2, 64)
    with torch.no_grad():
        out, allm = model(raster, state), model.forward_modes(raster, state)
    assert out.shape == (2, 60, 2) and allm.xy.shape == (2, modes, 60, 2)
    assert allm.logits.shape == (2, modes) and (allm.spread is None) == (spread == "none")
    assert model.config()["head_form"] == head_form and model.head_form == head_form
    keys = {k for k in model.state_dict() if k.startswith("head.")}
    if head_form == "paper" and fusion == "spatial":  # no hidden FC layer: one FC to the outputs
        assert keys == {"head.fc.weight", "head.fc.bias"}
        assert model.head.fc.in_features == 640
    else:
        hidden = 4096 if head_form == "paper" else 512
        assert model.head.fc1.out_features == hidden
        assert model.head.fc1.in_features == 640 + (STATE_DIM if fusion == "concat" else 0)
    loaded = load_checkpoint(save_checkpoint(tmp_path / "m.pt", model))
    assert loaded.config == model.config()
    with torch.no_grad():
        assert torch.equal(loaded.model(raster, state), out)


def test_paper_spatial_head_is_smaller_than_paper_concat_and_legacy_is_not():
    """The paper: spatial fusion "removes the need for the additional fully-connected layer"."""
    def n(fusion, form):
        return _head_params(build_model("fmnet", fusion=fusion, state_dim=9, head_form=form))
    assert n("spatial", "paper") < n("concat", "paper")
    # concat paper: (640 + 9) x 4096 + 4096 + 4096 x 120 + 120; spatial paper at 300 px:
    # state FC 9 -> 32*19*19, 1x1 conv 32 -> 32, FC 640 -> 120
    assert n("concat", "paper") == 649 * 4096 + 4096 + 4096 * 120 + 120
    assert n("spatial", "paper") == 9 * 11552 + 11552 + 32 * 32 + 32 + 640 * 120 + 120
    assert n("spatial", "legacy") > n("concat", "legacy")  # the form issue 11 reported


def test_bad_head_form_is_refused():
    with pytest.raises(ValueError, match="unknown head_form 'wide'"):
        build_model("fmnet", state_dim=STATE_DIM, head_form="wide")


def test_checkpoint_without_head_form_loads_as_legacy(tmp_path):
    legacy = build_model("fmnet", fusion="concat", state_dim=STATE_DIM, input_size=64,
                         head_form="legacy")
    path = save_checkpoint(tmp_path / "old.pt", legacy)
    payload = torch.load(path, weights_only=True)
    del payload["config"]["head_form"]  # as written before head forms existed
    torch.save(payload, path)
    loaded = load_checkpoint(path)
    assert loaded.config["head_form"] == "legacy" and loaded.model.head.fc1.out_features == 512


def test_legacy_checkpoint_predicts_as_before():
    """A checkpoint from before head forms (the pedestrian FMNet shipped until 24 Dec 2026,
    tests/expect/legacy_fmnet_pedestrian.pt: config without head_form) is rebuilt as the legacy
    head and gives the positions the code before head forms gave (tests/expect/shipped_fmnet_legacy_head.npy,
    written by commit ccc6003 on the same seeded inputs)."""
    payload = torch.load(LEGACY_CKPT, weights_only=True)
    assert "head_form" not in payload["config"]
    loaded = load_checkpoint(LEGACY_CKPT)
    assert loaded.config["head_form"] == "legacy" and loaded.model.head.fc1.out_features == 512
    g = torch.Generator().manual_seed(0)
    raster, state = torch.rand(4, 3, 64, 64, generator=g), torch.randn(4, 9, generator=g)
    with torch.inference_mode():
        got = loaded.model.eval()(raster, state).numpy()
    want = np.load(EXPECT / "shipped_fmnet_legacy_head.npy")
    assert got.shape == want.shape == (4, 60, 2)
    assert np.abs(got - want).max() <= 1e-5 and np.abs(want).max() > 0.1
