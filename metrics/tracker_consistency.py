"""`python -m metrics.tracker_consistency`: is the tracker's UKF consistent, per actor type?

The tracker (sim.tracking.perception + sim.tracking.tracker, the settings of sim.tracking.config) is re-run in-process
over the ground truth (gt_* columns) of SUMO shards, keeping what shards do not store: each
track's covariance and each update's innovation. Per actor type it measures

- NEES of the position (2 dof): e^T P_xy^-1 e, e = tracked - true position;
- NEES of the velocity (2 dof) in the filter's own polar coordinates: e = (heading - true
  heading, speed - true speed) with the (heading, speed) block of the covariance; counted only
  where the true speed is >= `MOVING_MPS` (the direction of a standing actor's velocity is not
  defined). The world-frame form (vx, vy) with a linearised covariance is not used: its
  covariance is singular at low tracked speed (lateral variance speed^2 var(heading)), which
  turns a starting actor's ordinary heading error into NEES values of 10^3;
- NIS (3 dof): y^T S^-1 y of every update against its detection, as the UKF's update returns it.

A consistent filter has mean NEES = dof and mean NIS = 3. The 95 % band for a mean is the
chi-square band chi2(n dof) / n with n the number of *tracks* (not track-ticks): ticks of one track
are strongly correlated, so counting each track once is the conservative choice (the band of n
independent ticks would be ~10x narrower than the scatter the correlation causes). A type is
called consistent when all three means lie in their bands. Also reported: the share of values
above the per-value 97.5 % chi-square quantile (2.5 % when consistent).

Only valid tracks (>= min_updates_valid detections) enter the NEES; every update enters the NIS.
The tracker runs with the settings the shards were tracked with (meta.json's `tracker`, i.e. the
scenario's `[tracker]` table over the code's defaults; shards of one folder must agree), and
`--set FIELD=VALUE` overrides fields of those for a tuning experiment. Without --data it
generates the shards it needs (`sim.generate`, `urban_grid` seed 10, 300 s: 30k+ track-ticks per
type) into --work.

Outputs: a Markdown table on stdout (and --md), a JSON of the numbers (--json), a PNG of the
empirical CDFs against the chi-square CDFs (--png). Exit 2 with a one-line error on bad input.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from sim.common.seeds import SeedsAction
from sim.types import ActorType, wrap_angle

__all__ = ["MOVING_MPS", "Samples", "collect", "summarize", "markdown_table", "predictive_value",
           "predictive_table", "plot", "main"]

MOVING_MPS = 0.5  # velocity NEES only where the true speed is at least this
_TYPES = (ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE)
_METRICS = (("nees_pos", 2, "NEES position"), ("nees_vel", 2, "NEES velocity"),
            ("nis", 3, "NIS"))


@dataclasses.dataclass(frozen=True)
class Samples:
    """Per-value consistency statistics, each with its actor type and track label.

    For key in (nees_pos, nees_vel, nis): `values[key]` (M,) float64 (dimensionless),
    `types[key]` (M,) int8 ActorType, `tracks[key]` (M,) int64 track number (unique per
    shard and track life)."""

    values: dict
    types: dict
    tracks: dict
    kinematics: dict | None = None  # see `collect`: per valid track-tick estimates and truth


def _vel_nees(x: np.ndarray, p: np.ndarray, gt_heading: np.ndarray, gt_speed: np.ndarray):
    """(K,) velocity NEES of CTRA states x (K, 6), covariances p (K, 6, 6): the velocity in the
    filter's own polar coordinates, e = (heading - true heading wrapped, speed - true speed)."""
    e = np.stack([wrap_angle(x[:, 2] - gt_heading), x[:, 3] - gt_speed], 1)
    return np.einsum("ki,kij,kj->k", e, np.linalg.inv(p[:, 2:4, 2:4]), e)


def collect(shard_dirs, config, *, seed: int = 0, progress: bool = True) -> Samples:
    """Run `sim.tracking.tracker.Tracker(config, seed=seed + k)` over the ground truth of each shard k.

    Reads the tracker's filter (its `_ukf` x / P and track ids) after every step and wraps its
    `update` to record the innovation statistics; the tracker itself is unchanged."""
    from tqdm import tqdm

    from sim.dataset import Shard
    from sim.tracking.tracker import Tracker

    kin = {k: [] for k in ("type", "track", "frame", "accel", "yaw_rate", "gt_speed", "gt_heading")}
    vals = {k: [] for k, _, _ in _METRICS}
    typs = {k: [] for k, _, _ in _METRICS}
    trks = {k: [] for k, _, _ in _METRICS}
    next_track = 0
    for k, path in enumerate(shard_dirs):
        shard = Shard.open(path)
        trk = Tracker(config, seed=seed + k)
        ukf = trk._ukf  # read-only use: the filter's state and covariance are not in the shards
        inner_update = ukf.update
        track_no: dict[str, int] = {}

        def update(z, r, mask=None, _inner=inner_update, _trk=trk, _no=track_no):
            nis = _inner(z, r, mask)
            hit = np.isfinite(nis)
            vals["nis"].append(nis[hit])
            typs["nis"].append(_trk._types[hit].astype(np.int8))
            trks["nis"].append(np.array([_no[a] for a in _trk._ids[hit]], np.int64))
            return nis

        ukf.update = update
        for frame in tqdm(shard.frames, desc=shard.name, unit="tick", disable=not progress):
            gt = shard.ground_truth(int(frame))
            trk.step(shard.time_of(int(frame)), gt)
            for a in trk._ids:
                if a not in track_no:
                    track_no[a] = next_track
                    next_track += 1
            alive = set(trk._ids)
            for a in [a for a in track_no if a not in alive]:
                del track_no[a]  # a track that died and is reborn gets a new number
            valid = trk._n_updates >= config.min_updates_valid
            if not valid.any():
                continue
            row = {a: i for i, a in enumerate(gt.actor_ids)}
            ids = trk._ids[valid]
            g = np.array([row[a] for a in ids], np.intp)
            x, p, t = ukf.x[valid], ukf.P[valid], trk._types[valid].astype(np.int8)
            no = np.array([track_no[a] for a in ids], np.int64)
            e = x[:, :2] - gt.xy_m[g]
            vals["nees_pos"].append(np.einsum("ki,kij,kj->k", e, np.linalg.inv(p[:, :2, :2]), e))
            typs["nees_pos"].append(t)
            trks["nees_pos"].append(no)
            moving = gt.speed_mps[g] >= MOVING_MPS
            vals["nees_vel"].append(_vel_nees(x[moving], p[moving], gt.heading_rad[g][moving],
                                              gt.speed_mps[g][moving]))
            typs["nees_vel"].append(t[moving])
            trks["nees_vel"].append(no[moving])
            for name, v in (("type", t), ("track", no), ("frame", np.full(len(no), int(frame))),
                            ("accel", x[:, 4]), ("yaw_rate", x[:, 5]),
                            ("gt_speed", gt.speed_mps[g]), ("gt_heading", gt.heading_rad[g])):
                kin[name].append(v)

    def cat(d, dtype):
        return {k: np.concatenate(v).astype(dtype) if v else np.zeros(0, dtype) for k, v in d.items()}

    return Samples(cat(vals, np.float64), cat(typs, np.int8), cat(trks, np.int64),
                   {k: np.concatenate(v) if v else np.zeros(0) for k, v in kin.items()})


def predictive_value(samples: Samples, lag_ticks: int = 10) -> list[dict]:
    """Does the filter's acceleration / yaw-rate estimate predict the next `lag_ticks` ticks?

    Per type: Pearson correlation of the estimated accel with the realised mean acceleration
    (true speed change over the lag / lag) and of the estimated yaw rate with the realised mean
    yaw rate (wrapped true heading change / lag, only where the true speed is >= MOVING_MPS at
    both ends), plus the median |estimate|. A CTRA rollout extrapolates both for 6 s: with a
    correlation near 0 they add only noise to the constant-velocity part."""
    k = samples.kinematics
    if not k or k["track"].size == 0:
        return []
    order = np.lexsort((k["frame"], k["track"]))
    k = {n: v[order] for n, v in k.items()}
    code = k["track"].astype(np.int64) * 10_000_000 + k["frame"].astype(np.int64)
    j = np.searchsorted(code, code + lag_ticks)
    ok = j < code.size
    ok[ok] = code[j[ok]] == code[ok] + lag_ticks
    i, j = np.flatnonzero(ok), j[ok]
    lag_s = lag_ticks * 0.1
    acc = (k["gt_speed"][j] - k["gt_speed"][i]) / lag_s
    yaw = wrap_angle(k["gt_heading"][j] - k["gt_heading"][i]) / lag_s
    moving = (k["gt_speed"][i] >= MOVING_MPS) & (k["gt_speed"][j] >= MOVING_MPS)
    rows = []
    for t in _TYPES:
        m = k["type"][i] == t
        if m.sum() < 3:
            continue
        mm = m & moving
        rows.append({"actor_type": t.label, "n": int(m.sum()), "lag_s": lag_s,
                     "accel_corr": float(np.corrcoef(k["accel"][i][m], acc[m])[0, 1]),
                     "accel_abs_median": float(np.median(np.abs(k["accel"][i][m]))),
                     "yaw_corr": float(np.corrcoef(k["yaw_rate"][i][mm], yaw[mm])[0, 1])
                     if mm.sum() > 2 else float("nan"),
                     "yaw_abs_median": float(np.median(np.abs(k["yaw_rate"][i][m])))})
    return rows


def summarize(samples: Samples) -> list[dict]:
    """One row per actor type present: n ticks / tracks and, per metric, mean, band, share above
    the 97.5 % quantile, in_band; `consistent` when every metric's mean is in its band."""
    from scipy.stats import chi2

    rows = []
    for t in _TYPES:
        row = {"actor_type": t.label}
        ok = True
        for key, dof, _ in _METRICS:
            sel = samples.types[key] == t
            v = samples.values[key][sel]
            n_tracks = int(np.unique(samples.tracks[key][sel]).size)
            if v.size == 0:
                ok = False
                row.update({f"{key}_n": 0, f"{key}_tracks": 0})
                continue
            lo, hi = chi2.ppf([0.025, 0.975], n_tracks * dof) / n_tracks
            mean = float(v.mean())
            inside = bool(lo <= mean <= hi)
            ok &= inside
            row.update({f"{key}_n": int(v.size), f"{key}_tracks": n_tracks, f"{key}_mean": mean,
                        f"{key}_lo": float(lo), f"{key}_hi": float(hi),
                        f"{key}_median": float(np.median(v)),
                        f"{key}_above": float(np.mean(v > chi2.ppf(0.975, dof))),
                        f"{key}_in_band": inside})
        row["consistent"] = ok
        if any(row.get(f"{k}_n", 0) for k, _, _ in _METRICS):
            rows.append(row)
    return rows


def markdown_table(rows: list[dict]) -> str:
    """Markdown: per type, each metric's mean [band] (median, share above 97.5 %), n ticks/tracks."""
    head = ["type"] + [f"{name} ({dof} dof)" for _, dof, name in _METRICS] + ["consistent"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["actor_type"]]
        for key, _, _ in _METRICS:
            if not r.get(f"{key}_n"):
                cells.append("—")
                continue
            mark = "" if r[f"{key}_in_band"] else " ✗"
            cells.append(f"{r[f'{key}_mean']:.2f} [{r[f'{key}_lo']:.2f}, {r[f'{key}_hi']:.2f}]{mark}"
                         f" (median {r[f'{key}_median']:.2f}, {100 * r[f'{key}_above']:.1f} % > q97.5;"
                         f" {r[f'{key}_n']} ticks / {r[f'{key}_tracks']} tracks)")
        cells.append("yes" if r["consistent"] else "no")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def predictive_table(rows: list[dict]) -> str:
    """Markdown of `predictive_value`."""
    lines = ["| type | corr(accel estimate, next 1 s) | median abs accel estimate (m/s^2) | "
             "corr(yaw-rate estimate, next 1 s) | median abs yaw-rate estimate (rad/s) | n |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r['actor_type']} | {r['accel_corr']:+.3f} | {r['accel_abs_median']:.3f} | "
              f"{r['yaw_corr']:+.3f} | {r['yaw_abs_median']:.3f} | {r['n']} |" for r in rows]
    return "\n".join(lines) + "\n"


def plot(samples: Samples, rows: list[dict], path: Path) -> None:
    """Empirical CDF of each statistic per type against the chi-square CDF of its dof."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from scipy.stats import chi2

    fig, axes = plt.subplots(1, len(_METRICS), figsize=(4.2 * len(_METRICS), 3.6))
    for ax, (key, dof, name) in zip(axes, _METRICS):
        q = np.linspace(0, chi2.ppf(0.995, dof) * 1.5, 300)
        ax.plot(q, chi2.cdf(q, dof), "k--", label=f"chi-square {dof} dof")
        for t in _TYPES:
            v = np.sort(samples.values[key][samples.types[key] == t])
            if v.size:
                mean = v.mean()
                ax.plot(v, np.arange(1, v.size + 1) / v.size, label=f"{t.label} (mean {mean:.2f})")
        ax.set(xlim=(0, q[-1]), ylim=(0, 1), xlabel=name, ylabel="share of values <= x",
               title=f"{name}: consistent = {dof}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _parse_set(items) -> dict:
    """--set FIELD=VALUE pairs -> {field: float}; raises ValueError naming the item."""
    out = {}
    for item in items or ():
        name, sep, value = item.partition("=")
        if not sep:
            raise ValueError(f"--set {item!r}: expected FIELD=VALUE")
        try:
            out[name] = float(value)
        except ValueError:
            raise ValueError(f"--set {item!r}: {value!r} is not a number") from None
    return out


def _ensure_data(work: Path, scenario: str, seeds, duration_s: float) -> list[Path]:
    """Generate the shards (skipped where present); returns their folders."""
    from sim.dataset import list_shards

    cmd = [sys.executable, "-m", "sim.generate", "--scenario", scenario, "--seeds",
           *map(str, seeds), "--duration", str(duration_s), "--out", str(work), "--no-progress"]
    r = subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    if r.returncode:
        raise RuntimeError(f"sim.generate failed (exit {r.returncode}): "
                           + " | ".join(r.stderr.strip().splitlines()[-3:]))
    return list_shards(work)


def shards_tracker_config(shards, default):
    """The TrackerConfig the shards were tracked with (each meta.json's 'tracker'; a shard
    without one counts as `default`), so the check measures the filter their scenario runs.
    Raises ValueError naming two shards whose settings differ."""
    from sim.dataset import shard_meta
    from sim.tracking.config import TrackerConfig

    seen = {}
    for s in shards:
        meta = Path(s) / "meta.json"
        rec = shard_meta(s).get("tracker")
        if not isinstance(rec, (dict, type(None))):
            raise ValueError(f"{meta}: tracker: must be a JSON object of TrackerConfig fields")
        seen.setdefault(json.dumps(rec, sort_keys=True), (Path(s).name, rec, meta))
    if len(seen) > 1:
        (a, _, _), (b, _, _) = list(seen.values())[:2]
        raise ValueError(f"--data: shards {a} and {b} were tracked with different settings "
                         f"(meta.json 'tracker'); check them in separate folders")
    (_, rec, meta), = seen.values()
    if rec is None:
        return default
    try:
        return TrackerConfig(**rec)
    except (TypeError, ValueError) as e:
        raise ValueError(f"{meta}: tracker: {e}") from None


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m metrics.tracker_consistency", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, default=None,
                   help="folder of shards to re-track (default: generate them into --work)")
    p.add_argument("--work", type=Path, default=Path("out/tracker_consistency"),
                   help="where the generated shards go (without --data)")
    p.add_argument("--scenario", default="urban_grid", help="scenario to generate (without --data)")
    p.add_argument("--seeds", action=SeedsAction, nargs="+", default=(10,), help="seeds to generate")
    p.add_argument("--duration", type=float, default=300.0, help="seconds per generated shard")
    p.add_argument("--max-shards", type=int, default=None, help="use at most this many shards")
    p.add_argument("--set", action="append", metavar="FIELD=VALUE",
                   help="override a TrackerConfig field (repeatable), e.g. ped_jerk_std_mps3=0.5")
    p.add_argument("--seed", type=int, default=0, help="perception noise seed (shard k: seed + k)")
    p.add_argument("--md", type=Path, default=None, help="also write the table here")
    p.add_argument("--json", type=Path, default=None, help="write the numbers here")
    p.add_argument("--png", type=Path, default=None, help="write the CDF plot here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    try:
        from sim.dataset import ShardError, list_shards
        from sim.tracking.config import TRACKER_DEFAULT

        overrides = _parse_set(args.set)
        dataclasses.replace(TRACKER_DEFAULT, **overrides)  # an unknown field fails before any work
        if args.data is not None:
            if not args.data.is_dir():
                raise ValueError(f"--data: {args.data} is not a folder")
            shards = list_shards(args.data)
        else:
            shards = _ensure_data(args.work, args.scenario, args.seeds, args.duration)
        shards = shards[: args.max_shards] if args.max_shards else shards
        if not shards:
            raise ValueError(f"--data: no shards under {args.data or args.work}")
        config = dataclasses.replace(shards_tracker_config(shards, TRACKER_DEFAULT), **overrides)
        samples = collect(shards, config, seed=args.seed, progress=not args.no_progress)
        rows = summarize(samples)
        pv = predictive_value(samples)
    except (ValueError, TypeError, RuntimeError, OSError, ShardError) as e:
        print(f"metrics.tracker_consistency: {e}", file=sys.stderr)
        return 2
    text = markdown_table(rows) + "\n" + predictive_table(pv)
    print(f"shards: {', '.join(Path(s).name for s in shards)}; tracker settings: the shards' own "
          f"(meta.json 'tracker'); overrides: {args.set or 'none'}")
    print(text)
    if args.md:
        args.md.write_text(text)
    if args.json:
        args.json.write_text(json.dumps({"argv": sys.argv[1:] if argv is None else list(argv),
                                         "shards": [Path(s).name for s in shards],
                                         "config": dataclasses.asdict(config), "rows": rows,
                                         "predictive_value": pv},
                                        indent=2) + "\n")
    if args.png:
        plot(samples, rows, args.png)
    return 0


if __name__ == "__main__":
    sys.exit(main())
