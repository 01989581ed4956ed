"""How long a predictor's error on one actor persists from one call to the next, measured from a
closed-loop batch's predictions.parquet.

The sensitivity sweep's fresh noise (`degraded_oracle=noise:K`) draws a new error every 0.1 s
call; a planner that re-plans every tick averages it out. Whether that models a real predictor is
a measurement: for every (run, actor), the 6 s final displacement error (FDE) of the prediction
made at frame f and of the one made `lag_frames` later, each minus that actor's mean FDE in the
run (so actors that are simply harder do not count as persistence), and their Pearson correlation
pooled over all such pairs of a predictor. 0: a fresh error every call; near 1: the error of one
call is the error of the next. The two predictions' 6 s windows overlap (5.5 of 6 s at 0.5 s), so
a predictor that keeps missing the same manoeuvre scores high: that is the persistence a planner
re-planning every tick cannot average out.

`python -m metrics.closed_loop.error_persistence out/sens/predictions.parquet
out/batch/predictions.parquet [--lag-s 0.5]` prints the table; the sweep's page
(`sensitivity_page.write_page`) shows it for its levels and the batch it places.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from sim.types import DT_S

__all__ = ["LAG_S", "fde_lag_correlation", "table_lines", "main"]

LAG_S = 0.5  # FMNet predicts at 2 Hz: its consecutive calls are 0.5 s apart


def fde_lag_correlation(path: Path, *, lag_s: float = LAG_S) -> dict[str, tuple[float, int]]:
    """{predictor label: (correlation, pairs)} of a predictions.parquet (module docstring); nan
    for a predictor with fewer than 3 pairs or an error that does not vary (the exact oracle's).
    Raises OSError / pyarrow errors for a bad file."""
    import pyarrow.parquet as pq

    t = pq.read_table(path, columns=["run_id", "predictor", "frame", "actor_id", "fde_m"])
    cols = t.to_pydict()
    lag = int(round(lag_s / DT_S))
    tracks: dict = {}  # (predictor, run, actor) -> {frame: fde}
    for p, r, f, a, e in zip(cols["predictor"], cols["run_id"], cols["frame"], cols["actor_id"],
                             cols["fde_m"]):
        if e is not None and np.isfinite(e):
            tracks.setdefault((p, r, a), {})[int(f)] = float(e)
    pairs: dict = {}  # predictor -> ([x], [y])
    for (p, _, _), by_frame in tracks.items():
        mean = float(np.mean(list(by_frame.values())))
        xs, ys = pairs.setdefault(p, ([], []))
        for f, e in by_frame.items():
            if f + lag in by_frame:
                xs.append(e - mean)
                ys.append(by_frame[f + lag] - mean)
    out = {}
    for p, (xs, ys) in pairs.items():
        x, y = np.asarray(xs), np.asarray(ys)
        ok = len(x) >= 3 and x.std() > 0 and y.std() > 0
        out[p] = (float(np.corrcoef(x, y)[0, 1]) if ok else float("nan"), len(x))
    return out


def table_lines(results: dict[str, tuple[float, int]], *, lag_s: float = LAG_S) -> list[str]:
    """A markdown table of `fde_lag_correlation` results."""
    lines = [f"| predictor | correlation of the 6 s error {lag_s:g} s apart | pairs |",
             "|---|---|---|"]
    lines += [f"| {p} | {r:.2f} | {n} |" for p, (r, n) in results.items()]
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m metrics.closed_loop.error_persistence",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("predictions", nargs="+", type=Path,
                   help="predictions.parquet files of closed-loop batches or sweeps")
    p.add_argument("--lag-s", type=float, default=LAG_S,
                   help=f"time between the two predictions compared (s, default {LAG_S:g})")
    args = p.parse_args(argv)
    if not args.lag_s > 0:
        print(f"error: --lag-s must be > 0, got {args.lag_s}", file=sys.stderr)
        return 2
    results = {}
    for path in args.predictions:
        if not path.is_file():
            print(f"error: {path}: no such file", file=sys.stderr)
            return 2
        try:
            results.update(fde_lag_correlation(path, lag_s=args.lag_s))
        except Exception as e:  # noqa: BLE001 - a bad input file is one line, exit 2
            print(f"error: {path}: {e}", file=sys.stderr)
            return 2
    print("\n".join(table_lines(results, lag_s=args.lag_s)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
