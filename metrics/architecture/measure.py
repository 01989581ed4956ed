"""Measuring every architecture of Table I in one process: the cases, the bench config, the
static counts (`metrics.architecture.counting`) and the round-robin batch latency.

Latency: median wall time of one forward of a batch under `torch.inference_mode`, after
warm-up; every architecture is timed round-robin (one forward of each per round) so that
background load hits them alike. The memory layout is the one the project runs by default
(`layout="project"`: channels-last on the CPU, as `predictor.fmnet_predictor` keeps its
weights, NCHW on CUDA), the same for every model; "nchw" / "channels_last" force one.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import time

import torch
from torch import nn
from tqdm import tqdm

from metrics.architecture.counting import count_flops, fusion_cost, graph_stats, \
    params_excluding_fusion
from predictor.models import MotionModel, build_model
from predictor.models.heads import HEAD_FORMS

__all__ = ["ArchCase", "CASES", "RATIO_NUM", "RATIO_DEN", "LAYOUTS", "BenchConfig", "ArchRow",
           "RunLoad", "time_models", "head_form_rows", "measure", "ratio"]


@dataclasses.dataclass(frozen=True)
class ArchCase:
    """One row of the table: a label and the build_model arch / fusion it stands for."""

    label: str
    arch: str
    fusion: str


# Table I's rows, in its order (paper names: metrics.study.paper_record.TABLE1)
CASES: tuple[ArchCase, ...] = (
    ArchCase("alexnet", "alexnet", "concat"),
    ArchCase("resnet18", "resnet18", "concat"),
    ArchCase("mobilenet_v2_0.5", "mobilenet_v2_0.5", "concat"),
    ArchCase("mnasnet_0.5", "mnasnet_0.5", "concat"),
    ArchCase("fmnet_concat", "fmnet", "concat"),
    ArchCase("fmnet_spatial", "fmnet", "spatial"),
)
RATIO_NUM, RATIO_DEN = "fmnet_spatial", "mobilenet_v2_0.5"
LAYOUTS = ("project", "nchw", "channels_last")


@dataclasses.dataclass(frozen=True)
class BenchConfig:
    """batch: latency batch size; repeats / warmup: timed / untimed forwards per architecture;
    input_size: raster side (px); state_dim: state vector width; threads: CPU threads;
    devices: ("cpu",) and/or ("cuda",); layout: torch memory layout of every model alike
    ("project": channels-last on the CPU, NCHW on CUDA, as the project runs; "nchw";
    "channels_last"); onnx: also time every model under onnxruntime on the CPU (latency key
    "onnx"); head_form: the fusion head of every model ("paper" | "legacy").
    Raises ValueError for out-of-range values."""

    batch: int = 32
    repeats: int = 10
    warmup: int = 2
    input_size: int = 300
    state_dim: int = 9  # predictor.data.STATE_DIM: the features the trained models take
    threads: int = 2
    devices: tuple[str, ...] = ("cpu",)
    layout: str = "project"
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
        if self.layout not in LAYOUTS:
            raise ValueError(f"layout {self.layout!r} (valid: {', '.join(LAYOUTS)})")

    def channels_last(self, device: str) -> bool:
        """Whether models and inputs are channels-last on `device` ("cpu" | "cuda")."""
        return self.layout == "channels_last" or (self.layout == "project" and device == "cpu")

    def layout_name(self, device: str) -> str:
        """The layout on `device` in words: "channels-last" or "NCHW"."""
        return "channels-last" if self.channels_last(device) else "NCHW"


@dataclasses.dataclass(frozen=True)
class ArchRow:
    """Measured costs of one case. params excludes the fusion layers; flops / mac_mb / ops are the
    whole model's (mac_mb: Table I's MAC, MB = 1e6 bytes, batch 1; act_mb: its op outputs alone);
    head_* are the fusion head's own share (`fusion_cost`). runs_ms maps device -> ms per batch of
    each timed round (rounds are aligned across rows: round i of every row ran back to back)."""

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
    act_mb: float = 0.0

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


@dataclasses.dataclass(frozen=True)
class RunLoad:
    """How loaded the machine was while measuring: 1-minute load averages (os.getloadavg) at the
    start and the end, the process niceness, and the wall time of the measurements (s)."""

    load_start: float
    load_end: float
    niceness: int
    wall_s: float

    def line(self) -> str:
        """The page's load sentence, with a caveat when the load exceeded the core count."""
        cores = os.cpu_count() or 1
        caveat = (" The machine was loaded beyond its cores (other jobs running): absolute times "
                  "are inflated and noisy; the ratios pair each round's times, which ran back to "
                  "back, so slow drifts in load cancel, but not fast ones."
                  if max(self.load_start, self.load_end) > cores else "")
        return (f"Machine load while measuring: 1-min load average {self.load_start:.2f} at the "
                f"start, {self.load_end:.2f} at the end ({cores} cores); process "
                f"niceness {self.niceness}; measurements took {self.wall_s:.0f} s.{caveat}")


def _sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def time_models(models: dict[str, nn.Module], inputs: tuple[torch.Tensor, ...], *, device: str,
                repeats: int, warmup: int) -> dict[str, list[float]]:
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
    return build_model(case.arch, fusion=case.fusion, state_dim=cfg.state_dim,
                       input_size=cfg.input_size, head_form=head_form or cfg.head_form).eval()


def _static_row(label: str, model: MotionModel, one, head_form: str, runs_ms=None) -> ArchRow:
    """An ArchRow of the batch-1 costs of `model` (latency: `runs_ms`, default none)."""
    g = graph_stats(model, *one)
    hp, hf, hmac, hops = fusion_cost(model, *one)
    return ArchRow(label, params_excluding_fusion(model), count_flops(model, *one),
                   g.mac_bytes / 1e6, g.ops, dict(runs_ms or {}), hp, hf, hmac / 1e6, hops,
                   head_form, g.activation_bytes / 1e6)


def _inputs(batch: int, cfg: BenchConfig, device: str,
            channels_last: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    gen = torch.Generator().manual_seed(0)
    raster = torch.rand(batch, 3, cfg.input_size, cfg.input_size, generator=gen)
    state = torch.randn(batch, cfg.state_dim, generator=gen)
    if channels_last:
        raster = raster.contiguous(memory_format=torch.channels_last)
    return raster.to(device), state.to(device)


def head_form_rows(cfg: BenchConfig) -> list[ArchRow]:
    """Static costs (no latency) of the FMNet cases of `cfg` in every head form, paper first."""
    torch.set_num_threads(cfg.threads)
    one = _inputs(1, cfg, "cpu")
    return [_static_row(c.label, _build(c, cfg, form), one, form)
            for form in HEAD_FORMS for c in cfg.cases if c.arch == "fmnet"]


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
        cl = cfg.channels_last(device)
        fmt = torch.channels_last if cl else torch.contiguous_format
        placed = {k: m.to(device=device, memory_format=fmt) for k, m in models.items()}
        timed = time_models(placed, _inputs(cfg.batch, cfg, device, cl), device=device,
                            repeats=cfg.repeats, warmup=cfg.warmup)
        for k, seconds in timed.items():
            latency[k][device] = tuple(1e3 * t for t in seconds)
    if cfg.onnx:
        from predictor.models.onnx_export import OnnxModel

        inputs = _inputs(cfg.batch, cfg, "cpu")
        runners = {}
        for k, m in tqdm(models.items(), desc="onnx export", unit="arch", leave=False):
            runners[k] = OnnxModel(m.to(device="cpu", memory_format=torch.contiguous_format),
                                   threads=cfg.threads)
            runners[k].export(*inputs)
        timed = time_models(runners, inputs, device="cpu", repeats=cfg.repeats, warmup=cfg.warmup)
        for k, seconds in timed.items():
            latency[k]["onnx"] = tuple(1e3 * t for t in seconds)
    return [dataclasses.replace(row, runs_ms=latency[k]) for k, row in static.items()]


def ratio(rows: list[ArchRow], device: str, num: str = RATIO_NUM,
          den: str = RATIO_DEN) -> float | None:
    """Paired latency ratio num / den on `device`: the median over rounds of num's time over den's
    time in the same round (background load drifts slowly, so pairing cancels most of it).
    None if either row or the device is missing."""
    by = {r.label: r.runs_ms for r in rows}
    a, b = by.get(num, {}).get(device), by.get(den, {}).get(device)
    if not a or not b:
        return None
    return statistics.median(x / y for x, y in zip(a, b))
