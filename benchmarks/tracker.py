"""Tracker cost per 0.1 s tick: `sim.tracking.tracker.Tracker.step` (perception + batched UKF) for N actors,
against a reference measured in the same run: filterpy's UnscentedKalmanFilter stepped once per
actor with the same model, sigma points, noise and mean/residual functions. Times are CPU time of
this process (time.process_time), best of a few runs, so other load on a shared machine inflates
them less than wall time would; the ratio is the number to compare across machines.

    .venv/bin/python benchmarks/tracker.py --actors 50 200
"""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))  # this checkout's sim

from sim.tracking import tracker as T  # noqa: E402
from sim.tracking import ukf as U  # noqa: E402
from sim.types import ActorStates, ActorType  # noqa: E402


def synthetic_frames(n: int, ticks: int, *, seed: int) -> list[tuple[float, ActorStates]]:
    """`ticks` frames of n actors (half pedestrians, a fifth bicycles, the rest vehicles)
    moving on CTRA arcs."""
    rng = np.random.default_rng(seed)
    types = rng.choice([ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE], n,
                       p=[0.5, 0.2, 0.3]).astype(np.int8)
    x = np.zeros((n, 6))
    x[:, :2] = rng.uniform(-200, 200, (n, 2))
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    x[:, 3] = np.array([1.3, 5.0, 10.0])[types] * rng.uniform(0.5, 1.5, n)
    x[:, 5] = rng.normal(0.0, 0.2, n)
    ids = np.array([f"actor{i}" for i in range(n)], dtype=object)
    length, width = np.array([0.5, 1.8, 4.5])[types], np.array([0.5, 0.6, 1.8])[types]
    frames = []
    for k in range(ticks):
        frames.append((k * 0.1, ActorStates(ids, types, x[:, :2].copy(), x[:, 2].copy(),
                                            x[:, 3].copy(), length, width)))
        x = U.motion_model(x, 0.1)
    return frames


def time_tracker(frames, *, repeats: int) -> float:
    """Best-of-`repeats` seconds per `Tracker.step`, after a 10-tick warm-up."""
    best = np.inf
    for _ in range(repeats):
        tracker = T.Tracker(T.TRACKER_DEFAULT, seed=0)
        for t_s, s in frames[:10]:
            tracker.step(t_s, s)
        t0 = time.process_time()
        for t_s, s in frames[10:]:
            tracker.step(t_s, s)
        best = min(best, (time.process_time() - t0) / (len(frames) - 10))
    return best


def time_filterpy(frames, ticks: int) -> float:
    """Seconds per tick for one filterpy UKF per actor (predict + update where detected)."""
    from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

    cfg = T.TRACKER_DEFAULT
    trk = T.Tracker(cfg, seed=0)  # borrow its Q, R, P0 tables and its perception
    q, s0 = trk._process_noise(0.1), frames[0][1]
    types = s0.actor_type.astype(int)
    filters = []
    for i, t in enumerate(types):
        f = UnscentedKalmanFilter(6, 3, 0.1, U.measurement_model, U.motion_model,
                                  MerweScaledSigmaPoints(6, cfg.ukf_alpha, cfg.ukf_beta, cfg.ukf_kappa),
                                  x_mean_fn=U.state_mean, z_mean_fn=U.meas_mean,
                                  residual_x=U.state_residual, residual_z=U.meas_residual,
                                  state_add=U.state_add)
        f.x = np.array([*s0.xy_m[i], s0.heading_rad[i], 0.0, 0.0, 0.0])
        f.P, f.Q, f.R = trk._P0[t].copy(), q[t], trk._R[t]
        filters.append(f)
    dets = [trk.perception.detect(s) for _, s in frames[1:ticks + 1]]
    t0 = time.process_time()
    for det in dets:
        for i, f in enumerate(filters):
            f.predict()
            f.update(np.array([*det.xy_m[i], det.heading_rad[i]]) if det.valid[i] else None)
    return (time.process_time() - t0) / len(dets)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--actors", type=int, nargs="+", default=[50, 200], help="actor counts to time")
    ap.add_argument("--ticks", type=int, default=200, help="ticks per timed run (default 200)")
    ap.add_argument("--ref-ticks", type=int, default=10, help="ticks for the filterpy reference")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs (default 3)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if min(args.actors) < 1 or args.ticks < 20 or args.ref_ticks < 1 or args.repeats < 1:
        print("error: --actors >= 1, --ticks >= 20, --ref-ticks >= 1, --repeats >= 1", file=sys.stderr)
        return 2
    print(f"{'actors':>6} {'Tracker.step us/tick':>21} {'filterpy loop us/tick':>22} {'speed-up':>9}")
    for n in args.actors:
        frames = synthetic_frames(n, args.ticks, seed=args.seed)
        ours = time_tracker(frames, repeats=args.repeats)
        ref = time_filterpy(frames, args.ref_ticks)
        print(f"{n:>6} {ours * 1e6:>21.0f} {ref * 1e6:>22.0f} {ref / ours:>8.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
