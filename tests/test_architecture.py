"""Tests of metrics.architecture: the counters on hand-checkable nets, and the CLI end to end."""

from __future__ import annotations

import csv
import subprocess
import sys

import pytest
import torch
from torch import nn

from metrics import architecture as arch_mod
from metrics.architecture import (
    ArchRow,
    BenchConfig,
    count_flops,
    fusion_comparison,
    fusion_cost,
    graph_stats,
    main,
    params_excluding_fusion,
    ratio,
    render_markdown,
    time_models,
)
from predictor.models import build_model


def test_flops_of_a_conv_count_two_per_multiply_add():
    conv = nn.Conv2d(3, 8, 3, padding=1, bias=False)
    flops = count_flops(conv, torch.rand(1, 3, 10, 10))
    assert flops == 2 * (3 * 9) * 8 * 10 * 10


def test_graph_stats_sums_the_tensor_sizes_of_all_graph_nodes():
    net = nn.Sequential(nn.Conv2d(3, 4, 1), nn.ReLU(), nn.Flatten())
    g = graph_stats(net, torch.rand(1, 3, 5, 5))
    assert g.ops == 3
    assert g.activation_bytes == 3 * (4 * 5 * 5) * 4  # three float32 outputs of 100 values each
    assert g.input_bytes == 3 * 5 * 5 * 4 and g.weight_bytes == (4 * 3 + 4) * 4  # conv w + b
    assert g.mac_bytes == g.input_bytes + g.weight_bytes + g.activation_bytes
    bn = nn.Sequential(nn.Conv2d(3, 4, 1), nn.BatchNorm2d(4)).eval()  # buffers count too
    # conv 16 + bn 8 float32 params, running mean / var 8 float32, num_batches_tracked 1 int64
    assert graph_stats(bn, torch.rand(1, 3, 5, 5)).weight_bytes == (16 + 8 + 8) * 4 + 8


@pytest.mark.parametrize("fusion", ["concat", "spatial"])
def test_params_exclude_the_fusion_layers(fusion):
    model = build_model("fmnet", fusion=fusion, state_dim=6, input_size=64)
    total = sum(p.numel() for p in model.parameters())
    backbone = sum(p.numel() for p in model.backbone.parameters())
    assert params_excluding_fusion(model) == backbone == 562_200
    assert total > backbone


def test_time_models_and_ratio():
    models = {"a": nn.Identity(), "b": nn.Conv2d(3, 3, 3)}
    got = time_models(models, (torch.rand(2, 3, 16, 16),), device="cpu", repeats=3, warmup=1)
    assert set(got) == {"a", "b"}
    assert all(len(v) == 3 and min(v) > 0 for v in got.values())
    rows = [ArchRow("fmnet_spatial", 1, 2, 0.1, 3, {"cpu": (2.0, 4.0, 1.0)}),
            ArchRow("mobilenet_v2_0.5", 1, 2, 0.1, 3, {"cpu": (8.0, 8.0, 10.0)})]
    assert ratio(rows, "cpu") == pytest.approx(0.25)  # paired: median of 0.25, 0.5, 0.1
    assert rows[0].median_ms("cpu") == 2.0 and rows[0].min_ms("cpu") == 1.0
    assert ratio(rows, "cuda") is None and rows[0].median_ms("cuda") is None


def test_bench_config_validates():
    with pytest.raises(ValueError):
        BenchConfig(batch=0)
    with pytest.raises(ValueError):
        BenchConfig(devices=("tpu",))


def test_markdown_puts_the_paper_beside_ours_with_computed_verdicts():
    cfg = BenchConfig(devices=("cpu",))
    rows = [
        ArchRow("mobilenet_v2_0.5", 687_680, 361_000_000, 79.4, 159, {"cpu": (100.0, 90.0)}),
        ArchRow("fmnet_concat", 562_200, 317_000_000, 20.0, 100, {"cpu": (30.0, 31.0)}),
        ArchRow("fmnet_spatial", 562_200, 312_600_000, 30.4, 104, {"cpu": (35.0, 30.0)}),
    ]
    ade = {"fmnet_spatial": {"ade": 1.0, "ade_lo": 0.9, "ade_hi": 1.1},
           "fmnet_concat": {"ade": 2.0, "ade_lo": 1.8, "ade_hi": 2.2},
           "mobilenet_v2_0.5": {"ade": 1.5, "ade_lo": 1.4, "ade_hi": 1.6}}
    text = render_markdown(rows, cfg, "python -m metrics.architecture", ade=ade, ade_source="t")
    # paper (Table I) beside ours in every column: ADE, latency, FLOPS, params, MAC, ops
    assert "| fmnet_spatial | 1.24 | 1.00 | 10.4 | 32.5 | 285M | 313M | 558K | 562K | 47 | 30.4 | 370 | 104 |" in text
    assert "torch CPU channels-last" in text and "Headline: fmnet_spatial / mobilenet_v2_0.5" in text
    assert "| MAC | 0.32 | 0.38 |" in text and "| ops | 0.24 | 0.65 |" in text
    assert "10.4 / 21.3 = 0.49" in text and "this project's own goal, not the paper's" in text
    assert "does not define" not in text and "sum of the tensor sizes of all graph nodes" in text
    assert "one rule for every architecture" in text
    # computed orderings: ours is slower for spatial than concat here (the paper: faster)
    assert "- fmnet_spatial vs fmnet_concat, latency: paper lower, ours 32.5 vs 30.5: **disagrees**" in text
    assert "- fmnet_spatial vs fmnet_concat, ade: paper lower, ours 1 vs 2: **agrees**" in text
    assert "- mac_mb lowest: paper fmnet_spatial, ours fmnet_concat: **disagrees**" in text
    assert "vs paper 558K (+0.8%)" in text and "cpu (torch CPU channels-last): 0.342 paired median" in text
    nchw = render_markdown(rows, BenchConfig(devices=("cpu",), layout="nchw"), "x")
    assert "torch CPU NCHW" in nchw and "ADE ours: not given" in nchw


@pytest.mark.slow
def test_cli_writes_table_and_csv(tmp_path, capsys):
    argv = ["--archs", "fmnet_concat,fmnet_spatial,mobilenet_v2_0.5", "--input-size", "64", "--batch", "2",
            "--repeats", "1", "--warmup", "0", "--device", "cpu", "--threads", "1", "--out", str(tmp_path)]
    assert main(argv) == 0
    md = (tmp_path / "architecture.md").read_text()
    assert "fmnet_spatial / mobilenet_v2_0.5" in md and "| fmnet_concat | 562,200 |" in md
    with (tmp_path / "architecture.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [r["arch"] for r in rows] == ["fmnet_concat", "fmnet_spatial", "mobilenet_v2_0.5"]
    assert all(float(r["latency_cpu_median_ms"]) > 0 and int(r["flops"]) == 2 * int(r["macs"]) for r in rows)
    assert "wrote" in capsys.readouterr().out


def test_cli_bad_arch_is_one_line_and_exit_2(capsys):
    assert main(["--archs", "vgg16"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("metrics.architecture: --archs: unknown vgg16") and "\n" not in err


def test_cli_help_and_bad_values(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(["--help"])
    assert exit_info.value.code == 0 and "--repeats" in capsys.readouterr().out
    assert main(["--batch", "0"]) == 2
    assert "must be >= 1" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_bad_value_in_a_subprocess_has_no_traceback():
    bad = subprocess.run([sys.executable, "-m", "metrics.architecture", "--repeats", "0"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().count("\n") == 0


def test_cases_are_the_papers_table_i_rows_and_build_what_they_name():
    """Each case is a Table I row (same order as the paper's record) and builds the named
    backbone and fusion; params follow one rule for every case: input adapter + backbone."""
    from metrics.study.paper_record import TABLE1
    from predictor.models.backbones import TorchvisionBackbone

    assert [c.label for c in arch_mod.CASES] == list(TABLE1)
    tv = {"alexnet": "AlexNet", "resnet18": "ResNet", "mobilenet_v2_0.5": "MobileNetV2",
          "mnasnet_0.5": "MNASNet"}
    for case in arch_mod.CASES:
        model = build_model(case.arch, fusion=case.fusion, state_dim=6, input_size=64)
        assert (model.spatial is not None) == (case.fusion == "spatial"), case.label
        if case.arch in tv:
            assert isinstance(model.backbone, TorchvisionBackbone)
            assert type(model.backbone.net).__name__ == tv[case.arch], case.label
            assert not any(isinstance(m, nn.Linear) for m in model.backbone.modules())
        rule = sum(p.numel() for m in (model.input_adapter, model.backbone) for p in m.parameters())
        assert params_excluding_fusion(model) == rule, case.label
    assert len({c.label for c in arch_mod.CASES}) == len(arch_mod.CASES)


def test_default_layout_is_the_projects_channels_last_on_cpu():
    cfg = BenchConfig()
    assert cfg.layout == "project" and cfg.channels_last("cpu") and not cfg.channels_last("cuda")
    assert BenchConfig(layout="nchw").layout_name("cpu") == "NCHW"
    with pytest.raises(ValueError, match="layout"):
        BenchConfig(layout="nhwc")


@pytest.mark.slow
def test_cli_onnx_column_beside_torch(tmp_path):
    """The onnxruntime latency column and its ratio line are written beside torch's."""
    argv = ["--archs", "fmnet_spatial,mobilenet_v2_0.5", "--input-size", "64", "--batch", "2",
            "--repeats", "2", "--warmup", "1", "--device", "cpu", "--threads", "1",
            "--out", str(tmp_path)]
    assert main(argv) == 0
    md = (tmp_path / "architecture.md").read_text()
    assert "onnx b2 median (ms)" in md and "cpu b2 median (ms)" in md
    assert "- onnx (onnxruntime CPU): " in md and "- cpu (torch CPU channels-last): " in md
    with (tmp_path / "architecture.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["latency_onnx_median_ms"]) > 0 and float(r["latency_cpu_median_ms"]) > 0
               for r in rows)
    assert main(argv + ["--no-onnx"]) == 0
    md = (tmp_path / "architecture.md").read_text()
    assert "onnx b2 median" not in md and "- onnx (" not in md


@pytest.mark.parametrize("head_form", ["paper", "legacy"])
@pytest.mark.parametrize("fusion", ["concat", "spatial"])
def test_fusion_cost_is_the_head_and_the_state_join(fusion, head_form):
    """Hand counts at 64 px, state 6 (FlopCounterMode: 2 per multiply-add, biases not counted)."""
    model = build_model("fmnet", fusion=fusion, state_dim=6, input_size=64, head_form=head_form).eval()
    one = (torch.rand(1, 3, 64, 64), torch.randn(1, 6))
    params, flops, mac, ops = fusion_cost(model, *one)
    assert params == sum(p.numel() for m in model.fusion_modules() for p in m.parameters())
    hw = 4 * 4  # block 3 output at 64 px: 32 x 4 x 4
    spatial_flops = 2 * (6 * 32 * hw + 32 * 32 * hw)  # state FC, 1x1 conv
    want = {("concat", "paper"): (2 * (646 * 4096 + 4096 * 120), 5),  # cat, fc1, relu, fc2, view
            ("concat", "legacy"): (2 * (646 * 512 + 512 * 120), 5),
            ("spatial", "paper"): (spatial_flops + 2 * 640 * 120, 7),  # fc, view, relu, conv, add, fc, view
            ("spatial", "legacy"): (spatial_flops + 2 * (640 * 512 + 512 * 120), 9)}
    assert (flops, ops) == want[(fusion, head_form)]
    assert mac > 0


def test_fusion_comparison_is_computed_from_the_rows():
    rows = [ArchRow("fmnet_concat", 1, 10, 0.1, 3, {}, 100, 8, 0.1, 5),
            ArchRow("fmnet_spatial", 1, 5, 0.1, 3, {}, 10, 2, 0.2, 7)]
    assert fusion_comparison(rows).endswith("spatial cheaper in params and FLOPs: yes")
    rows[1] = ArchRow("fmnet_spatial", 1, 5, 0.1, 3, {}, 10, 9, 0.2, 7)
    assert fusion_comparison(rows).endswith(": no") and fusion_comparison(rows[:1]) is None


@pytest.mark.parametrize("head_form", ["paper", "legacy"])
@pytest.mark.slow
def test_cli_head_columns_and_head_forms(tmp_path, head_form):
    argv = ["--archs", "fmnet_concat,fmnet_spatial", "--input-size", "64", "--batch", "2",
            "--repeats", "1", "--warmup", "0", "--device", "cpu", "--threads", "1", "--no-onnx",
            "--head-form", head_form, "--out", str(tmp_path)]
    assert main(argv) == 0
    with (tmp_path / "architecture.csv").open() as f:
        rows = {r["arch"]: r for r in csv.DictReader(f)}
    for r in rows.values():
        assert r["head_form"] == head_form
        assert int(r["params_total"]) == int(r["params"]) + int(r["head_params"]) > int(r["params"])
        assert 0 < int(r["head_flops"]) < int(r["flops"]) and 0 < int(r["head_ops"]) < int(r["ops"])
    sp, cc = rows["fmnet_spatial"], rows["fmnet_concat"]
    cheaper = int(sp["head_params"]) < int(cc["head_params"]) and int(sp["head_flops"]) < int(cc["head_flops"])
    assert cheaper == (head_form == "paper")  # the paper's claim holds for its form only
    md = (tmp_path / "architecture.md").read_text()
    assert "| head form | arch |" in md and "| legacy | fmnet_spatial |" in md
    assert f"{head_form} heads, fmnet_spatial vs fmnet_concat" in md
    assert "Machine load while measuring: 1-min load average" in md and "process niceness" in md
    with pytest.raises(SystemExit) as bad:
        main(["--head-form", "wide", "--out", str(tmp_path)])
    assert bad.value.code == 2
