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


def test_graph_stats_counts_ops_and_output_bytes():
    net = nn.Sequential(nn.Conv2d(3, 4, 1), nn.ReLU(), nn.Flatten())
    ops, mac = graph_stats(net, torch.rand(1, 3, 5, 5))
    assert ops == 3
    assert mac == 3 * (4 * 5 * 5) * 4  # three float32 outputs of 100 values each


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


def test_markdown_compares_fmnet_with_the_paper():
    cfg = BenchConfig(devices=("cpu",))
    rows = [
        ArchRow("mobilenet_v2_0.5", 687_680, 361_000_000, 79.4, 159, {"cpu": (100.0, 90.0)}),
        ArchRow("fmnet_spatial", 562_200, 312_600_000, 30.4, 104, {"cpu": (35.0, 30.0)}),
    ]
    text = render_markdown(rows, cfg, "python -m metrics.architecture")
    assert "| fmnet_spatial | 562,200 | 0 | 562,200 | 312.6 | 0.00 | 156.3 | 30.4 | 0.00 | 104 | 0 | 32.5 | 30.0 |" in text
    assert "vs paper 558K (+0.8%)" in text and "cpu: 0.342 paired median over rounds, 0.333 of the fastest" in text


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


def test_cli_bad_value_in_a_subprocess_has_no_traceback():
    bad = subprocess.run([sys.executable, "-m", "metrics.architecture", "--repeats", "0"],
                         capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.strip().count("\n") == 0


def test_cases_cover_the_six_rows():
    assert [c.label for c in arch_mod.CASES] == [
        "alexnet", "resnet18", "mobilenet_v2_0.5", "mnasnet_0.5", "fmnet_concat", "fmnet_spatial"]


def test_cli_onnx_column_beside_torch(tmp_path):
    """The onnxruntime latency column and its ratio line are written beside torch's."""
    argv = ["--archs", "fmnet_spatial,mobilenet_v2_0.5", "--input-size", "64", "--batch", "2",
            "--repeats", "2", "--warmup", "1", "--device", "cpu", "--threads", "1",
            "--out", str(tmp_path)]
    assert main(argv) == 0
    md = (tmp_path / "architecture.md").read_text()
    assert "onnx b2 median (ms)" in md and "cpu b2 median (ms)" in md
    assert "- onnx: " in md and "- cpu: " in md
    with (tmp_path / "architecture.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert all(float(r["latency_onnx_median_ms"]) > 0 and float(r["latency_cpu_median_ms"]) > 0
               for r in rows)
    assert main(argv + ["--no-onnx"]) == 0
    md = (tmp_path / "architecture.md").read_text()
    assert "onnx b2 median" not in md and "- onnx: " not in md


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
