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
    import pyarrow as pa
    import pyarrow.compute as pc
    import pyarrow.parquet as pq

    t = pq.read_table(path, columns=["run_id", "predictor", "frame", "actor_id", "fde_m"])
    fde = t.column("fde_m").to_numpy(zero_copy_only=False).astype(float)
    keep = np.isfinite(fde)
    t = t.filter(pa.array(keep))
    fde = fde[keep]
    pred = t.column("predictor").to_numpy(zero_copy_only=False)
    order = list(dict.fromkeys(pred.tolist()))  # the file's order of the predictors
    frame = t.column("frame").to_numpy(zero_copy_only=False).astype(np.int64)
    names = pc.binary_join_element_wise(t.column("predictor"), t.column("run_id"),
                                        pc.cast(t.column("actor_id"), pa.string()), "\0")
    _, track = np.unique(names.to_numpy(zero_copy_only=False), return_inverse=True)
    lag = int(round(lag_s / DT_S))
    lo = int(frame.min()) if frame.size else 0
    key = track.astype(np.int64) * (int(frame.max(initial=0)) - lo + lag + 1) + (frame - lo)
    # one value per (track, frame), the file's last, as a dict keyed by frame would keep
    last = key.size - 1 - np.unique(key[::-1], return_index=True)[1]  # sorted by key
    key, track, fde, pred = key[last], track[last], fde[last], pred[last]
    mean = np.bincount(track, fde) / np.bincount(track)
    at = np.searchsorted(key, key + lag)
    hit = at < key.size
    hit[hit] = key[at[hit]] == key[hit] + lag
    x, y = fde[hit] - mean[track[hit]], fde[at[hit]] - mean[track[hit]]
    out = {}
    for p in order:
        xs, ys = x[pred[hit] == p], y[pred[hit] == p]
        ok = len(xs) >= 3 and xs.std() > 0 and ys.std() > 0
        out[p] = (float(np.corrcoef(xs, ys)[0, 1]) if ok else float("nan"), len(xs))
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
