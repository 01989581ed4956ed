"""Social-LSTM training throughput: windows per second of one training epoch with every window
padded to max_neighbors + 1 agents (before: `TrainConfig(bucket=False)`) and with windows batched
by their real agent count without padding (after: `bucket=True`), measured in the same run on the
same windows, same model init and same batch size. Times are CPU time of this process
(time.process_time) with one torch thread, best of --repeats, so other load on a shared machine
inflates them less than wall time would; the ratio is the number to compare across machines.

    .venv/bin/python benchmarks/social_lstm.py                    # synthetic crowds, ETH_UCY sizes
    .venv/bin/python benchmarks/social_lstm.py --scenes DIR --pattern '*/test/*.txt'  # your files

The synthetic default: scenes of 3, 6, 12 and 24 people on average walking through a 16 m square
at 2.5 Hz (frame step 10), so that windows range from a lone walker to a full 17-agent crowd.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch

from predictor.baselines.social_lstm import (ETH_UCY, TrainConfig, load_scene_folder, new_model,
                                             train_windows, windows_from_scenes)
from predictor.baselines.social_lstm.scenes import Scene


def synthetic_scene(mean_agents: float, n_frames: int, *, seed: int) -> Scene:
    """A scene of walkers crossing a 16 m square: arrivals at a rate that keeps `mean_agents`
    present on average, 1.0-1.6 m/s, 30-60 frames each (0.4 s per frame)."""
    rng = np.random.default_rng(seed)
    rows, agent = [], 0
    life = (30, 60)
    for start in range(n_frames):
        for _ in range(rng.poisson(mean_agents / np.mean(life))):
            p, h = rng.uniform(-8, 8, 2), rng.uniform(-np.pi, np.pi)
            step = rng.uniform(1.0, 1.6) * 0.4 * np.array([np.cos(h), np.sin(h)])
            for f in range(start, min(n_frames, start + int(rng.integers(*life)))):
                rows.append((10 * f, agent, *(p + step * (f - start))))
            agent += 1
    return Scene.from_rows(np.array(rows), name=f"crowd{mean_agents:g}")


def epoch_rate(windows, settings: TrainConfig, *, repeats: int) -> float:
    """Best-of-`repeats` windows per CPU second of one epoch (fresh model each time)."""
    best = np.inf
    for _ in range(repeats):
        model = new_model(ETH_UCY, seed=0)
        t0 = time.process_time()
        train_windows(model, windows, settings, seed=0)
        best = min(best, time.process_time() - t0)
    return len(windows) / best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", help="folder of 'frame agent x y' scene files (default: synthetic)")
    p.add_argument("--pattern", default="*.txt", help="glob of scene files under --scenes")
    p.add_argument("--windows", type=int, default=1024, help="windows timed (random subset)")
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--repeats", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    scenes = (load_scene_folder(args.scenes, pattern=args.pattern) if args.scenes else
              [synthetic_scene(m, 300, seed=i) for i, m in enumerate((3, 6, 12, 24))])
    windows = windows_from_scenes(scenes, ETH_UCY, stride=1)
    if len(windows) > args.windows:
        windows = windows.take(np.sort(np.random.default_rng(0).choice(
            len(windows), args.windows, replace=False)))
    n = windows.n_agents()
    print(f"{len(windows)} windows of {ETH_UCY.seq_len} frames from {len(scenes)} scenes; agents "
          f"per window: mean {n.mean():.1f}, median {np.median(n):.0f}, max {n.max()} "
          f"(padded width {ETH_UCY.window_agents})")
    rates = {}
    for name, bucket in (("padded to max (before)", False), ("bucketed (after)", True)):
        settings = TrainConfig(epochs=1, batch_size=args.batch_size, bucket=bucket)
        rates[name] = epoch_rate(windows, settings, repeats=args.repeats)
        print(f"{name:>24}: {rates[name]:8.1f} windows/s (training, CPU time, 1 thread)")
    before, after = rates.values()
    print(f"speed-up bucketed / padded: {after / before:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
