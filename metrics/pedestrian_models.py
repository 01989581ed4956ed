"""`python -m metrics.pedestrian_models`: SUMO's striping pedestrians against JuPedSim, measured.

Simulates the same scenario with both pedestrian models (`zebra` and `zebra_jupedsim` by
default: identical network and demand, only `[sumo] pedestrian_model` differs) through
`sim.generate`, then compares the true motion (gt_* columns) of the VRUs of each. Every actor is
sampled once per second while it moves (true speed >= MOVING_MPS):

- speed_mps: its true speed;
- heading_rate_dps: mean |heading change| per second over the next second (wrapped);
- path_dev_m: the path spread, the distance of its position from the straight chord between
  its positions 2 s before and 2 s after (0 on a straight walk; stripes give straight walks
  with sudden sideways jumps, continuous 2-D walking gives gentle curves);
- nearest_ped_m: distance to the nearest other pedestrian, when one is within 10 m.

For each statistic and type: the mean under each model with a 95 % interval resampling actors
(metrics.scoring.displacement.cluster_bootstrap_ci), and the difference JuPedSim - striping with a 95 %
interval from resampling actors of both runs independently (two_sample_cluster_ci) (the two runs share no actors, so
no pairing); the reading "higher" / "lower" / "no difference at 95 %" is computed from it.

    python -m metrics.pedestrian_models --seeds 0 1 --duration 300 --work out/pedmodels \\
        --md docs/results/pedestrian_models.md --png docs/results/pedestrian_models.png
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

import numpy as np

from metrics.scoring.bootstrap import (actor_keys, cluster_bootstrap_ci, interval_reading,
                                       two_sample_cluster_ci)
from sim.common.errors import one_line
from sim.common.seeds import SeedsAction
from sim.common.outputs import OutputError, check_out_file, write_text_atomic
from sim.types import wrap_angle

__all__ = ["MOVING_MPS", "STATS", "motion_samples", "compare", "main"]

MOVING_MPS = 0.2
STATS = ("speed_mps", "heading_rate_dps", "path_dev_m", "nearest_ped_m")
_TYPES = ("pedestrian", "bicycle")
_EVERY = 10   # ticks: one sample per second
_CHORD = 20   # ticks: +-2 s chord for the path spread
_NEAR_M = 10.0


def motion_samples(tracks) -> dict[str, dict[str, np.ndarray]]:
    """{actor type: {stat: (N,) values, "actor": (N,) ids}} from a tracks table (pandas, the
    columns frame, actor_id, actor_type, gt_x, gt_y, gt_heading, gt_speed); nan where a statistic
    is undefined for a sample (no chord, no pedestrian near)."""
    out: dict[str, dict[str, list]] = {t: {k: [] for k in (*STATS, "actor")} for t in _TYPES}
    peds = tracks[tracks.actor_type == "pedestrian"]
    ped_xy, ped_id = {}, {}
    for f, g in peds.groupby("frame"):
        ped_xy[f], ped_id[f] = g[["gt_x", "gt_y"]].to_numpy(), g["actor_id"].to_numpy()
    for (atype, aid), g in tracks[tracks.actor_type.isin(_TYPES)].groupby(["actor_type", "actor_id"]):
        g = g.sort_values("frame")
        frame = g.frame.to_numpy()
        if len(frame) < 2 * _CHORD + 1 or np.any(np.diff(frame) != 1):
            continue  # a gap (teleport) would fake a jump: skip the actor
        xy = g[["gt_x", "gt_y"]].to_numpy()
        head = g.gt_heading.to_numpy(np.float64)
        speed = g.gt_speed.to_numpy(np.float64)
        for i in range(_CHORD, len(frame) - _CHORD, _EVERY):
            if speed[i] < MOVING_MPS:
                continue
            d = wrap_angle(np.diff(head[i:i + _EVERY + 1]))
            a, b, p = xy[i - _CHORD], xy[i + _CHORD], xy[i]
            chord = np.linalg.norm(b - a)
            u, w = b - a, p - a
            dev = abs(u[0] * w[1] - u[1] * w[0]) / chord if chord > 0.5 else np.nan
            near = np.nan
            f = frame[i]
            if f in ped_xy:
                others = ped_xy[f][ped_id[f] != aid]
                if len(others):
                    m = float(np.min(np.linalg.norm(others - p, axis=1)))
                    near = m if m <= _NEAR_M else np.nan
            row = out[atype]
            row["speed_mps"].append(speed[i])
            row["heading_rate_dps"].append(float(np.degrees(np.abs(d).sum())))
            row["path_dev_m"].append(dev)
            row["nearest_ped_m"].append(near)
            row["actor"].append(str(aid))
    return {t: {k: np.asarray(v, dtype=object if k == "actor" else np.float64)
                for k, v in cols.items()} for t, cols in out.items()}


def compare(samples: dict[str, dict], *, seed: int = 0) -> list[dict]:
    """Rows (type, stat, n and mean [ci] per model, difference [ci], reading) for the two
    models of `samples` = {"striping": motion_samples(...), "jupedsim": ...}."""
    rows = []
    for atype in _TYPES:
        for stat in STATS:
            if atype == "bicycle" and stat == "nearest_ped_m":
                continue
            row = {"type": atype, "stat": stat}
            side = {}
            for model in ("striping", "jupedsim"):
                s = samples[model][atype]
                keep = np.isfinite(s[stat])
                v, c = s[stat][keep], s["actor"][keep]
                side[model] = (v, c)
                row[model] = (len(v), len(set(c)), float(v.mean()) if len(v) else np.nan,
                              cluster_bootstrap_ci(v, c, seed=seed))
            (va, ca), (vb, cb) = side["striping"], side["jupedsim"]
            if len(va) and len(vb):
                lo, hi = two_sample_cluster_ci(va, ca, vb, cb, seed=seed)
                row["diff"] = (float(vb.mean() - va.mean()), (lo, hi))
                row["reading"] = interval_reading(lo, hi, "JuPedSim")
            else:
                row["diff"], row["reading"] = (np.nan, (np.nan, np.nan)), "no samples"
            rows.append(row)
    return rows


def _markdown(rows: list[dict], argv: list[str], scale: str) -> str:
    lines = ["# Pedestrian models: SUMO striping vs JuPedSim", "",
             "Made by `python -m metrics.pedestrian_models " + " ".join(argv) + "`; " + scale,
             "(module docstring: what each statistic is). Intervals: 95 %, resampling actors.", "",
             "| type | statistic | striping: n samples (actors), mean [95 %] | JuPedSim: n samples "
             "(actors), mean [95 %] | JuPedSim - striping [95 %] | reading |",
             "|---|---|---|---|---|---|"]
    for r in rows:
        cells = []
        for m in ("striping", "jupedsim"):
            n, na, mean, (lo, hi) = r[m]
            cells.append(f"{n} ({na}), {mean:.3f} [{lo:.3f}, {hi:.3f}]")
        d, (lo, hi) = r["diff"]
        lines.append(f"| {r['type']} | {r['stat']} | {cells[0]} | {cells[1]} | "
                     f"{d:+.3f} [{lo:+.3f}, {hi:+.3f}] | {r['reading']} |")
    return "\n".join(lines) + "\n"


def _plot(samples: dict, png: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(13, 3.6))
    for ax, stat, hi in zip(axes, STATS[:3], (2.5, 90.0, 1.0)):
        bins = np.linspace(0, hi, 41)
        for model, colour in (("striping", "tab:blue"), ("jupedsim", "tab:orange")):
            v = samples[model]["pedestrian"][stat]
            v = v[np.isfinite(v)]
            ax.hist(np.clip(v, 0, hi), bins=bins, density=True, histtype="step", lw=1.8,
                    color=colour, label=f"{model} (n={len(v)})")
        ax.set_xlabel(stat + (" (last bin: >= %g)" % hi))
        ax.set_ylabel("density (log)")
        ax.set_yscale("log")
        ax.legend(fontsize=8)
    fig.suptitle("pedestrians, one sample per moving actor-second")
    fig.tight_layout()
    fig.savefig(png, dpi=110)
    plt.close(fig)


def _generate(scenario: str, seeds, duration: float, work: Path) -> list[Path]:
    cmd = [sys.executable, "-m", "sim.generate", "--scenario", scenario, "--seeds",
           *map(str, seeds), "--duration", str(duration), "--out", str(work), "--no-progress",
           "--workers", "1"]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"sim.generate --scenario {scenario} failed: "
                           f"{(r.stderr.strip().splitlines() or ['?'])[-1]}")
    from sim.dataset import list_shards

    return [p for p in list_shards(work) if p.name.rsplit("_s", 1)[0] == scenario
            and int(p.name.rsplit("_s", 1)[1]) in set(seeds)]


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m metrics.pedestrian_models", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--striping", default="zebra", help="scenario with striping pedestrians")
    p.add_argument("--jupedsim", default="zebra_jupedsim", help="the same with JuPedSim")
    p.add_argument("--seeds", action=SeedsAction, nargs="+", default=(0, 1))
    p.add_argument("--duration", type=float, default=300.0, help="simulated s per shard")
    p.add_argument("--work", type=Path, required=True, help="folder for the shards (reused)")
    p.add_argument("--md", type=Path, default=None, help="write the table here too")
    p.add_argument("--png", type=Path, default=None, help="histograms of the pedestrian stats")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    args = p.parse_args(argv)
    try:
        for f in (args.md, args.png):
            if f is not None:
                check_out_file(f)
    except OutputError as e:
        print(f"metrics.pedestrian_models: {e}", file=sys.stderr)
        return 2
    import pandas as pd

    cols = ["frame", "actor_id", "actor_type", "gt_x", "gt_y", "gt_heading", "gt_speed"]
    samples = {}
    try:
        for model, scenario in (("striping", args.striping), ("jupedsim", args.jupedsim)):
            parts = [motion_samples(pd.read_parquet(s / "tracks.parquet", columns=cols))
                     for s in _generate(scenario, args.seeds, args.duration, args.work)]
            samples[model] = {t: {k: np.concatenate([pt[t][k] for pt in parts]) for k in
                                  (*STATS, "actor")} for t in _TYPES}
            for t in _TYPES:  # actor ids repeat across seeds: make them distinct clusters
                samples[model][t]["actor"] = np.concatenate(
                    [actor_keys([f"s{i}"] * len(pt[t]["actor"]), pt[t]["actor"].astype(str))
                     for i, pt in enumerate(parts)])
    except (RuntimeError, OSError, ValueError) as e:
        print(f"metrics.pedestrian_models: {one_line(e)}", file=sys.stderr)
        return 1
    scale = (f"scenarios `{args.striping}` / `{args.jupedsim}`, seeds "
             f"{', '.join(map(str, args.seeds))}, {args.duration:g} s each")
    md = _markdown(compare(samples, seed=args.seed), argv, scale)
    print(md)
    if args.md:
        write_text_atomic(args.md, md)
    if args.png:
        _plot(samples, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
