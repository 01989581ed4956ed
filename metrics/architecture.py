"""Architecture cost table (the columns of Chou et al. 2020, Table I): parameters, FLOPs, memory
access cost, op count and batch latency of every predictor network, measured in one process.

    python -m metrics.architecture [--batch 32] [--repeats 10] [--device cpu|cuda] [--head-form paper]
                                   [--out docs/results]

Definitions (per sample, 300 x 300 x 3 raster unless --input-size says otherwise):
- params: backbone (+ learned-colour adapter) parameters, excluding the fusion layers (trajectory
  head, spatial state branch), as the paper counts them.
- head columns: the fusion head's own cost (`fusion_cost`): the whole model's params / FLOPs /
  MAC / ops minus those of its backbone alone (input adapter + backbone, traced on the same
  raster), i.e. the state join (concat, or spatial's FC -> reshape -> 1x1 conv -> add into block
  3) and the trajectory head. `--head-form` picks the head (default "paper", predictor.models.heads);
  the page also lists FMNet's static costs in both head forms, "paper" and "legacy".
- FLOPs: `torch.utils.flop_counter.FlopCounterMode` over one full forward (raster + state, fusion
  included); it counts a multiply-add as 2 FLOPs, so MACs (multiply-adds) = FLOPs / 2.
- MAC: memory access cost = sum of the sizes of all intermediate tensors (outputs of every op of
  the traced graph, float32), in MB (1e6 bytes), via torch.fx `symbolic_trace` + `ShapeProp`.
- ops: number of call_function / call_module / call_method nodes of that traced graph.
- latency: median wall time of one forward of a `--batch` batch under `torch.inference_mode`, after
  warm-up; all architectures are timed round-robin in the same process so that background load
  hits them alike. CPU runs use `torch.set_num_threads(--threads)`.
- onnx latency: the same forward exported to ONNX (`predictor.models.onnx_export`) and run by
  onnxruntime's CPU provider with --threads intra-op threads, timed round-robin the same way (its
  column is "onnx"; skipped with --no-onnx or when onnxruntime is not installed).

Length: over 400 lines because the counters (whole model and fusion head), the round-robin timing,
the table rendering and the CLI of one results page stay together; each part is a few small
functions.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch
from torch import nn
from torch.fx import symbolic_trace
from torch.fx.passes.shape_prop import ShapeProp, TensorMetadata
from torch.utils.flop_counter import FlopCounterMode
from tqdm import tqdm

from predictor.models import MotionModel, build_model
from predictor.models.heads import HEAD_FORMS

__all__ = [
    "ArchCase",
    "CASES",
    "PAPER_FMNET",
    "BenchConfig",
    "ArchRow",
    "params_excluding_fusion",
    "fusion_cost",
    "head_form_rows",
    "count_flops",
    "graph_stats",
    "time_models",
    "measure",
    "ratio",
    "render_markdown",
    "fusion_comparison",
    "RunLoad",
    "write_results",
    "main",
]


@dataclasses.dataclass(frozen=True)
class ArchCase:
    """One row of the table: a label and the build_model arch / fusion it stands for."""

    label: str
    arch: str
    fusion: str


CASES: tuple[ArchCase, ...] = (
    ArchCase("alexnet", "alexnet", "concat"),
    ArchCase("resnet18", "resnet18", "concat"),
    ArchCase("mobilenet_v2_0.5", "mobilenet_v2_0.5", "concat"),
    ArchCase("mnasnet_0.5", "mnasnet_0.5", "concat"),
    ArchCase("fmnet_concat", "fmnet", "concat"),
    ArchCase("fmnet_spatial", "fmnet", "spatial"),
)
RATIO_NUM, RATIO_DEN = "fmnet_spatial", "mobilenet_v2_0.5"
PAPER_FMNET = {"params": 558_000, "flops": 285e6, "mac_mb": 47.0, "gpu_ratio": 0.49}
CPU_RATIO_TARGET = 0.4


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """batch: latency batch size; repeats / warmup: timed / untimed forwards per architecture;
    input_size: raster side (px); state_dim: state vector width; threads: CPU threads;
    devices: ("cpu",) and/or ("cuda",); channels_last: NHWC layout for every model alike (torch);
    onnx: also time every model under onnxruntime on the CPU (latency key "onnx");
    head_form: the fusion head of every model ("paper" | "legacy", predictor.models.heads)."""

    batch: int = 32
    repeats: int = 10
    warmup: int = 2
    input_size: int = 300
    state_dim: int = 9  # predictor.data.STATE_DIM: the features the trained models take
    threads: int = 2
    devices: tuple[str, ...] = ("cpu",)
    channels_last: bool = False
    cases: tuple[ArchCase, ...] = CASES
    onnx: bool = False
    head_form: str = "paper"

    def __post_init__(self) -> None:
        if min(self.batch, self.repeats, self.input_size, self.threads) < 1 or self.warmup < 0:
            raise ValueError("batch, repeats, input_size and threads must be >= 1, warmup >= 0")
        if self.state_dim < 0:
            raise ValueError("state_dim must be >= 0")
        bad = [d for d in self.devices if d not in ("cpu", "cuda")]
        if bad or not self.devices:
            raise ValueError(f"devices must be a non-empty subset of cpu, cuda (got {self.devices})")
        if self.head_form not in HEAD_FORMS:
            raise ValueError(f"head_form {self.head_form!r} (valid: {', '.join(HEAD_FORMS)})")


@dataclasses.dataclass(frozen=True)
class ArchRow:
    """Measured costs of one case. params excludes the fusion layers; flops / mac_mb / ops are the
    whole model's; head_* are the fusion head's own share (`fusion_cost`). runs_ms maps device ->
    ms per batch of each timed round (rounds are aligned across rows: round i of every row ran
    back to back)."""

    label: str
    params: int
    flops: int
    mac_mb: float
    ops: int
    runs_ms: dict[str, tuple[float, ...]]
    head_params: int = 0
    head_flops: int = 0
    head_mac_mb: float = 0.0
    head_ops: int = 0
    head_form: str = "paper"

    @property
    def params_total(self) -> int:
        """All parameters: backbone (params) + fusion head (head_params)."""
        return self.params + self.head_params

    @property
    def macs(self) -> int:
        """Multiply-adds = FLOPs / 2 (FlopCounterMode counts 2 per multiply-add)."""
        return self.flops // 2

    def median_ms(self, device: str) -> float | None:
        """Median ms per batch on `device`, None if not timed there."""
        runs = self.runs_ms.get(device)
        return statistics.median(runs) if runs else None

    def min_ms(self, device: str) -> float | None:
        """Fastest round on `device` (least disturbed by background load), None if not timed."""
        runs = self.runs_ms.get(device)
        return min(runs) if runs else None


def params_excluding_fusion(model: nn.Module) -> int:
    """Parameter count of `model` minus those of `model.fusion_modules()` (head, spatial branch)."""
    fusion_ids = {id(p) for m in model.fusion_modules() for p in m.parameters()}
    return sum(p.numel() for p in model.parameters() if id(p) not in fusion_ids)


class _BackboneOnly(nn.Module):
    """The raster path of a MotionModel without any fusion: input adapter + backbone, (B, C, n, n)
    -> (B, F) pooled features (what `fusion_cost` subtracts from the whole model)."""

    def __init__(self, model: MotionModel) -> None:
        super().__init__()
        self.input_adapter, self.backbone = model.input_adapter, model.backbone

    def forward(self, raster: torch.Tensor) -> torch.Tensor:
        return self.backbone(self.input_adapter(raster))


def fusion_cost(model: MotionModel, raster: torch.Tensor, state: torch.Tensor) -> tuple[int, int, int, int]:
    """(params, flops, mac_bytes, ops) of the fusion head of `model`: the whole model minus its
    backbone alone (`_BackboneOnly`) on the same raster, so the state join (concat, or the
    spatial branch and its add into block 3) and the trajectory head, nothing else."""
    whole_ops, whole_mac = graph_stats(model, raster, state)
    base = _BackboneOnly(model).eval()
    base_ops, base_mac = graph_stats(base, raster)
    flops = count_flops(model, raster, state) - count_flops(base, raster)
    params = sum(p.numel() for p in model.parameters()) - params_excluding_fusion(model)
    return params, flops, whole_mac - base_mac, whole_ops - base_ops


def count_flops(model: nn.Module, *inputs: torch.Tensor) -> int:
    """FLOPs of one forward as FlopCounterMode counts them (multiply-add = 2 FLOPs)."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(*inputs)
    return int(counter.get_total_flops())


def _tensor_bytes(meta) -> int:
    """Bytes of the tensor(s) described by an fx `tensor_meta` entry (a TensorMetadata or nesting)."""
    if isinstance(meta, TensorMetadata):
        return int(meta.shape.numel()) * torch.empty(0, dtype=meta.dtype).element_size()
    if isinstance(meta, (tuple, list)):
        return sum(_tensor_bytes(m) for m in meta)
    if isinstance(meta, dict):
        return sum(_tensor_bytes(m) for m in meta.values())
    return 0


def graph_stats(model: nn.Module, *inputs: torch.Tensor) -> tuple[int, int]:
    """(ops, mac_bytes) of the torch.fx graph of `model`: the number of call_function /
    call_module / call_method nodes and the summed size of their output tensors in bytes.

    Raises torch.fx errors for a model that cannot be symbolically traced.
    """
    graph_module = symbolic_trace(model.plain() if isinstance(model, MotionModel) else model)
    with torch.no_grad():
        ShapeProp(graph_module).propagate(*inputs)
    ops, mac = 0, 0
    for node in graph_module.graph.nodes:
        if node.op in ("call_function", "call_module", "call_method"):
            ops += 1
            mac += _tensor_bytes(node.meta.get("tensor_meta"))
    return ops, mac


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_models(
    models: dict[str, nn.Module],
    inputs: tuple[torch.Tensor, ...],
    *,
    device: str,
    repeats: int,
    warmup: int,
) -> dict[str, list[float]]:
    """Seconds of each timed forward of each model on `inputs` ({label: [round 0, round 1, ...]}),
    timed round-robin (one forward of every model per round) under inference_mode after `warmup`
    untimed rounds."""
    times: dict[str, list[float]] = {k: [] for k in models}
    with torch.inference_mode():
        for _ in range(warmup):
            for model in models.values():
                model(*inputs)
            _sync(device)
        for _ in tqdm(range(repeats), desc=f"latency {device}", unit="round", leave=False):
            for label, model in models.items():
                _sync(device)
                t0 = time.perf_counter()
                model(*inputs)
                _sync(device)
                times[label].append(time.perf_counter() - t0)
    return times


def _build(case: ArchCase, cfg: BenchConfig, head_form: str | None = None) -> nn.Module:
    return build_model(
        case.arch, fusion=case.fusion, state_dim=cfg.state_dim, input_size=cfg.input_size,
        head_form=head_form or cfg.head_form,
    ).eval()


def _static_row(label: str, model: MotionModel, one, head_form: str, runs_ms=None) -> ArchRow:
    """An ArchRow of the batch-1 costs of `model` (latency: `runs_ms`, default none)."""
    ops, mac = graph_stats(model, *one)
    hp, hf, hmac, hops = fusion_cost(model, *one)
    return ArchRow(label, params_excluding_fusion(model), count_flops(model, *one), mac / 1e6, ops,
                   dict(runs_ms or {}), hp, hf, hmac / 1e6, hops, head_form)


def head_form_rows(cfg: BenchConfig) -> list[ArchRow]:
    """Static costs (no latency) of the FMNet cases of `cfg` in every head form, paper first."""
    torch.set_num_threads(cfg.threads)
    one = _inputs(1, dataclasses.replace(cfg, channels_last=False), "cpu")
    return [_static_row(c.label, _build(c, cfg, form), one, form)
            for form in HEAD_FORMS for c in cfg.cases if c.arch == "fmnet"]


def _inputs(batch: int, cfg: BenchConfig, device: str) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    raster = torch.rand(batch, 3, cfg.input_size, cfg.input_size, generator=gen)
    state = torch.randn(batch, cfg.state_dim, generator=gen)
    if cfg.channels_last:
        raster = raster.contiguous(memory_format=torch.channels_last)
    return raster.to(device), state.to(device)


def measure(cfg: BenchConfig) -> list[ArchRow]:
    """Build every case of `cfg` and measure params, FLOPs, MAC, ops (batch 1, CPU) and latency."""
    torch.set_num_threads(cfg.threads)
    models = {c.label: _build(c, cfg) for c in cfg.cases}
    one = _inputs(1, cfg, "cpu")
    static = {label: _static_row(label, model, one, cfg.head_form) for label, model in
              tqdm(models.items(), desc="flops/mac/ops", unit="arch", leave=False)}
    latency: dict[str, dict[str, tuple[float, ...]]] = {k: {} for k in models}
    for device in cfg.devices:
        if device == "cuda":
            torch.backends.cudnn.benchmark = True
        fmt = torch.channels_last if cfg.channels_last else torch.contiguous_format
        placed = {k: m.to(device=device, memory_format=fmt) for k, m in models.items()}
        timed = time_models(
            placed, _inputs(cfg.batch, cfg, device), device=device, repeats=cfg.repeats, warmup=cfg.warmup
        )
        for k, seconds in timed.items():
            latency[k][device] = tuple(1e3 * t for t in seconds)
    if cfg.onnx:
        from predictor.models.onnx_export import OnnxModel

        inputs = _inputs(cfg.batch, dataclasses.replace(cfg, channels_last=False), "cpu")
        runners = {}
        for k, m in tqdm(models.items(), desc="onnx export", unit="arch", leave=False):
            runners[k] = OnnxModel(m.to(device="cpu", memory_format=torch.contiguous_format),
                                   threads=cfg.threads)
            runners[k].export(*inputs)
        timed = time_models(runners, inputs, device="cpu", repeats=cfg.repeats, warmup=cfg.warmup)
        for k, seconds in timed.items():
            latency[k]["onnx"] = tuple(1e3 * t for t in seconds)
    return [dataclasses.replace(row, runs_ms=latency[k]) for k, row in static.items()]


def ratio(rows: list[ArchRow], device: str, num: str = RATIO_NUM, den: str = RATIO_DEN) -> float | None:
    """Paired latency ratio num / den on `device`: the median over rounds of num's time over den's
    time in the same round (background load drifts slowly, so pairing cancels most of it).
    None if either row or the device is missing."""
    by = {r.label: r.runs_ms for r in rows}
    a, b = by.get(num, {}).get(device), by.get(den, {}).get(device)
    if not a or not b:
        return None
    return statistics.median(x / y for x, y in zip(a, b))


def _environment(cfg: BenchConfig) -> str:
    cpu = platform.processor() or platform.machine()
    parts = [f"torch {torch.__version__}", f"CPU {cpu} ({os.cpu_count()} cores), {cfg.threads} threads"]
    if "cuda" in cfg.devices:
        parts.append(f"GPU {torch.cuda.get_device_name(0)}")
    return "; ".join(parts)


def _fmt_ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _latency_keys(cfg: BenchConfig) -> list[str]:
    """Latency columns: the torch devices, then "onnx" (onnxruntime, CPU) when timed."""
    return list(cfg.devices) + (["onnx"] if cfg.onnx else [])


_STATIC_HEAD = ["arch", "params (excl. fusion)", "head params", "params total", "FLOPs (M)",
                "head FLOPs (M)", "MACs (M)", "MAC (MB)", "head MAC (MB)", "ops", "head ops"]


def _static_cells(r: ArchRow) -> list[str]:
    return [r.label, f"{r.params:,}", f"{r.head_params:,}", f"{r.params_total:,}",
            f"{r.flops / 1e6:.1f}", f"{r.head_flops / 1e6:.2f}", f"{r.macs / 1e6:.1f}",
            f"{r.mac_mb:.1f}", f"{r.head_mac_mb:.2f}", str(r.ops), str(r.head_ops)]


def fusion_comparison(rows: list[ArchRow]) -> str | None:
    """One computed line: FMNet's spatial against its concat fusion head (params, FLOPs, MAC, ops)
    and whether spatial is cheaper in params and FLOPs; None without both FMNet rows."""
    by = {r.label: r for r in rows}
    sp, cc = by.get("fmnet_spatial"), by.get("fmnet_concat")
    if sp is None or cc is None:
        return None
    cheaper = sp.head_params < cc.head_params and sp.head_flops < cc.head_flops
    return (f"{sp.head_form} heads, fmnet_spatial vs fmnet_concat fusion head: params "
            f"{sp.head_params:,} vs {cc.head_params:,} ({sp.head_params / cc.head_params:.3f}x), "
            f"FLOPs {sp.head_flops / 1e6:.2f}M vs {cc.head_flops / 1e6:.2f}M "
            f"({sp.head_flops / cc.head_flops:.3f}x), MAC {sp.head_mac_mb:.2f} vs "
            f"{cc.head_mac_mb:.2f} MB, ops {sp.head_ops} vs {cc.head_ops}; whole model FLOPs "
            f"{sp.flops / 1e6:.1f}M vs {cc.flops / 1e6:.1f}M: spatial cheaper in params and FLOPs: "
            f"{'yes' if cheaper else 'no'}")


@dataclasses.dataclass(frozen=True)
class RunLoad:
    """How loaded the machine was while measuring: 1-minute load averages (os.getloadavg) at the
    start and the end, the process niceness, and the wall time of the measurements (s)."""

    load_start: float
    load_end: float
    niceness: int
    wall_s: float

    def line(self) -> str:
        return (f"Machine load while measuring: 1-min load average {self.load_start:.2f} at the "
                f"start, {self.load_end:.2f} at the end ({os.cpu_count()} cores); process "
                f"niceness {self.niceness}; measurements took {self.wall_s:.0f} s.")


def render_markdown(rows: list[ArchRow], cfg: BenchConfig, command: str,
                    forms: list[ArchRow] | None = None, load: RunLoad | None = None) -> str:
    """The results page: the table, the fusion heads compared (`forms`: `head_form_rows`), the
    FMNet-vs-paper comparison and the latency ratio; `load` adds the machine load line."""
    devs = _latency_keys(cfg)
    head = list(_STATIC_HEAD)
    head += [f"{d} b{cfg.batch} {s} (ms)" for d in devs for s in ("median", "min")]
    lines = [
        "# Architecture cost (Chou et al. 2020, Table I columns)",
        "",
        f"Generated by `{command}`.",
        f"Environment: {_environment(cfg)}. Input {cfg.input_size}x{cfg.input_size}x3, "
        f"state_dim {cfg.state_dim}, torch layout {'channels_last' if cfg.channels_last else 'NCHW'} for all"
        f"{', onnx = onnxruntime CPU with the same threads' if cfg.onnx else ''}; "
        f"latency = median (and min) of {cfg.repeats} round-robin rounds after {cfg.warmup} warm-up rounds.",
        "FLOPs from torch.utils.flop_counter (multiply-add = 2 FLOPs); MACs = FLOPs / 2; "
        "MAC = sum of intermediate float32 tensor sizes (batch 1); ops = fx graph nodes.",
        *([load.line()] if load is not None else []),
        f"Fusion heads in the {cfg.head_form!r} form (predictor.models.heads). head columns = "
        "the fusion head's own cost: the whole model minus its backbone alone (state join + "
        "trajectory head); FLOPs, MAC and ops are whole-model totals, params excludes the head "
        "as the paper counts it, params total includes it.",
        "",
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for r in rows:
        cells = _static_cells(r) + [_fmt_ms(f(d)) for d in devs for f in (r.median_ms, r.min_ms)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Fusion heads", ""]
    line = fusion_comparison(rows)
    if line is not None:
        lines += [f"- {line}"]
    if forms:
        lines += ["", "FMNet in each head form (batch 1, same counters; no latency):", "",
                  "| head form | " + " | ".join(_STATIC_HEAD) + " |",
                  "|" + "---|" * (len(_STATIC_HEAD) + 1)]
        lines += ["| " + " | ".join([r.head_form] + _static_cells(r)) + " |" for r in forms]
        lines += [""] + [f"- {line}" for form in HEAD_FORMS
                         if (line := fusion_comparison([r for r in forms if r.head_form == form]))]
    lines += ["", "## FMNet against the paper", ""]
    fm = {r.label: r for r in rows}.get("fmnet_spatial") or {r.label: r for r in rows}.get("fmnet_concat")
    if fm is not None and cfg.input_size == 300:
        p = PAPER_FMNET
        lines += [
            f"- params {fm.params:,} vs paper 558K ({100 * (fm.params / p['params'] - 1):+.1f}%)",
            f"- FLOPs ({fm.label}, whole model) {fm.flops / 1e6:.1f}M vs paper 285M "
            f"({100 * (fm.flops / p['flops'] - 1):+.1f}%); as multiply-adds {fm.macs / 1e6:.1f}M "
            f"({100 * (fm.macs / p['flops'] - 1):+.1f}%), so the paper's figure reads as 2 x "
            f"multiply-adds; without the fusion head {(fm.flops - fm.head_flops) / 1e6:.1f}M "
            f"({100 * ((fm.flops - fm.head_flops) / p['flops'] - 1):+.1f}%)",
            f"- MAC {fm.mac_mb:.1f} MB vs paper 47 MB (the paper does not define its MAC count exactly)",
        ]
    lines += ["", f"## Latency ratio {RATIO_NUM} / {RATIO_DEN}", ""]
    for d in devs:
        rt = ratio(rows, d)
        if rt is None:
            continue
        goal = (f"paper GPU ratio {PAPER_FMNET['gpu_ratio']}" if d == "cuda"
                else f"target <= {CPU_RATIO_TARGET}")
        goal += ": met" if d != "cuda" and rt <= CPU_RATIO_TARGET else (": missed" if d != "cuda" else "")
        by = {r.label: r for r in rows}
        of_min = by[RATIO_NUM].min_ms(d) / by[RATIO_DEN].min_ms(d)
        lines.append(f"- {d}: {rt:.3f} paired median over rounds, {of_min:.3f} of the fastest rounds ({goal})")
    return "\n".join(lines) + "\n"


def write_results(rows: list[ArchRow], cfg: BenchConfig, out_dir: Path, command: str,
                  forms: list[ArchRow] | None = None, load: RunLoad | None = None) -> tuple[Path, Path]:
    """Write architecture.md and architecture.csv under `out_dir`; returns both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md, csv_path = out_dir / "architecture.md", out_dir / "architecture.csv"
    md.write_text(render_markdown(rows, cfg, command, forms, load))
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        lat_cols = [f"latency_{d}_{s}_ms" for d in _latency_keys(cfg) for s in ("median", "min")]
        w.writerow(["arch", "head_form", "params", "head_params", "params_total", "flops",
                    "head_flops", "macs", "mac_mb", "head_mac_mb", "ops", "head_ops", "batch"]
                   + lat_cols)
        for r in rows:
            lat = [f"{f(d):.3f}" if f(d) is not None else "" for d in _latency_keys(cfg)
                   for f in (r.median_ms, r.min_ms)]
            w.writerow([r.label, r.head_form, r.params, r.head_params, r.params_total, r.flops,
                        r.head_flops, r.macs, f"{r.mac_mb:.3f}", f"{r.head_mac_mb:.3f}", r.ops,
                        r.head_ops, cfg.batch] + lat)
    return md, csv_path


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.architecture",
        description="Measure params / FLOPs / MAC / ops / batch latency of every predictor network "
        "(alexnet, resnet18, mobilenet_v2_0.5, mnasnet_0.5 with concat fusion; fmnet concat and spatial), "
        "with the fusion head's own params / FLOPs / MAC / ops in separate columns, and write "
        "architecture.md + architecture.csv (the page records the machine load while measuring). "
        "Time: the static counts take seconds; latency dominates, about (warmup + repeats) x "
        "the sum of one batch of every model, torch and onnxruntime: ~10 s per round at batch 32, "
        "300 px on 2 loaded cores, so a few minutes at --repeats 5. Under other load run it with "
        "`nice -n 10` (docs/results/architecture.md).",
    )
    p.add_argument("--batch", type=int, default=32, help="latency batch size (default 32)")
    p.add_argument("--repeats", type=int, default=10, help="timed rounds per device (default 10)")
    p.add_argument("--warmup", type=int, default=2, help="untimed warm-up rounds (default 2)")
    p.add_argument("--device", choices=["cpu", "cuda"], default=None,
                   help="time on this device only (default: cpu, plus cuda when available)")
    p.add_argument("--threads", type=int, default=2, help="torch CPU threads (default 2)")
    p.add_argument("--input-size", type=int, default=300, help="raster side in px (default 300)")
    p.add_argument("--state-dim", type=int, default=9,
                   help="state vector width (default 9 = predictor.data.STATE_DIM)")
    p.add_argument("--channels-last", action="store_true",
                   help="NHWC layout for every torch model alike (faster on CPU here)")
    p.add_argument("--no-onnx", action="store_true",
                   help="skip the onnxruntime column (default: timed when onnxruntime is installed)")
    p.add_argument("--head-form", choices=list(HEAD_FORMS), default="paper",
                   help="fusion head of every timed model: paper (the paper's: concat = one "
                        "4096-wide FC hidden layer, spatial = no hidden layer) or legacy (FC 512 -> "
                        "ReLU -> FC for both, the shipped models). The page lists FMNet's static "
                        "costs in both forms either way (default paper)")
    p.add_argument("--archs", default=",".join(c.label for c in CASES),
                   help="comma-separated subset of: " + ", ".join(c.label for c in CASES))
    p.add_argument("--out", type=Path, default=Path("docs/results"), help="output folder (default docs/results)")
    return p


def _config_from_args(args: argparse.Namespace) -> BenchConfig:
    by_label = {c.label: c for c in CASES}
    labels = [s.strip() for s in args.archs.split(",") if s.strip()]
    unknown = [s for s in labels if s not in by_label]
    if unknown or not labels:
        raise ValueError(f"--archs: unknown {', '.join(unknown) or '(empty)'} (valid: {', '.join(by_label)})")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    devices = (args.device,) if args.device else ("cpu",) + (("cuda",) if torch.cuda.is_available() else ())
    return BenchConfig(
        batch=args.batch, repeats=args.repeats, warmup=args.warmup, input_size=args.input_size,
        state_dim=args.state_dim, threads=args.threads, devices=devices,
        channels_last=args.channels_last, cases=tuple(by_label[s] for s in labels),
        onnx=not args.no_onnx and _have_onnxruntime(), head_form=args.head_form,
    )


def _have_onnxruntime() -> bool:
    try:
        import onnxruntime  # noqa: F401
    except ImportError:
        return False
    return True


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; returns the exit status (2 on bad arguments, with one line on stderr)."""
    argv = sys.argv[1:] if argv is None else argv
    args = _parser().parse_args(argv)
    from sim.common.outputs import OutputError, check_out_dir, check_out_file

    try:
        cfg = _config_from_args(args)
        check_out_dir(args.out)  # before the measurements, not after them
        for name in ("architecture.md", "architecture.csv"):
            check_out_file(args.out / name, "--out")
    except (ValueError, OutputError) as e:
        print(f"metrics.architecture: {e}", file=sys.stderr)
        return 2
    load_start, t0 = os.getloadavg()[0], time.perf_counter()
    rows = measure(cfg)
    forms = head_form_rows(cfg)
    load = RunLoad(load_start, os.getloadavg()[0], os.nice(0), time.perf_counter() - t0)
    command = "python -m metrics.architecture " + " ".join(argv)
    try:
        md, csv_path = write_results(rows, cfg, args.out, command.strip(), forms, load)
    except OSError as e:
        print(f"metrics.architecture: --out {args.out}: cannot write ({e.strerror or e})",
              file=sys.stderr)
        return 1
    print(md.read_text(), end="")
    print(f"wrote {md} and {csv_path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
