"""Training samples/s from the raster cache vs rasterizing on the fly, same size, same run.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/raster_cache.py --data DIR [--size 64] \
        [--min-box-px 2 --min-tl-px 4] [--batches 40] [--workers 1]

Both paths go through the training DataLoader (`ResumableBatchSampler`, `--workers` loader
processes, batch 32) over the same samples of the shards under DIR (stride 5, `--max-samples`).
Two figures per path: data loading alone (batches/s x batch), and the training step with it
(FMNet spatial at the same size: forward, ADE loss, backward, Adam) on `--threads` torch threads.
The cache is built first (its build rate is printed too) in a temporary folder unless `--cache`.
Prints a table with the cache / on-the-fly ratio; the target is >= 10x (issue 11).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader


def _loader(ds, args):
    from predictor.data import ResumableBatchSampler

    sampler = ResumableBatchSampler(len(ds), args.batch, seed=0)
    return DataLoader(ds, batch_sampler=sampler, num_workers=args.workers,
                      generator=torch.Generator().manual_seed(0))


def _rate(ds, args, model=None) -> float:
    """Samples/s over args.batches batches after 2 warm-up batches (loader workers started)."""
    from predictor.data import batch_to_device
    from predictor.models.losses import ade_loss

    opt = torch.optim.Adam(model.parameters(), lr=1e-3) if model is not None else None
    it = iter(_loader(ds, args))
    t0 = None
    for k in range(args.batches + 2):
        if k == 2:
            t0 = time.perf_counter()
        b = next(it)
        if model is not None:
            b = batch_to_device(b, "cpu")
            loss = ade_loss(model(b.raster, b.state), b.target_xy_m, b.target_valid)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    dt = time.perf_counter() - t0
    del it
    return args.batches * args.batch / dt


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", type=Path, required=True, help="folder of shards (sim.generate --out)")
    p.add_argument("--actor-type", default="pedestrian", choices=["pedestrian", "bicycle", "vehicle"])
    p.add_argument("--raster", default="paper", help="raster preset")
    p.add_argument("--size", type=int, default=64, help="raster side in px (view kept)")
    p.add_argument("--min-box-px", type=float, default=0.0)
    p.add_argument("--min-tl-px", type=float, default=0.0)
    p.add_argument("--stride", type=int, default=5)
    p.add_argument("--max-samples", type=int, default=4000)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--batches", type=int, default=40, help="timed batches per measurement")
    p.add_argument("--workers", type=int, default=1, help="DataLoader workers (both paths)")
    p.add_argument("--threads", type=int, default=1, help="torch threads of the training step")
    p.add_argument("--cache", type=Path, default=None, help="cache root (default: a temp folder)")
    args = p.parse_args(argv)
    from predictor.data import STATE_DIM, RasterSampleDataset
    from predictor.models import build_model
    from predictor.raster import num_channels, training_config
    from predictor.raster_cache import cached_dataset
    from sim.dataset import list_shards
    from sim.types import HORIZON, ActorType

    torch.set_num_threads(args.threads)
    shards = list_shards(args.data)
    if not shards:
        p.exit(2, f"raster_cache.py: error: --data {args.data}: no shards\n")
    cfg = training_config(args.raster, args.size, min_box_px=args.min_box_px,
                          min_tl_px=args.min_tl_px)
    atype = ActorType.from_label(args.actor_type)
    kw = dict(stride=args.stride, max_samples=args.max_samples, seed=0)
    fly = RasterSampleDataset(shards, atype, cfg, **kw)
    with tempfile.TemporaryDirectory(dir=args.cache) as tmp:
        root = args.cache or Path(tmp)
        t0 = time.perf_counter()
        cached = cached_dataset(root / "rc", shards, atype, cfg, workers=1, progress=True, **kw)
        build_s = time.perf_counter() - t0
        torch.manual_seed(0)
        model = build_model("fmnet", fusion="spatial", in_channels=num_channels(cfg),
                            state_dim=STATE_DIM, horizon=HORIZON, input_size=args.size)
        rows = []
        for name, m in (("data loading alone", None), ("training step (FMNet fwd+bwd+Adam)", model)):
            r_fly, r_cache = _rate(fly, args, m), _rate(cached, args, m)
            rows.append((name, r_fly, r_cache))
    print(f"\nscale: {len(shards)} shard(s) under {args.data}, {args.actor_type}, preset "
          f"{args.raster} at {args.size} px ({cfg.resolution_m:.4f} m/px, min box "
          f"{args.min_box_px} px, min marker {args.min_tl_px} px), {len(fly)} samples, batch "
          f"{args.batch} x {args.batches} timed batches, {args.workers} loader worker(s), "
          f"{args.threads} torch thread(s)")
    print(f"cache build: {len(cached)} rows in {build_s:.1f} s ({len(cached) / build_s:.0f} rows/s, "
          "1 process, includes indexing the shards)\n")
    print("| path | on the fly, samples/s | cache, samples/s | cache / on the fly |")
    print("| --- | --- | --- | --- |")
    for name, a, b in rows:
        print(f"| {name} | {a:.0f} | {b:.0f} | {b / a:.1f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
