"""Memory of the generate path over a long shard: RSS sampled while one shard is simulated,
tracked and streamed to disk (sim.generate.generate_shard, in this process, one BLAS thread as in
`python -m sim.generate`).

RSS (/proc/self/statm) is sampled every `--every` simulated seconds through generate_shard's
`on_tick` hook; the peak also counts the final flush, map and checksums (getrusage ru_maxrss).
Prints the RSS after `--warmup` simulated seconds (the reference, same run), the peak, and the
growth after warm-up per simulated hour (least-squares slope of the samples after warm-up), with
the verdict computed against the targets: peak < 1 GB, growth < 10 % of the warm-up RSS per hour.

    python benchmarks/memory.py --duration 3600          # the 1-hour shard (minutes)
    python benchmarks/memory.py --duration 600 --warmup 200   # a quick look
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

PEAK_LIMIT_MB = 1024.0
GROWTH_LIMIT = 0.10  # of the warm-up RSS, per simulated hour


def rss_mb() -> float:
    """Resident set size of this process (MB) from /proc/self/statm."""
    with open("/proc/self/statm") as f:
        pages = int(f.read().split()[1])
    return pages * os.sysconf("SC_PAGE_SIZE") / 2 ** 20


def main(argv=None) -> int:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    import numpy as np

    from sim.generate import ShardJob, generate_shard
    from sim.scenario.spec import DEFAULT_SCENARIO
    from sim.types import DT_S

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scenario", default=DEFAULT_SCENARIO, help="built-in scenario name or .toml")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--duration", type=float, default=3600.0, help="simulated seconds (default 3600)")
    p.add_argument("--warmup", type=float, default=600.0,
                   help="simulated seconds before the reference RSS (default 600; at most half "
                        "the duration)")
    p.add_argument("--every", type=float, default=10.0, help="simulated seconds between samples")
    args = p.parse_args(argv)
    if args.duration <= 0 or args.every <= 0 or args.warmup < 0:
        print("memory.py: --duration and --every must be > 0, --warmup >= 0", file=sys.stderr)
        return 2
    warmup_s = min(args.warmup, args.duration / 2)
    every = max(1, int(round(args.every / DT_S)))
    import pyarrow as pa

    samples: list[tuple[float, float]] = []  # (simulated s, RSS MB)
    arrow_mb: list[float] = []  # bytes held by Arrow's memory pool (MB) at each sample

    def on_tick(k: int) -> None:
        if k % every == 0:
            samples.append((k * DT_S, rss_mb()))
            arrow_mb.append(pa.total_allocated_bytes() / 2 ** 20)

    start_rss = rss_mb()
    with tempfile.TemporaryDirectory(prefix="vru-mem-") as tmp:
        t0 = time.perf_counter()
        summary = generate_shard(ShardJob(args.scenario, args.seed, args.duration, Path(tmp),
                                          progress=sys.stderr.isatty()), on_tick=on_tick)
        wall = time.perf_counter() - t0
        size_mb = sum(f.stat().st_size for f in (Path(tmp) / summary.name).iterdir()) / 2 ** 20
    peak = max(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
               max(r for _, r in samples))
    t = np.array([s for s, _ in samples])
    r = np.array([m for _, m in samples])
    after = t >= warmup_s
    warm = float(r[after][0])
    slope_h = float(np.polyfit(t[after], r[after], 1)[0] * 3600.0) if after.sum() >= 2 else 0.0
    print(f"scenario {args.scenario}, seed {args.seed}, {args.duration:.0f} simulated s "
          f"({summary.ticks} ticks), {wall:.0f} s wall, shard {size_mb:.1f} MB on disk, "
          f"{sum(summary.actors.values())} actors")
    print(f"RSS before the run {start_rss:7.1f} MB")
    marks = np.linspace(0, len(t) - 1, min(len(t), 11)).round().astype(int)
    print("RSS by simulated time: " + ", ".join(f"{t[i]:.0f} s {r[i]:.0f} MB" for i in marks))
    print(f"Arrow pool ({pa.default_memory_pool().backend_name}) at the same times: "
          + ", ".join(f"{arrow_mb[i]:.0f}" for i in marks) + " MB")
    print(f"RSS after warm-up ({warmup_s:.0f} s) {warm:7.1f} MB   (reference)")
    print(f"RSS at the end           {r[-1]:7.1f} MB   ({r[-1] - warm:+.1f} MB since warm-up)")
    print(f"peak RSS                 {peak:7.1f} MB   (target < {PEAK_LIMIT_MB:.0f} MB: "
          f"{'met' if peak < PEAK_LIMIT_MB else 'MISSED'})")
    ratio = slope_h / warm
    print(f"growth after warm-up     {slope_h:+7.1f} MB per simulated hour = {ratio:+.3f} x the "
          f"warm-up RSS (target < {GROWTH_LIMIT:.2f}: {'met' if ratio < GROWTH_LIMIT else 'MISSED'})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
