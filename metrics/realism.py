"""`python -m metrics.realism`: how much do the VRUs of a dataset move like real people?

The protocol of `metrics/scoring/realism_reference.json` (its `protocol` key; the features are
computed in `metrics.scoring.realism_features`) on the ground truth (gt_x / gt_y) of every shard
under --data, per actor type, per scenario (the shards' meta.json "scenario") and pooled over all
shards: tracks resampled to 0.4 s and cut at gaps, tracks of at least 20 positions; the
Jensen-Shannon divergence (bits) of speed, speed / track median, acceleration, yaw rate and the
largest turn per track against every real source of the same actor type, and their mean; the
normalised constant-velocity ADE / FDE; the share of zero-heading-change steps, of steps within
5 % of the track's median speed and of tracks with a > 60 degree step; start / stop times at 10 Hz;
and where the > 60 degree steps are: each one's position counted against the shard's map layers
(within PLACE_BUFFER_M of a polygon, the first layer of PLACES that holds it, else "elsewhere").
The real sources' own figures are printed beside them (statistics only: the provenance and the
licences of the underlying data are in the JSON's `provenance` key).

Outputs: the Markdown tables on stdout and, with --out DIR, DIR/results.md, DIR/results.json and
DIR/realism.png (histograms, real solid, simulated dashed). Exit 2 with one line on bad input.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from metrics.scoring.realism_features import (BIG_TURN_DEG, FEATURES, STEP_TICKS, TrackSet,
                                              big_turn_points, cut_tracks, js_divergence,
                                              load_reference, summarize)
from sim.common.errors import one_line
from sim.types import ActorType

__all__ = ["PLACES", "PLACE_BUFFER_M", "RealismError", "collect_tracks", "main", "markdown_tables",
           "measure", "place_areas", "plot", "turn_places"]

PLACES = ("walkingarea", "crosswalk", "sidewalk", "bike_lane", "road", "junction")
PLACE_BUFFER_M = 0.5  # a point this close to a polygon counts as on it (positions are centroids)

_FEATURE_TITLES = {"speed": "speed (m/s)", "speed_over_track_median": "speed / track median",
                   "accel": "accel (m/s²)", "yaw_rate": "yaw rate (rad/s)",
                   "max_turn_per_track": "max turn per track (deg)"}
_REAL_KEYS = {"zero_heading_share": "frac_yaw_exact0",
              "near_constant_share": "frac_nspeed_in_[0.95,1.05]",
              "big_turn_track_share": "tracks_with_turn>60deg"}


class RealismError(ValueError):
    """Bad input (no shards, a damaged shard, an unreadable reference); str() is one line."""


def collect_tracks(shard_dir: Path, types: tuple[ActorType, ...]) -> dict[int, TrackSet]:
    """{actor type: TrackSet} of the ground truth of one shard folder (every frame, so the
    10 Hz tracks keep their full rate). Raises ShardError naming a damaged file."""
    return _collect(shard_dir, types)[0]


def _collect(shard_dir: Path, types: tuple[ActorType, ...]) -> tuple[dict[int, TrackSet], dict]:
    """(collect_tracks' dict, {actor type: turn_places of its tracks}) of one shard folder."""
    from sim.dataset import Shard

    shard = Shard.open(shard_dir)
    tracks = _shard_tracks(shard, types)
    areas = place_areas(shard.hdmap)
    return tracks, {t: turn_places(areas, ts) for t, ts in tracks.items()}


def _shard_tracks(shard, types: tuple[ActorType, ...]) -> dict[int, TrackSet]:
    ids, kinds, frames, xy = [], [], [], []
    for f in shard.frames:
        g = shard.ground_truth(int(f))
        ids.append(g.actor_ids), kinds.append(g.actor_type), xy.append(g.xy_m)
        frames.append(np.full(g.num, int(f), np.int64))
    out = {int(t): TrackSet((), ()) for t in types}
    if not ids:
        return out
    ids, kinds = np.concatenate(ids).astype(str), np.concatenate(kinds)
    frames, xy = np.concatenate(frames), np.concatenate(xy)
    names, code = np.unique(ids, return_inverse=True)
    order = np.lexsort((frames, code))
    code, kinds, frames, xy = code[order], kinds[order], frames[order], xy[order]
    bounds = np.r_[0, np.flatnonzero(np.diff(code)) + 1, len(code)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        t = int(kinds[a])
        if t in out:
            out[t] = out[t] + cut_tracks(frames[a:b], xy[a:b], every=STEP_TICKS)
    return out


def place_areas(hdmap) -> dict:
    """{place: one shapely geometry} for each of PLACES that `hdmap` (sim.hdmap.HDMap) has: the
    union of the layer's polygons grown by PLACE_BUFFER_M (built once per shard)."""
    import shapely

    areas = {}
    for name in PLACES:
        layer = hdmap.layer(name)
        if layer.num:
            polys = np.array([shapely.Polygon(layer.polygon(i)) for i in range(layer.num)])
            areas[name] = shapely.union_all(shapely.buffer(shapely.make_valid(polys),
                                                           PLACE_BUFFER_M))
    return areas


def turn_places(areas: dict, tracks: TrackSet) -> dict[str, int]:
    """{place: count} of the > BIG_TURN_DEG steps of `tracks` (their 0.4 s positions) by the
    `place_areas` of a map: the first of PLACES whose area holds the step's position;
    "elsewhere" if none does."""
    import shapely

    points = [big_turn_points(p) for p in tracks.coarse]
    points = np.concatenate(points) if points else np.zeros((0, 2))
    counts = dict.fromkeys((*PLACES, "elsewhere"), 0)
    left = shapely.points(points) if len(points) else np.zeros(0, dtype=object)
    for name in PLACES:
        if not len(left) or name not in areas:
            continue
        inside = shapely.contains(areas[name], left)
        counts[name] = int(inside.sum())
        left = left[~inside]
    counts["elsewhere"] = int(len(left))
    return counts


def _sources(reference: dict, t: ActorType) -> dict:
    return {k: v for k, v in reference["sources"].items() if k.split("/")[0] == t.label}


def measure(shards: list[Path], reference: dict, *, progress: bool = False) -> list[dict]:
    """One row per (actor type, scenario) and per actor type pooled over every shard ("all"),
    for the types the reference has sources of; each row is `summarize`'s dict plus
    actor_type, data and shards. Types without tracks are left out."""
    from sim.dataset import shard_meta
    from tqdm import tqdm

    types = tuple(t for t in ActorType if _sources(reference, t))
    per_scenario: dict[str, dict[int, TrackSet]] = {}
    places: dict[str, dict[int, dict]] = {}
    count: dict[str, int] = {}
    for path in tqdm(shards, desc="shards", disable=not progress, unit="shard"):
        scenario = str(shard_meta(path)["scenario"])
        got, got_places = _collect(path, types)
        have = per_scenario.setdefault(scenario, {int(t): TrackSet((), ()) for t in types})
        where = places.setdefault(scenario, {int(t): {} for t in types})
        for t, ts in got.items():
            have[t] = have[t] + ts
            where[t] = _add_counts(where[t], got_places[t])
        count[scenario] = count.get(scenario, 0) + 1
    groups = sorted(per_scenario.items())
    if len(groups) > 1:
        pooled = {int(t): TrackSet((), ()) for t in types}
        places["all"] = {int(t): {} for t in types}
        for scenario, by_type in groups:
            pooled = {t: pooled[t] + by_type[t] for t in pooled}
            places["all"] = {t: _add_counts(places["all"][t], places[scenario][t])
                             for t in pooled}
        groups.append(("all", pooled))
        count["all"] = len(shards)
    rows = []
    for t in types:
        for scenario, by_type in groups:
            if by_type[int(t)].num:
                rows.append({"actor_type": t.label, "data": scenario, "shards": count[scenario],
                             **summarize(by_type[int(t)], _sources(reference, t)),
                             "big_turn_places": places[scenario][int(t)]})
    return rows


def _add_counts(a: dict, b: dict) -> dict:
    return {k: a.get(k, 0) + b.get(k, 0) for k in dict.fromkeys((*a, *b))}


def _f(x, digits: int = 2, pct: bool = False) -> str:
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "-"
    return f"{100 * x:.0f} %" if pct else f"{x:.{digits}f}"


def markdown_tables(rows: list[dict], reference: dict) -> str:
    """The divergence table and the kinematics table (simulated rows, then the real sources)."""
    head = ("| type | data | vs real | tracks | " + " | ".join(_FEATURE_TITLES[f] for f in FEATURES)
            + " | mean |\n|---|---|---|---:|" + "---:|" * (len(FEATURES) + 1) + "\n")
    lines = []
    for r in rows:
        for key, s in r["sources"].items():
            d = s["divergence"]
            lines.append(f"| {r['actor_type']} | {r['data']} | {key.split('/')[1]} | {r['tracks']} | "
                         + " | ".join(_f(d[f], 3) for f in FEATURES) + f" | **{_f(d['mean'], 3)}** |")
    for t in ActorType:  # real against real: the floor of "as realistic as another dataset"
        keys = sorted(_sources(reference, t))
        for i, a in enumerate(keys):
            for b in keys[i + 1:]:
                fa, fb = reference["sources"][a]["features"], reference["sources"][b]["features"]
                d = [js_divergence(fa[f]["density"], fb[f]["density"]) for f in FEATURES]
                lines.append(f"| {t.label} | real: {a.split('/')[1]} | {b.split('/')[1]} | "
                             f"{reference['sources'][a]['tracks']} | "
                             + " | ".join(_f(x, 3) for x in d) + f" | **{_f(float(np.mean(d)), 3)}** |")
    div = head + "\n".join(lines) + "\n"
    kin = ("| type | data | shards | tracks | speed median / p99 (m/s) | CV nADE | CV nFDE | "
           "CV ADE / FDE (m) | zero-heading steps | steps within 5 % of median speed | "
           f"tracks with a > {BIG_TURN_DEG:g}° step | start median (s) [n, one tick] | "
           "stop median (s) [n, one tick] |\n|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n")
    for r in rows:
        cv, sp, st, so = r["cv"], r["speed_mps"], r["start_s"], r["stop_s"]
        kin += (f"| {r['actor_type']} | {r['data']} | {r['shards']} | {r['tracks']} | "
                f"{_f(sp['median'])} / {_f(sp['p99'])} | {_f(cv['nade'], 3)} | {_f(cv['nfde'], 3)} | "
                f"{_f(cv['ade_m'])} / {_f(cv['fde_m'])} | {_f(r['zero_heading_share'], pct=True)} | "
                f"{_f(r['near_constant_share'], pct=True)} | {_f(r['big_turn_track_share'], pct=True)} | "
                f"{_f(st['median'])} [{st['n']}, {_f(st['within_one_tick'], pct=True)}] | "
                f"{_f(so['median'])} [{so['n']}, {_f(so['within_one_tick'], pct=True)}] |\n")
    for key, src in sorted(reference["sources"].items()):
        s, cv = src["summary"], src["constant_velocity"]
        kin += (f"| {key.split('/')[0]} | real: {key.split('/')[1]} | - | {src['tracks']} | "
                f"{_f(s['speed_med'])} / {_f(s['speed_p99'])} | {_f(cv['nADE'], 3)} | "
                f"{_f(cv['nFDE'], 3)} | {_f(cv['ADE'])} / {_f(cv['FDE'])} | "
                + " | ".join(_f(s[_REAL_KEYS[k]], pct=True) for k in _REAL_KEYS) + " | - | - |\n")
    cols = (*PLACES, "elsewhere")
    where = (f"| type | data | > {BIG_TURN_DEG:g}° steps | " + " | ".join(cols) + " |\n|---|---|---:|"
             + "---:|" * len(cols) + "\n")
    for r in rows:
        c = r.get("big_turn_places", {})
        n = sum(c.values())
        where += (f"| {r['actor_type']} | {r['data']} | {n} | "
                  + " | ".join(_f(c.get(k, 0) / n if n else math.nan, pct=True) for k in cols)
                  + " |\n")
    return ("Jensen-Shannon divergence (bits; 0 = same distribution, 1 = disjoint) of each feature "
            "against each real source:\n\n" + div + "\nKinematics (CV = constant velocity, 8 "
            "positions observed, 12 = 4.8 s predicted; nADE = ADE / (mean speed x 4.8 s)):\n\n"
            + kin + f"\nWhere the > {BIG_TURN_DEG:g}° steps are (each step's position against the "
            f"shard's map: within {PLACE_BUFFER_M:g} m of a polygon of the first layer that holds "
            "it, in the order of the columns):\n\n" + where)


def plot(rows: list[dict], reference: dict, path: Path) -> None:
    """One PNG: a row per actor type, a panel per feature; real sources solid, each simulated
    data set (scenario or "all") dashed, on the reference's bins."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    types = [t for t in ActorType if any(r["actor_type"] == t.label for r in rows)]
    fig, axes = plt.subplots(max(len(types), 1), len(FEATURES), squeeze=False,
                             figsize=(4 * len(FEATURES), 3.2 * max(len(types), 1)))
    for i, t in enumerate(types):
        srcs = _sources(reference, t)
        first = sorted(srcs)[0]
        for j, f in enumerate(FEATURES):
            ax = axes[i, j]
            for key, colour in zip(sorted(srcs), ("black", "grey", "silver")):
                ref = srcs[key]["features"][f]
                ax.stairs(ref["density"], ref["bin_edges"], lw=1.8, color=colour,
                          label=f"real: {key.split('/')[1]}")
            edges = srcs[first]["features"][f]["bin_edges"]
            for k, r in enumerate(r for r in rows if r["actor_type"] == t.label):
                ax.stairs(r["sources"][first]["histogram"][f], edges, ls="--", lw=1.2,
                          color=f"C{k % 10}", label=r["data"])
            ax.set_title(f"{t.label}: {_FEATURE_TITLES[f]}", fontsize=9)
            if f in ("accel", "yaw_rate"):  # their tails matter: log scale
                ax.set_yscale("log")
            if j == 0:
                ax.set_ylabel("share of values")
        axes[i, 0].legend(fontsize=6)
    fig.suptitle("Real (solid) and simulated (dashed) VRU motion, 0.4 s steps", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=80)
    plt.close(fig)


def _no_nan(value):
    """`value` with every NaN float replaced by None (strict JSON: null where nothing counted)."""
    if isinstance(value, dict):
        return {k: _no_nan(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_no_nan(v) for v in value]
    return None if isinstance(value, float) and math.isnan(value) else value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m metrics.realism", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", type=Path, required=True, help="folder of shards (any scenario / source)")
    p.add_argument("--out", type=Path, default=None,
                   help="write results.md, results.json and realism.png here (created)")
    p.add_argument("--reference", type=Path, default=None,
                   help="reference statistics JSON (default: the one shipped in metrics/scoring)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    from sim.common.outputs import OutputError, check_out_dir
    from sim.dataset import ShardError, list_shards

    args = _parser().parse_args(argv)
    try:
        reference = load_reference(args.reference) if args.reference else load_reference()
        if args.out is not None:
            check_out_dir(args.out)
        shards = list_shards(args.data)
        if not shards:
            raise RealismError(f"--data {args.data}: no shards")
        rows = measure(shards, reference, progress=not args.no_progress)
        if not rows:
            raise RealismError(f"--data {args.data}: no pedestrian or bicycle track of "
                               "20 positions (7.6 s)")
    except (RealismError, ShardError, OutputError, ValueError, OSError) as e:
        print(f"metrics.realism: {one_line(e)}", file=sys.stderr)
        return 2
    text = markdown_tables(rows, reference)
    print(text)
    if args.out is not None:
        (args.out / "results.md").write_text(f"# Realism of {args.data}\n\n{text}")
        doc = {"data": str(args.data), "shards": [p.name for p in shards],
               "protocol": reference["protocol"], "rows": rows}
        (args.out / "results.json").write_text(json.dumps(_no_nan(doc), indent=1) + "\n")
        plot(rows, reference, args.out / "realism.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
