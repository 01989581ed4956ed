"""Context subsets of VRU test samples: where the paper's map context should matter (issue 11).

Each sample (shard, frame, actor) of an evaluation falls in any of (a)-(c), or in (d):

(a) ``crossing_entry``: standing (true speed < 0.5 m/s) within 2 m of a signalised crossing: a
    signalised crosswalk polygon, or, for bicyclists, the stop line of a signalised lane that
    bicycles may use.
(b) ``signal_change``: the signal of *its* crossing or lane changes class (red / yellow / green)
    within 3 s before or after the sample's frame. Its crossings and lanes: every signalised
    crosswalk (and, for bicyclists, signalised bicycle-lane stop line) within 2 m of its true
    position now, or within 0.5 m of its true path over the next 6 s.
(c) ``bicycle_turning``: bicyclists whose true direction of travel over the last second of the
    6 s future differs from their heading now by more than 45 deg, and whose true path enters a
    junction.
(d) ``rest``: samples in none of (a)-(c).

(a)-(c) may overlap; (d) is disjoint from them. Every rule uses ground truth only (true
positions, speeds, headings, signal states of the shard), never a prediction. The thresholds are
`SubsetRules` fields; the study records them beside its tables.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import shapely

from metrics.figure6.red_onset import signal_series
from sim.types import wrap_angle

__all__ = ["SUBSETS", "SUBSET_TITLES", "CONTEXT_ROWS", "SubsetRules", "label_samples",
           "label_result", "verdict_section", "section"]

SUBSETS = ("crossing_entry", "signal_change", "bicycle_turning", "rest")
SUBSET_TITLES = {
    "crossing_entry": "(a) standing at the entry of a signalised crossing",
    "signal_change": "(b) within 3 s of a signal change of its crossing or lane",
    "bicycle_turning": "(c) bicyclists turning at a junction",
    "rest": "(d) the rest",
}
CONTEXT_ROWS = ("no traffic lights", "no lane heading")  # the verdicts issue 11 asks for per subset


@dataclasses.dataclass(frozen=True)
class SubsetRules:
    """Thresholds of the subsets (module docstring)."""

    near_m: float = 2.0  # "at" a crossing / stop line: distance of the true position now
    path_m: float = 0.5  # a crossing / stop line "on the way": distance of the true 6 s path
    standing_mps: float = 0.5
    window_s: float = 3.0
    turn_deg: float = 45.0
    dt_s: float = 0.1


class _ShardContext:
    """The signalised elements of one shard's map, their signal classes per frame, junctions."""

    def __init__(self, shard, rules: SubsetRules):
        hd = shard.hdmap
        cw = hd.polygons["crosswalk"]
        sig = np.flatnonzero(cw.link_index >= 0)
        sl = hd.stop_lines
        bike_lanes = set(hd.centerlines.lane_ids[hd.centerlines.allows_bicycle].tolist())
        lanes = [s for s in range(sl.num) if sl.kind[s] == "lane" and sl.element_id[s] in bike_lanes]
        self.geoms = np.array([shapely.Polygon(cw.polygon(int(p))) for p in sig]
                              + [shapely.LineString(sl.xy_m[s]) for s in lanes], dtype=object)
        self.for_bicycle_only = np.array([False] * len(sig) + [True] * len(lanes), dtype=bool)
        keys = [(str(cw.tls_id[p]), int(cw.link_index[p])) for p in sig]
        keys += [(str(sl.tls_id[s]), int(sl.link_index[s])) for s in lanes]
        self.series = signal_series(shard, keys) if keys else np.zeros((len(shard.frames), 0))
        self.frames = np.asarray(shard.frames, dtype=np.int64)
        jn = hd.polygons["junction"]  # SUMO junction shapes of imported maps can be invalid
        self.junctions = shapely.STRtree(shapely.make_valid(np.array(
            [shapely.Polygon(jn.polygon(p)) for p in range(jn.num)], dtype=object)))
        self.window = int(round(rules.window_s / rules.dt_s))

    def changes(self, frame: int) -> np.ndarray:
        """(K,) bool: element k's signal changes class at a frame within `window` frames of
        `frame`, before or after (the change at frame t is between frames t - 1 and t)."""
        lo, hi = np.searchsorted(self.frames, [frame - self.window - 1, frame + self.window + 1])
        block = self.series[lo:hi]
        lo = np.where(block >= 0, block, 127).min(axis=0)
        hi = block.max(axis=0)
        return (hi >= 0) & (lo != hi)


def label_samples(shard, frames, actor_ids, actor_types, rules: SubsetRules = SubsetRules()
                  ) -> dict[str, np.ndarray]:
    """{subset: (S,) bool} for the samples (frames[i], actor_ids[i]) of one open shard;
    actor_types[i] is the label ('pedestrian' / 'bicycle')."""
    frames = np.asarray(frames, dtype=np.int64)
    ids = np.asarray(actor_ids, dtype=object)
    is_bike = np.asarray(actor_types, dtype=object) == "bicycle"
    out = {k: np.zeros(len(frames), dtype=bool) for k in SUBSETS}
    ctx = _ShardContext(shard, rules)
    turn = math.radians(rules.turn_deg)
    last = int(round(1.0 / rules.dt_s))
    # the elements each type is judged against: (indices into ctx.geoms, their geometries)
    elements = {bike: (k, ctx.geoms[k]) for bike in (False, True)
                for k in [np.flatnonzero(~ctx.for_bicycle_only | bike)]}
    for frame in np.unique(frames):
        rows = np.flatnonzero(frames == frame)
        gt = shard.ground_truth(int(frame))
        col = {a: i for i, a in enumerate(gt.actor_ids)}
        future, valid = shard.future(int(frame), ids[rows])
        change = ctx.changes(int(frame))
        for j, i in enumerate(rows):
            g = col[ids[i]]
            p0, v0, h0 = gt.xy_m[g], float(gt.speed_mps[g]), float(gt.heading_rad[g])
            path_xy = np.concatenate([p0[None], future[j][valid[j]]])
            usable, geoms = elements[bool(is_bike[i])]
            if len(usable):
                now = shapely.distance(geoms, shapely.Point(p0)) <= rules.near_m
                on_path = shapely.distance(geoms, shapely.LineString(path_xy)
                                           if len(path_xy) > 1 else shapely.Point(p0)) <= rules.path_m
                out["crossing_entry"][i] = v0 < rules.standing_mps and bool(now.any())
                out["signal_change"][i] = bool((change[usable] & (now | on_path)).any())
            if is_bike[i] and len(path_xy) > last:
                d = path_xy[-1] - path_xy[-1 - last]
                if math.hypot(d[0], d[1]) > 0.5:  # moving at the end: its direction is defined
                    turned = abs(float(wrap_angle(math.atan2(d[1], d[0]) - h0))) > turn
                    out["bicycle_turning"][i] = turned and bool(len(ctx.junctions.query(
                        shapely.LineString(path_xy), predicate="intersects")))
    out["rest"] = ~(out["crossing_entry"] | out["signal_change"] | out["bicycle_turning"])
    return out


def label_result(res, data_dir: Path, rules: SubsetRules = SubsetRules()
                 ) -> dict[str, np.ndarray]:
    """{subset: (M,) bool} over the rows of an `EvalResult` (`metrics.evaluate.evaluate`) whose
    shards are under data_dir; every predictor's row of one sample gets the sample's labels
    (`res.take(mask)` is the subset)."""
    from sim.dataset import Shard

    shard = np.asarray(res.shard, dtype=object)
    frame = np.asarray(res.frame, dtype=np.int64)
    actor = np.asarray(res.actor_id, dtype=object)
    atype = np.asarray(res.actor_type, dtype=object)
    out = {k: np.zeros(len(shard), dtype=bool) for k in SUBSETS}
    for name in sorted(set(shard.tolist())):
        in_shard = np.flatnonzero(shard == name)
        keys = {}
        for r in in_shard:
            keys.setdefault((int(frame[r]), actor[r]), []).append(r)
        uniq = list(keys)
        labels = label_samples(Shard.open(Path(data_dir) / name), [k[0] for k in uniq],
                               [k[1] for k in uniq], [atype[keys[k][0]] for k in uniq], rules)
        for s, k in enumerate(uniq):
            for subset in SUBSETS:
                out[subset][keys[k]] = labels[subset][s]
    return out


def verdict_section(verdicts: list[dict], level: str = "##") -> str:
    """Markdown: the verdicts of `CONTEXT_ROWS` on each subset (`verdict_rows` output with a
    "subset" key)."""
    from metrics.study.verdict_pages import verdict_table

    md = [f"{level} Verdicts of " + " and ".join(CONTEXT_ROWS) + " per subset", "",
          "Each against the full RasterNet row on the same samples of the subset, as the overall "
          "verdicts. The paper reports these effects over all samples; a subset verdict compares "
          "the sign of the effect within the subset with that overall finding."]
    for k in SUBSETS:
        sel = [v for v in verdicts if v["subset"] == k and v["row"] in CONTEXT_ROWS]
        if sel:
            md += ["", f"{level}# {SUBSET_TITLES[k]}", "", verdict_table(sel)]
    return "\n".join(md)


def section(rows: list[dict], verdicts: list[dict], order: list[str], types: list[str],
            rules: SubsetRules, table_fn) -> str:
    """Markdown of the subsets: their definitions and sizes, the verdicts of `CONTEXT_ROWS` on
    each subset, and every row's errors per subset (`table_fn(rows, order, types)` draws one
    table, as the study's main one)."""
    md = ["## Where context should matter: subsets (a)-(d)", "",
          "Rules (`metrics.study.context_subsets`, ground truth only; (a)-(c) may overlap, (d) is the "
          f"rest): {', '.join(f'{k}={v}' for k, v in dataclasses.asdict(rules).items())}.", ""]
    md += [f"- **{SUBSET_TITLES[k]}** (`{k}`)" for k in SUBSETS]
    md += ["", "| subset | " + " | ".join(f"{t} samples" for t in types) + " |",
           "|---|" + "---|" * len(types)]
    for k in SUBSETS:
        n = {t: next((r["n"] for r in rows if r["subset"] == k and r["actor_type"] == t
                      and r["predictor"] == "constant velocity"), 0) for t in types}
        md.append(f"| {SUBSET_TITLES[k]} | " + " | ".join(str(n[t]) for t in types) + " |")
    md += ["", verdict_section(verdicts, "###")]
    md += ["", "### Every row per subset (ADE with the half-width of its 95 % interval)"]
    for k in SUBSETS:
        sel = [r for r in rows if r["subset"] == k]
        if sel:
            md += ["", f"#### {SUBSET_TITLES[k]}", "", table_fn(sel, order, types)]
    return "\n".join(md)
