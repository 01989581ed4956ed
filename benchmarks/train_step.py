"""Training samples/s of `predictor.train`'s own step per precision / memory layout, as a ratio
against fp32 NCHW measured in the same run; and two one-thread runs side by side against one
two-thread run.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/train_step.py --data DIR \
        [--configs 64:1 64:2 128:1] [--repeats 7] [--steps 10] [--cache ROOT] \
        [--side-by-side 64] [--seed 0]

Each config is SIZE:THREADS (raster side in px, torch threads). Variants: fp32 NCHW (today's
path), fp32 channels-last, bf16 NCHW, bf16 channels-last (`TrainConfig.precision` /
`channels_last`). Every variant runs `predictor.train._step` (batch to float, channels-last
copy, autocast forward, ADE loss, backward, Adam, StepLR) of a fresh FMNet-spatial model
(paper-form head, weights and batch order from `--seed`) on batches of the shards under DIR read from the raster cache
(`predictor.raster_cache`, built first where missing; PAPER at SIZE with the `cpu` study's
minimum box / light sizes) through the training sampler. The batches are read once and held,
so the timing is the step alone: data loading is the same for every variant, and from the cache
it is ~10,000 samples/s (the raster-cache row of docs/results/benchmarks.md).

Timing is interleaved for a shared machine: after one untimed pass, each repeat visits every
config and variant in turn (round robin, the order reversed on every other repeat so no variant
always runs first), `--steps` timed steps after 2 untimed ones. The table gives the median
samples/s over repeats and the median of each repeat's ratio to fp32 NCHW of the same config and
repeat (min-max over repeats in brackets). The 1-minute load average is printed at the start and
the end.

`--side-by-side SIZE`: for fp32 NCHW and bf16 channels-last, three long-lived processes hold the
same batches; each repeat times two one-thread processes stepping at once (their total: all
their samples over the span from the first start to the last end) and one two-thread process
alone, in alternating order, and prints the per-repeat ratio pair / single (median, min-max).
"""

from __future__ import annotations

import argparse
import dataclasses
import multiprocessing as mp
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

VARIANTS = (("fp32", False), ("fp32", True), ("bf16", False), ("bf16", True))
PAIR_VARIANTS = (VARIANTS[0], VARIANTS[3])  # compared as side-by-side pairs


def _name(precision: str, channels_last: bool) -> str:
    return f"{precision} {'channels-last' if channels_last else 'NCHW'}"


def _batches(cfg, root: Path, shards, n: int) -> list:
    """`n` collated uint8 batches of the shards' samples (cfg's subset), from the raster cache."""
    from torch.utils.data import DataLoader

    from predictor.data import ResumableBatchSampler
    from predictor.raster_cache import cached_dataset
    from predictor.train import raster_config_for
    from sim.types import ActorType

    ds = cached_dataset(root, shards, ActorType.from_label(cfg.actor_type), raster_config_for(cfg),
                        stride=cfg.stride, max_samples=cfg.max_samples, seed=cfg.seed,
                        progress=False)
    sampler = ResumableBatchSampler(len(ds), cfg.batch, seed=cfg.seed)
    it = iter(DataLoader(ds, batch_sampler=sampler, num_workers=0))
    return [next(it) for _ in range(n)]


def _run_of(cfg):
    """A fresh TrainRun of `cfg` (seeded weights, Adam, StepLR, a disabled grad scaler)."""
    from predictor.plateau import lr_step_size
    from predictor.train import build_run_model, raster_config_for
    from predictor.train_run import TrainRun
    from predictor.train_speed import prepare_model

    rc = raster_config_for(cfg)
    torch.manual_seed(cfg.seed)
    model = prepare_model(build_run_model(cfg, rc, int(rc.size_px)),
                          channels_last=cfg.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    step = lr_step_size(cfg.iterations, cfg.lr_decay_every, cfg.lr_decays_per_run)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step, gamma=cfg.lr_decay)
    return TrainRun(model, opt, sched, torch.amp.GradScaler("cuda", enabled=False))


def _span(run, cfg, batches, steps: int) -> tuple[float, float]:
    """(start, end) `time.perf_counter` (system-wide monotonic clock, s) of `steps` training
    steps, after 2 untimed ones."""
    from predictor.train import _step

    for k in range(2):
        _step(run, batches[k % len(batches)], "cpu", False, cfg)
    t0 = time.perf_counter()
    for k in range(steps):
        _step(run, batches[k % len(batches)], "cpu", False, cfg)
    return t0, time.perf_counter()


def _rate(run, cfg, batches, steps: int) -> float:
    """Samples/s of `steps` training steps after 2 untimed ones."""
    t0, t1 = _span(run, cfg, batches, steps)
    return steps * cfg.batch / (t1 - t0)


def _load() -> str:
    return f"{os.getloadavg()[0]:.1f}"


def _cpu_bf16() -> str:
    """The CPU's bf16 instruction flags (from /proc/cpuinfo), or 'none'."""
    try:
        flags = set(Path("/proc/cpuinfo").read_text().split())
    except OSError:
        return "unknown"
    have = [f for f in ("avx512_bf16", "amx_bf16") if f in flags]
    return ", ".join(have) or "none"


# ----------------------------------------------------------------------------- variants


def variant_table(base: dict, held: dict, configs, repeats: int, steps: int) -> list[str]:
    """Markdown rows: per config and variant, median samples/s and ratio to fp32 NCHW."""
    cfgs = {(s, t, v): dataclasses.replace(base[s], precision=v[0], channels_last=v[1])
            for s, t in configs for v in VARIANTS}
    runs = {k: (_run_of(c), c) for k, c in cfgs.items()}
    rates = {k: [] for k in runs}
    order = list(runs)
    for rep in range(-1, repeats):  # repeat -1: untimed warm-up of every variant
        for key in (order if rep % 2 == 0 else order[::-1]):
            run, cfg = runs[key]
            torch.set_num_threads(key[1])
            r = _rate(run, cfg, held[key[0]], steps if rep >= 0 else 2)
            if rep >= 0:
                rates[key].append(r)
    rows = ["| raster | threads | variant | samples/s (median) | vs fp32 NCHW, same run |",
            "| --- | --- | --- | --- | --- |"]
    for (s, t, v) in order:
        ref = rates[(s, t, VARIANTS[0])]
        ratios = [x / r for x, r in zip(rates[(s, t, v)], ref)]
        rows.append(f"| {s} px | {t} | {_name(*v)} | {statistics.median(rates[(s, t, v)]):.0f} | "
                    f"{statistics.median(ratios):.2f}x [{min(ratios):.2f}-{max(ratios):.2f}] |")
    return rows


# ----------------------------------------------------------------------------- side by side


def _worker(cfg_json: dict, root: str, shards: list, n_held: int, threads: int, conn) -> None:
    """A timing process: holds its batches and run; each message `steps` answers (t0, t1)."""
    from predictor.train_config import TrainConfig

    torch.set_num_threads(threads)
    cfg = TrainConfig.from_json(cfg_json)
    batches = _batches(cfg, Path(root), shards, n_held)
    run = _run_of(cfg)
    _span(run, cfg, batches, 2)
    conn.send("ready")
    while (steps := conn.recv()) is not None:
        conn.send(_span(run, cfg, batches, steps))


def side_by_side(base_cfg, root: Path, shards, n_held: int, repeats: int, steps: int) -> list[str]:
    """Markdown rows: two one-thread processes at once vs one two-thread process, per variant."""
    ctx = mp.get_context("spawn")
    procs, pipes = [], {}
    for v in PAIR_VARIANTS:
        cfg = dataclasses.replace(base_cfg, precision=v[0], channels_last=v[1])
        for role, threads in (("a", 1), ("b", 1), ("single", 2)):
            here, there = ctx.Pipe()
            p = ctx.Process(target=_worker, daemon=True,
                            args=(cfg.as_json(), str(root), [str(s) for s in shards], n_held,
                                  threads, there))
            p.start()
            procs.append(p)
            pipes[(v, role)] = here
    for conn in pipes.values():
        assert conn.recv() == "ready"
    pair, single = {v: [] for v in PAIR_VARIANTS}, {v: [] for v in PAIR_VARIANTS}
    batch = base_cfg.batch
    for rep in range(repeats):
        for v in PAIR_VARIANTS:
            for phase in (("pair", "single") if rep % 2 == 0 else ("single", "pair")):
                roles = ("a", "b") if phase == "pair" else ("single",)
                for r in roles:
                    pipes[(v, r)].send(steps)
                spans = [pipes[(v, r)].recv() for r in roles]
                total = len(roles) * steps * batch / (max(e for _, e in spans)
                                                      - min(s for s, _ in spans))
                (pair if phase == "pair" else single)[v].append(total)
    for conn in pipes.values():
        conn.send(None)
    for p in procs:
        p.join(timeout=30)
    rows = ["| raster | variant | 2 x 1 thread, total samples/s | 1 x 2 threads, samples/s | "
            "pair / single, same repeat |", "| --- | --- | --- | --- | --- |"]
    for v in PAIR_VARIANTS:
        ratios = [a / b for a, b in zip(pair[v], single[v])]
        rows.append(f"| {base_cfg.raster_size} px | {_name(*v)} | {statistics.median(pair[v]):.0f}"
                    f" | {statistics.median(single[v]):.0f} | {statistics.median(ratios):.2f}x "
                    f"[{min(ratios):.2f}-{max(ratios):.2f}] |")
    return rows


# ----------------------------------------------------------------------------- CLI


def _parse_size(text: str) -> int:
    """argparse type: a raster side in px, 32..1024."""
    try:
        size = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not an integer") from None
    if not 32 <= size <= 1024:
        raise argparse.ArgumentTypeError(f"{text}: size in [32, 1024]")
    return size


def _parse_config(text: str) -> tuple[int, int]:
    try:
        size, threads = (int(v) for v in text.split(":"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: want SIZE:THREADS, e.g. 64:1") from None
    if not (32 <= size <= 1024 and 1 <= threads <= 256):
        raise argparse.ArgumentTypeError(f"{text!r}: size in [32, 1024], threads in [1, 256]")
    return size, threads


def _positive(text: str) -> int:
    """argparse type: an integer >= 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text}: must be >= 1")
    return value


def _seed(text: str) -> int:
    """argparse type: a seed in 0..2**31 - 1."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not an integer") from None
    if not 0 <= value < 2**31:
        raise argparse.ArgumentTypeError(f"{text}: a seed is in 0..2147483647")
    return value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmarks/train_step.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="folder of shards (sim.generate --out)")
    p.add_argument("--actor-type", default="pedestrian", choices=["pedestrian", "bicycle", "vehicle"])
    p.add_argument("--raster", default="paper", help="raster preset")
    p.add_argument("--configs", type=_parse_config, nargs="*", default=[(64, 1), (64, 2), (128, 1)],
                   help="SIZE:THREADS pairs (raster px : torch threads); none: skip the table")
    p.add_argument("--side-by-side", type=_parse_size, default=None, metavar="SIZE",
                   help="also time 2 x 1-thread processes against 1 x 2 threads at SIZE px")
    p.add_argument("--batch", type=_positive, default=32)
    p.add_argument("--steps", type=_positive, default=10, help="timed steps per measurement")
    p.add_argument("--repeats", type=_positive, default=7,
                   help="round-robin passes (median over them)")
    p.add_argument("--held-batches", type=_positive, default=8,
                   help="distinct batches cycled through")
    p.add_argument("--stride", type=_positive, default=5, help="sample every STRIDE-th tick")
    p.add_argument("--max-samples", type=_positive, default=2000,
                   help="samples drawn (seeded) from the shards before the batches are read")
    p.add_argument("--seed", type=_seed, default=0,
                   help="training seed: model weights, the sample subset and the batch order")
    p.add_argument("--min-box-px", type=float, default=2.0, help="as the cpu study draws")
    p.add_argument("--min-tl-px", type=float, default=4.0, help="as the cpu study draws")
    p.add_argument("--cache", type=Path, default=None, help="raster cache root (default: a temp folder)")
    return p


def main(argv=None) -> int:
    p = _parser()
    a = p.parse_args(argv)
    from predictor.raster_cache import CacheError
    from predictor.train_config import TrainConfig, TrainError
    from sim.dataset import ShardError, list_shards

    try:
        shards = list_shards(a.data)
    except ShardError as e:
        p.error(f"--data: {e}")
    if not shards:
        p.error(f"--data {a.data}: no shards")
    if not a.configs and not a.side_by_side:
        p.error("nothing to time: give --configs SIZE:THREADS ... or --side-by-side SIZE")
    sizes = sorted({s for s, _ in a.configs} | ({a.side_by_side} if a.side_by_side else set()))
    try:
        base = {size: TrainConfig(data_dir=str(a.data), out_dir="-", actor_type=a.actor_type,
                                  raster=a.raster, raster_size=size, batch=a.batch,
                                  raster_min_box_px=a.min_box_px, raster_min_tl_px=a.min_tl_px,
                                  stride=a.stride, max_samples=a.max_samples, workers=0,
                                  seed=a.seed)
                for size in sizes}
    except TrainError as e:
        p.error(str(e))
    load0 = _load()
    with tempfile.TemporaryDirectory() as tmp:
        root = a.cache or Path(tmp)
        try:
            held = {s: _batches(c, root, shards, a.held_batches) for s, c in base.items()}
        except (ValueError, OSError, ShardError, CacheError) as e:
            p.error(f"--data {a.data}: {e}")
        rows = variant_table(base, held, a.configs, a.repeats, a.steps) if a.configs else []
        if a.side_by_side:
            rows += [""] + side_by_side(base[a.side_by_side], root, shards, a.held_batches,
                                        a.repeats, a.steps)
    print(f"\n{len(shards)} shard(s) under {a.data}, {a.actor_type}, FMNet spatial, preset "
          f"{a.raster}, batch {a.batch}, seed {a.seed}, {a.steps} timed steps x {a.repeats} round-robin repeats, "
          f"torch {torch.__version__}, CPU capability {torch.backends.cpu.get_cpu_capability()}, "
          f"bf16 flags: {_cpu_bf16()}, {os.cpu_count()} CPUs; 1-min load {load0} at the start, "
          f"{_load()} at the end\n")
    print("\n".join(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
