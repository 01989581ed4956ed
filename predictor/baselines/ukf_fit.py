"""`python -m predictor.baselines.ukf_fit`: fit the UKF rollout's decay time constants on
validation shards.

The UKF rollout (`predictor.baselines.ukf_rollout`) rolls the tracker's CTRA model forward from
the filtered state. Its acceleration and yaw rate fade with time constants tau_a, tau_w per actor
type (`TypeDecay`); this command picks them on validation data only: for every (tau_a, tau_w) of a
grid it rolls out every sample (tracked for the 1 s history, with its whole 6 s of ground truth)
and keeps, per type, the pair with the lowest ADE (ties: the first in grid order, smaller
constants first). tau = 0 is constant velocity along the filtered heading, tau = inf the plain
CTRA rollout, so both baselines are candidates.

Writes OUT/ukf_fit.json (the grid, every candidate's ADE / DE@1s / FDE, the chosen pair, the
data it saw) and OUT/ukf_fit.md. `ukf_rollout.DECAY` holds the committed fit
(docs/results/ukf_fit.json; a test checks the two agree).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

from predictor.baselines.ukf_rollout import TypeDecay, UKFRolloutConfig, ctra_state, rollout
from sim.common.errors import one_line
from sim.types import DT_S, HORIZON, ActorType

__all__ = ["TAU_GRID_S", "FitSamples", "collect_samples", "fit", "main"]

TAU_GRID_S = (0.0, 0.1, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, float("inf"))
FIT_TYPES = (ActorType.PEDESTRIAN, ActorType.BICYCLE)


@dataclasses.dataclass(frozen=True)
class FitSamples:
    """Validation samples of one actor type: state (N, 6) float64 CTRA state at the current
    tick (`ctra_state`), vel_mps (N, 2) float64 tracked velocity, future_m (N, H, 2) float64
    true centroids at the next H ticks (world frame, metres)."""

    state: np.ndarray
    vel_mps: np.ndarray
    future_m: np.ndarray

    def __len__(self) -> int:
        return len(self.state)


def collect_samples(shard_paths, *, stride: int, progress: bool = True) -> dict:
    """{ActorType: FitSamples} over every sample of the shards on a `stride`-frame grid."""
    from tqdm import tqdm

    from sim.dataset.reader import Shard

    parts = {t: [] for t in FIT_TYPES}
    for path in tqdm(shard_paths, desc="ukf_fit shards", unit="shard", disable=not progress):
        shard = Shard.open(path)
        samples = shard.samples(FIT_TYPES, stride=stride)
        for frame in np.unique(samples["frame"]):
            ids = list(samples["actor_id"][samples["frame"] == frame])
            tracks = shard.context(int(frame)).tracks
            cols = tracks.index_of(ids)
            future, _ = shard.future(int(frame), ids)  # whole future: `samples` guarantees it
            types = tracks.actor_type[cols]
            state, vel = ctra_state(tracks, cols), tracks.vel_mps[-1, cols].astype(np.float64)
            for t in FIT_TYPES:
                m = types == int(t)
                if m.any():
                    parts[t].append((state[m], vel[m], future[m]))
    return {t: FitSamples(*(np.concatenate([p[i] for p in parts[t]]) for i in range(3)))
            for t in FIT_TYPES if parts[t]}


def _scores(pred_m: np.ndarray, future_m: np.ndarray) -> dict:
    """Mean ADE, DE@1s and FDE (m) of (N, H, 2) predictions."""
    err = np.linalg.norm(pred_m - future_m, axis=-1)  # (N, H)
    return {"ade_m": float(err.mean()), "de1_m": float(err[:, round(1.0 / DT_S) - 1].mean()),
            "fde_m": float(err[:, -1].mean())}


def fit(samples: dict) -> dict:
    """Per actor type: every grid candidate's scores, constant velocity's, and the chosen pair."""
    t_s = (np.arange(HORIZON) + 1.0) * DT_S
    out = {}
    for atype, s in samples.items():
        types = np.full(len(s), int(atype), dtype=np.int8)
        cv = s.state[:, None, :2] + s.vel_mps[:, None, :] * t_s[None, :, None]
        grid = []
        for tau_a in TAU_GRID_S:
            for tau_w in TAU_GRID_S:
                cfg = UKFRolloutConfig(decay=TypeDecay(tau_a, tau_w))
                grid.append({"accel_tau_s": tau_a, "yaw_rate_tau_s": tau_w,
                             **_scores(rollout(s.state, cfg, types), s.future_m)})
        best = min(grid, key=lambda r: r["ade_m"])  # min keeps the first of equal ADEs
        out[atype.name.lower()] = {"samples": len(s), "grid": grid, "best": best,
                                   "cv": _scores(cv, s.future_m)}
    return out


def _tau(v: float) -> str:
    return "inf" if np.isinf(v) else f"{v:g}"


def markdown(result: dict, command: str, data: dict) -> str:
    """The page: data, chosen pairs beside constant velocity, and every candidate's ADE."""
    lines = ["# UKF rollout: decay time constants fitted on validation data", "",
             f"Command: `{command}`", "",
             f"Data: {data['shards']} validation shard(s) ({', '.join(data['names'])}), samples "
             f"every {data['stride']} frames with the 1 s history tracked and 6 s of ground truth.",
             "", "| type | samples | tau_a (s) | tau_w (s) | ADE | DE@1s | FDE | cv ADE | cv DE@1s "
             "| plain CTRA ADE |", "|---|---|---|---|---|---|---|---|---|---|"]
    for name, r in result.items():
        b, cv = r["best"], r["cv"]
        plain = next(g for g in r["grid"] if np.isinf(g["accel_tau_s"]) and np.isinf(
            g["yaw_rate_tau_s"]))
        lines.append(f"| {name} | {r['samples']} | {_tau(b['accel_tau_s'])} | "
                     f"{_tau(b['yaw_rate_tau_s'])} | {b['ade_m']:.4f} | {b['de1_m']:.4f} | "
                     f"{b['fde_m']:.4f} | {cv['ade_m']:.4f} | {cv['de1_m']:.4f} | "
                     f"{plain['ade_m']:.4f} |")
    for name, r in result.items():
        lines += ["", f"## {name}: ADE (m) of every candidate (rows tau_a, columns tau_w)", "",
                  "| tau_a \\ tau_w | " + " | ".join(map(_tau, TAU_GRID_S)) + " |",
                  "|---" * (len(TAU_GRID_S) + 1) + "|"]
        for tau_a in TAU_GRID_S:
            row = [g for g in r["grid"] if g["accel_tau_s"] == tau_a]
            lines.append(f"| {_tau(tau_a)} | " + " | ".join(f"{g['ade_m']:.4f}" for g in row)
                         + " |")
    lines += ["", "tau = 0: the term is dropped at once (0 / 0: constant velocity along the "
              "filtered heading); inf: kept (the plain CTRA rollout). The DE@1s and ADE of the "
              "chosen rollout against constant velocity on test data come from `python -m "
              "metrics.evaluate` (docs/results/ukf_fit.md's numbers are validation only)."]
    return "\n".join(lines) + "\n"


def _jsonable(obj):
    """`obj` with every infinite float written as "inf" (JSON has no infinity)."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_jsonable(v) for v in obj]
    return "inf" if isinstance(obj, float) and np.isinf(obj) else obj


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m predictor.baselines.ukf_fit",
                                description=__doc__.split("\n\n")[1],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="shard folder")
    p.add_argument("--val-seeds", type=int, nargs="+", required=True,
                   help="simulation seeds of the validation shards (only these are read)")
    p.add_argument("--stride", type=int, default=10, help="frames between samples (>= 1)")
    p.add_argument("--out", type=Path, required=True, help="folder for ukf_fit.json / .md")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from sim.common.outputs import OutputError, check_out_dir, write_text_atomic
    from sim.dataset.reader import list_shards
    from sim.dataset.splits import shard_meta

    try:
        if args.stride < 1:
            raise ValueError(f"--stride must be >= 1 (got {args.stride})")
        check_out_dir(args.out)
        shards = [s for s in list_shards(args.data)
                  if int(shard_meta(s)["seed"]) in set(args.val_seeds)]
        if not shards:
            raise ValueError(f"{args.data}: no shard has a seed in --val-seeds {args.val_seeds}")
        samples = collect_samples(shards, stride=args.stride, progress=not args.no_progress)
        if not samples:
            raise ValueError(f"{args.data}: no pedestrian or bicycle sample in the shards")
    except (OutputError, ValueError, OSError) as e:
        print(f"predictor.baselines.ukf_fit: {one_line(e)}", file=sys.stderr)
        return 2
    result = fit(samples)
    data = {"shards": len(shards), "names": [s.name for s in shards], "stride": args.stride}
    command = "python -m predictor.baselines.ukf_fit " + " ".join(argv)
    write_text_atomic(args.out / "ukf_fit.json", json.dumps(_jsonable(
        {"command": command, "data": data, "tau_grid_s": list(TAU_GRID_S), "fit": result}),
        indent=2, allow_nan=False) + "\n")
    text = markdown(result, command, data)
    write_text_atomic(args.out / "ukf_fit.md", text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
