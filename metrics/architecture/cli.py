"""`python -m metrics.architecture`: measure every Table I architecture and write
architecture.md + architecture.csv (the paper's values beside ours).

    python -m metrics.architecture [--batch 32] [--repeats 10] [--device cpu|cuda]
                                   [--layout project|nchw|channels_last] [--head-form paper]
                                   [--study docs/results/study.json] [--out docs/results]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import torch

from metrics.architecture.measure import CASES, LAYOUTS, BenchConfig, RunLoad, head_form_rows, \
    measure
from metrics.architecture.page import write_results
from predictor.models.heads import HEAD_FORMS

__all__ = ["main", "study_ade"]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.architecture",
        description="Measure params / FLOPs / MAC / ops / batch latency of every predictor network "
        "(alexnet, resnet18, mobilenet_v2_0.5, mnasnet_0.5 with concat fusion; fmnet concat and "
        "spatial) and write architecture.md + architecture.csv: the paper's Table I beside ours in "
        "every column, the ratios FMNet-spatial / MNv2-0.5, computed orderings, and the fusion "
        "head's own cost (the page records the machine load while measuring). Time: the static "
        "counts take seconds; latency dominates, about (warmup + repeats) x the sum of one batch "
        "of every model, torch and onnxruntime: ~10 s per round at batch 32, 300 px on 2 loaded "
        "cores, so a few minutes at --repeats 5. Under other load run it with `nice -n 10`.",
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
    p.add_argument("--layout", choices=LAYOUTS, default="project",
                   help="torch memory layout of every model alike: project (default: the layout "
                        "the project runs, channels-last on the CPU, NCHW on CUDA), nchw, "
                        "channels_last")
    p.add_argument("--channels-last", dest="layout", action="store_const",
                   const="channels_last", help="same as --layout channels_last")
    p.add_argument("--no-onnx", action="store_true",
                   help="skip the onnxruntime column (default: timed when onnxruntime is installed)")
    p.add_argument("--head-form", choices=list(HEAD_FORMS), default="paper",
                   help="fusion head of every timed model: paper (the paper's: concat = one "
                        "4096-wide FC hidden layer, spatial = no hidden layer) or legacy (FC 512 -> "
                        "ReLU -> FC for both, the shipped models). The page lists FMNet's static "
                        "costs in both forms either way (default paper)")
    p.add_argument("--archs", default=",".join(c.label for c in CASES),
                   help="comma-separated subset of: " + ", ".join(c.label for c in CASES))
    p.add_argument("--study", type=Path, default=Path("docs/results/study.json"),
                   help="study JSON whose vehicle models give the ADE column (metrics.study; "
                        "default docs/results/study.json, skipped when absent)")
    p.add_argument("--out", type=Path, default=Path("docs/results"),
                   help="output folder (default docs/results)")
    return p


def _config_from_args(args: argparse.Namespace) -> BenchConfig:
    by_label = {c.label: c for c in CASES}
    labels = [s.strip() for s in args.archs.split(",") if s.strip()]
    unknown = [s for s in labels if s not in by_label]
    if unknown or not labels:
        raise ValueError(f"--archs: unknown {', '.join(unknown) or '(empty)'} "
                         f"(valid: {', '.join(by_label)})")
    if args.device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    devices = (args.device,) if args.device else ("cpu",) + (
        ("cuda",) if torch.cuda.is_available() else ())
    return BenchConfig(
        batch=args.batch, repeats=args.repeats, warmup=args.warmup, input_size=args.input_size,
        state_dim=args.state_dim, threads=args.threads, devices=devices, layout=args.layout,
        cases=tuple(by_label[s] for s in labels), onnx=not args.no_onnx and _have_onnxruntime(),
        head_form=args.head_form,
    )


def study_ade(path: Path) -> dict:
    """Case label -> {"ade", "ade_lo", "ade_hi"} (m) of the vehicle models of a study JSON
    (`metrics.study`'s table1); {} when the file does not exist. Raises ValueError naming the
    file when it is not a study JSON."""
    from metrics.study.run import ARCHS

    if not path.is_file():
        return {}
    try:
        table1 = json.loads(path.read_text())["table1"]
        by = {r["predictor"]: r for r in table1}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"--study {path}: not a metrics.study JSON ({type(e).__name__})") from None
    out = {}
    for label, arch, fusion in ARCHS:
        r = by.get(label)
        if r is not None:
            out[f"fmnet_{fusion}" if arch == "fmnet" else arch] = {
                k: r[k] for k in ("ade", "ade_lo", "ade_hi")}
    return out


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
        ade = study_ade(args.study)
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
    command = ("python -m metrics.architecture " + " ".join(argv)).strip()
    cfg_json = json.loads(args.study.read_text())["config"] if ade else {}
    source = (f"`{args.study.as_posix()}`, table1: preset {cfg_json.get('raster_size') or 300} "
              f"px, {cfg_json.get('vehicle_iterations', '?')} iterations" if ade else "")
    try:
        md, csv_path = write_results(rows, cfg, args.out, command, forms, load, ade, source)
    except OSError as e:
        print(f"metrics.architecture: --out {args.out}: cannot write ({e.strerror or e})",
              file=sys.stderr)
        return 1
    print(md.read_text(), end="")
    print(f"wrote {md} and {csv_path}")
    return 0
