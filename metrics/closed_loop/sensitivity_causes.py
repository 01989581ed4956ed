"""Why does the oracle still have conflicts and collisions? (issue 24 item 2, measurement only.)

`python -m metrics.closed_loop.sensitivity_causes out/sensitivity --out DIR [--oracle-passes N]`
re-runs every oracle run of a sweep (or of a `metrics.batch` folder; same RunSpec, with the
sweep's --oracle-passes, so the same episode: the re-run's conflict and
collision counts are checked against the row) with `CauseRecorder`, which logs per tick, for each
VRU that is a conflict (env definition: gap <= 1.5 m to the ego's box or constant-velocity TTC
< 1 s, `sim.closed_loop.safety.vru_safety`) or is hit: the ego's speed, the VRU's place in the
ego's frame, which test fired, whether the planner was yielding to it, and how far the oracle's
1 s-ahead prediction of it was from where it really was. Each conflicting VRU gets the first
cause that fits:

1. `ego_stopped`: the ego stood (< 0.5 m/s) at every conflict tick: a VRU passing a waiting ego;
2. `replay_diverged`: the oracle's 1 s-ahead prediction of the VRU missed by > 0.5 m at a
   conflict tick: the replayed VRU did something else in this pass;
3. `beside_path`: the VRU was never in the ego's path (|lateral| in the ego's frame > ego
   width/2 + 0.5 m + VRU width/2, or behind the ego's rear) at a conflict tick: the gap / TTC
   test fired for a VRU the ego passes by;
4. `yielded_late`: the planner was yielding to this VRU before the conflict and the ego still
   got there moving: it stopped too late;
5. `not_yielded`: in the path, moving, predicted right, never yielded to: the planner did not
   look far enough (its corridor / timing test missed it).

Writes DIR/causes.md (counts per cause, per scenario, with the scenarios' exposure:
VRU encounters per run; per conflicting VRU how many of its ticks it was in the ego's path while
the ego moved; per collision where the VRU was, the planner's mode, whether it was yielding to
that VRU and whether the hit counts as at fault) and DIR/causes.json (one record per oracle run,
its conflicting VRUs in it).
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

from sim.closed_loop.env_config import EnvConfig
from sim.closed_loop.pdm_planner import PLANNERS

__all__ = ["CauseRecorder", "classify", "summarise_vru", "causes_markdown", "CAUSES", "main"]

CAUSES = ("ego_stopped", "replay_diverged", "beside_path", "yielded_late", "not_yielded")
STOPPED_MPS = 0.5
DIVERGED_M = 0.5
LOOK_AHEAD = 10  # prediction step compared with the truth: 1 s ahead
_ENV = EnvConfig()  # the env's conflict tests (sim.closed_loop.safety.conflict_masks)
CONFLICT_DIST_M, CONFLICT_TTC_S = _ENV.conflict_dist_m, _ENV.conflict_ttc_s
TTC_MOVING_MPS = _ENV.moving_mps  # a TTC conflict needs the ego faster than this


class CauseRecorder:
    """A `metrics.closed_loop.run.Recorder` logging the conflict ticks of each VRU (module
    docstring). `events`: {VRU id: [tick dicts]}; `yielded`: {VRU id: first frame yielded to}."""

    def __init__(self):
        self.events: dict = collections.defaultdict(list)
        self.yielded: dict = {}
        self._ahead: dict = {}  # frame -> {VRU id: (2,) xy predicted for that frame}

    def on_reset(self, env) -> None:
        self.events.clear()
        self.yielded.clear()
        self._ahead.clear()

    def on_tick(self, env, plan_result, planner) -> None:
        from sim.closed_loop.safety import conflict_masks, vru_safety
        from sim.geometry import rotate_to_actor

        frame, ego = env.frame, env.ego
        if plan_result.mode == "yield" and plan_result.conflict_id:
            self.yielded.setdefault(plan_result.conflict_id, frame)
        pred = planner.last_prediction
        if plan_result.predicted and pred is not None and pred.num:
            # made at the tick before this step (frame - 1); its step h is frame - 1 + h + 1
            self._ahead[frame - 1 + LOOK_AHEAD] = dict(zip(pred.actor_ids,
                                                           pred.xy_m[:, LOOK_AHEAD - 1]))
        said = self._ahead.pop(frame, {})
        actors = env.tick.actors
        vrus = actors.select(actors.is_vru)
        if not vrus.num:
            return
        gap, ttc = vru_safety(ego, vrus)
        hits = {e["id"]: e for e in env.collision_events if e["is_vru"]}
        lon, lat = rotate_to_actor((vrus.xy_m - ego.xy_m)[None], [ego.heading_rad])[0].T
        proximity, _ = conflict_masks(gap, ttc, ego.speed_mps, dist_m=CONFLICT_DIST_M,
                                      ttc_bound_s=CONFLICT_TTC_S, moving_mps=TTC_MOVING_MPS)
        for k in np.flatnonzero(proximity | np.isin(vrus.actor_ids, list(hits))):
            a = vrus.actor_ids[k]
            miss = (float(np.linalg.norm(said[a] - vrus.xy_m[k])) if a in said else float("nan"))
            self.events[a].append({
                "frame": int(frame), "ego_speed_mps": float(ego.speed_mps),
                "gap_m": float(gap[k]), "ttc_s": float(ttc[k]), "lon_m": float(lon[k]),
                "lat_m": float(lat[k]), "half_corridor_m": float(ego.width_m / 2 + 0.5 +
                                                               vrus.width_m[k] / 2),
                "rear_m": float(-ego.length_m / 2), "ego_width_m": float(ego.width_m),
                "miss_1s_m": miss,
                "type": int(vrus.actor_type[k]), "hit": bool(a in hits),
                "hit_ego_speed_mps": float(hits.get(a, {}).get("ego_speed_mps", np.nan)),
                "hit_lon_lat_m": [float(hits.get(a, {}).get(f, np.nan))
                                  for f in ("other_lon_m", "other_lat_m")],
                "hit_other_speed_mps": float(hits.get(a, {}).get("other_speed_mps", np.nan)),
                "hit_ego_in_junction": bool(hits.get(a, {}).get("ego_in_junction", False)),
                "mode": str(plan_result.mode),
                "yielding_to": bool(plan_result.mode == "yield" and plan_result.conflict_id == a)})

    def close(self) -> None:
        pass


def classify(ticks: list[dict], yielded_frame: int | None) -> str:
    """The cause (CAUSES, module docstring) of one VRU's conflict ticks."""
    if all(t["ego_speed_mps"] < STOPPED_MPS for t in ticks):
        return "ego_stopped"
    if any(np.isfinite(t["miss_1s_m"]) and t["miss_1s_m"] > DIVERGED_M for t in ticks):
        return "replay_diverged"
    if not any(_in_path(t) for t in ticks):
        return "beside_path"
    if yielded_frame is not None and yielded_frame <= ticks[-1]["frame"]:
        return "yielded_late"
    return "not_yielded"


def summarise_vru(ticks: list[dict], yielded_frame: int | None, **ids) -> dict:
    """One VRU's record of causes.json from its recorded ticks (`CauseRecorder.events`): `ids`
    (run_id, scenario, seed, vru) plus its cause, whether it was hit / a conflict (env definition),
    the test that fired, its number of ticks and of ticks in the path while the ego moved, the
    largest 1 s-ahead miss (m), smallest gap (m), highest ego speed (m/s), and the first tick and
    the first hit tick (`_brief`, None when never hit), and the ego's highest speed just before
    a tick that reported the hit (m/s, nan when never hit: SUMO reports a collision on every tick
    of an overlap, and the score counts it at fault when any is above `ScoreConfig.moving_mps`)."""
    kinds, fault = _hit_verdict(ticks)
    return {**ids, "cause": classify(ticks, yielded_frame),
            "hit": any(t["hit"] for t in ticks),
            "conflict": any(t["gap_m"] <= CONFLICT_DIST_M or t["ttc_s"] < CONFLICT_TTC_S
                            for t in ticks),
            "ttc_conflict": any(t["ttc_s"] < CONFLICT_TTC_S and t["ego_speed_mps"] > TTC_MOVING_MPS
                                for t in ticks),
            "ticks": len(ticks), "trigger": _trigger(ticks),
            "max_miss_1s_m": float(np.nanmax([t["miss_1s_m"] for t in ticks] + [0.0])),
            "min_gap_m": min(t["gap_m"] for t in ticks),
            "max_ego_speed_mps": max(t["ego_speed_mps"] for t in ticks),
            "in_path_moving_ticks": sum(_in_path(t) and t["ego_speed_mps"] >= STOPPED_MPS
                                        for t in ticks),
            "first": _brief(ticks[0]),
            "hit_at": next((_brief(t) for t in ticks if t["hit"]), None),
            "max_hit_ego_speed_mps": max((t["hit_ego_speed_mps"] for t in ticks if t["hit"]),
                                         default=float("nan")),
            "hit_kinds": kinds, "hit_at_fault": fault}


def _hit_verdict(ticks: list[dict]) -> tuple[list[str], bool]:
    """The nuPlan-form kinds (`collision_kind`) of a VRU's hit ticks, sorted, and the score's
    verdict: whether some contact starts as an at-fault kind (`at_fault` on each contact's
    first tick, `contact_starts`; metrics.scoring.closed_loop)."""
    from metrics.scoring.closed_loop import CollisionEvent, at_fault, collision_kind, contact_starts

    hits = [t for t in ticks if t["hit"]]
    if not hits:
        return [], False
    length, width = -2 * hits[0]["rear_m"], hits[0].get("ego_width_m", 1.8)  # the run's ego
    events = [CollisionEvent(t["frame"], "vru", True, t["hit_ego_speed_mps"],
                             *t.get("hit_lon_lat_m", (np.nan, np.nan)),
                             t.get("hit_other_speed_mps", np.nan), t.get("hit_ego_in_junction", False))
              for t in hits]
    kinds = sorted({collision_kind(c, length, width) for c in events})
    fault = any(at_fault(c, collision_kind(c, length, width)) for c in contact_starts(events))
    return kinds, fault


def _diagnose(row: dict, duration_s: float, warmup_s: float, oracle_passes: int) -> dict:
    from metrics.closed_loop.run import RunSpec, run_closed_loop

    spec = RunSpec(row["scenario"], int(row["seed"]), row["predictor_spec"], duration_s, warmup_s,
                   oracle_passes=oracle_passes, planner=row.get("planner") or "yield")
    rec = CauseRecorder()
    result = run_closed_loop(spec, recorder=rec)
    vrus = [summarise_vru(ticks, rec.yielded.get(a), run_id=spec.run_id, scenario=spec.scenario,
                          seed=spec.seed, vru=str(a)) for a, ticks in rec.events.items()]
    m = result.metrics
    return {"run_id": spec.run_id, "scenario": spec.scenario, "vrus": vrus,
            "rerun_conflicts": m["conflicts"],
            "row_conflicts": int(row["conflicts"]), "rerun_vru_collisions": m["vru_collisions"],
            "row_vru_collisions": int(row["vru_collisions"]),
            "at_fault_vru_collisions": int(row["at_fault_vru_collisions"]),
            "vru_encounters": int(row["vru_encounters"]), "vru_in_corridor": int(row["vru_in_corridor"]),
            "online_ade_m": float(m["ade_all_m"]), "fill_frac": float(m["oracle_fill_frac"]),
            "replay_gap_max_m": float(m["oracle_replay_gap_max_m"]),
            "ttc_conflicts": int(m["ttc_conflicts"])}


def _in_path(t: dict) -> bool:
    """The VRU is in the ego's path at this tick (cause 3's test)."""
    return abs(t["lat_m"]) <= t["half_corridor_m"] and t["lon_m"] >= t["rear_m"]


def _brief(t: dict) -> dict:
    """The fields of one tick that say where the VRU was and what the planner did."""
    keys = ("frame", "ego_speed_mps", "gap_m", "ttc_s", "lon_m", "lat_m", "mode", "yielding_to",
            "hit_ego_speed_mps")
    return {k: t.get(k) for k in keys}


def _trigger(ticks: list[dict]) -> str:
    gap = any(t["gap_m"] <= CONFLICT_DIST_M for t in ticks)
    ttc = any(t["ttc_s"] < CONFLICT_TTC_S for t in ticks)
    return "both" if gap and ttc else "gap" if gap else "ttc" if ttc else "hit only"


def causes_markdown(runs: list[dict]) -> str:
    """causes.md: the per-scenario cause counts, the per-run totals, the per-VRU table and where
    each collision happened."""
    vrus = [v for r in runs for v in r["vrus"] if v["conflict"] or v["hit"]]
    lines = ["# Oracle conflicts and collisions by cause (measured)", "",
             f"{len(runs)} oracle runs re-run with the cause recorder; re-run counts equal to the "
             f"sweep's rows in {sum(r['rerun_conflicts'] == r['row_conflicts'] for r in runs)} "
             f"of {len(runs)} runs (conflicts) and "
             f"{sum(r['rerun_vru_collisions'] == r['row_vru_collisions'] for r in runs)} (VRU "
             "collisions). Causes (the first that fits, in this order): "
             "metrics/closed_loop/sensitivity_causes.py.", ""]
    lines += _scenario_lines(runs, vrus) + [""] + _run_lines(runs) + [""]
    lines += _vru_lines(vrus) + _collision_lines(vrus) + [""]
    return "\n".join(lines) + "\n"


def _scenario_lines(runs: list[dict], vrus: list[dict]) -> list[str]:
    lines = ["| scenario | runs | VRU encounters / run | runs without one | conflicting VRUs | "
             + " | ".join(CAUSES) + " | collisions (causes) |", "|---|" + "---|" * (5 + len(CAUSES))]
    for sc in [*dict.fromkeys(r["scenario"] for r in runs), "all"]:
        rs = [r for r in runs if sc in ("all", r["scenario"])]
        vs = [v for v in vrus if sc in ("all", v["scenario"])]
        count = collections.Counter(v["cause"] for v in vs)
        hits = collections.Counter(v["cause"] for v in vs if v["hit"])
        enc = np.mean([r["vru_encounters"] for r in rs]) if rs else float("nan")
        lines.append(f"| {sc} | {len(rs)} | {enc:.1f} | {sum(r['vru_encounters'] == 0 for r in rs)} "
                     f"| {len(vs)} | " + " | ".join(str(count[c]) for c in CAUSES) + " | "
                     + (", ".join(f"{c} {n}" for c, n in hits.items()) or "0") + " |")
    return lines


def _run_lines(runs: list[dict]) -> list[str]:
    lines = ["| run | oracle online ADE (m) | held steps | largest replay gap (m) | VRU encounters "
             "| conflicts | TTC conflicts | VRU collisions (at fault) |",
             "|---|---|---|---|---|---|---|---|"]
    for r in runs:
        lines.append(f"| {r['run_id']} | {r['online_ade_m']:.2f} | {r['fill_frac']:.3f} | "
                     f"{r.get('replay_gap_max_m', float('nan')):.2f} | "
                     f"{r['vru_encounters']} | {r['rerun_conflicts']} | "
                     f"{r.get('ttc_conflicts', 'nan')} | "
                     f"{r['rerun_vru_collisions']} ({r['at_fault_vru_collisions']}) |")
    return lines


def _vru_lines(vrus: list[dict]) -> list[str]:
    trig = collections.Counter(v["trigger"] for v in vrus)
    lines = ["Which test fired (per conflicting VRU): "
             + (", ".join(f"{k} {n}" for k, n in trig.most_common()) or "none") + ".", "",
             f"Conflicting VRUs never in the ego's path while it moved (>= {STOPPED_MPS:g} m/s): "
             f"{sum(v['in_path_moving_ticks'] == 0 for v in vrus)} of {len(vrus)}; TTC conflicts "
             f"(TTC < 1 s while the ego moved faster than {TTC_MOVING_MPS:g} m/s, the runs' "
             f"`ttc_conflicts`): {sum(bool(v.get('ttc_conflict')) for v in vrus)} of {len(vrus)}.",
             "",
             "| run | VRU | cause | test | TTC conflict | hit | conflict ticks | in path, moving | "
             "min gap (m) | max ego speed (m/s) | max 1 s-ahead miss (m) |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in vrus:
        lines.append(f"| {v['run_id']} | {v['vru']} | {v['cause']} | {v['trigger']} | "
                     f"{'yes' if v.get('ttc_conflict') else ''} | "
                     f"{'yes' if v['hit'] else ''} | {v['ticks']} | {v['in_path_moving_ticks']} | "
                     f"{v['min_gap_m']:.2f} | {v['max_ego_speed_mps']:.1f} | "
                     f"{v['max_miss_1s_m']:.2f} |")
    return lines


def _collision_lines(vrus: list[dict]) -> list[str]:
    from metrics.scoring.closed_loop import ScoreConfig

    hits = [v for v in vrus if v["hit_at"] is not None]
    if not hits:
        return []
    moving = ScoreConfig().moving_mps
    lines = ["", "Collisions: where the VRU was at the first hit tick (ego frame: lon ahead of "
             "the ego's centre, lat left), the ego's speed then and its highest at any tick of "
             "the overlap, what the planner was doing, the kinds of its hit ticks in nuPlan's "
             "form and whether it counts as at fault (a contact that starts as a front or "
             f"stopped-track hit with the ego faster than {moving:g} m/s, or as a lateral hit "
             "inside a junction: metrics.scoring.closed_loop.at_fault).",
             "", "| run | VRU | cause | ego speed (m/s) | max ego speed in overlap (m/s) | lon (m) | "
             "lat (m) | planner mode | yielding to it | hit kinds | at fault |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    for v in hits:
        h = v["hit_at"]
        lines.append(f"| {v['run_id']} | {v['vru']} | {v['cause']} | "
                     f"{h['hit_ego_speed_mps']:.1f} | {v['max_hit_ego_speed_mps']:.1f} | "
                     f"{h['lon_m']:+.1f} | {h['lat_m']:+.1f} | {h['mode']} | "
                     f"{'yes' if h['yielding_to'] else 'no'} | {', '.join(v['hit_kinds'])} | "
                     f"{'yes' if v['hit_at_fault'] else 'no'} |")
    return lines


def main(argv=None) -> int:
    from metrics.closed_loop.batch import parse_seeds
    from metrics.closed_loop.batch_exec import load_result
    from metrics.closed_loop.run import RunSpec

    p = argparse.ArgumentParser(prog="python -m metrics.closed_loop.sensitivity_causes",
                                description="Re-run a sweep's oracle runs and sort their "
                                            "conflicts and collisions by cause.")
    p.add_argument("sweep", type=Path, help="the sweep's --out folder (runs/ in it)")
    p.add_argument("--scenarios", nargs="+", default=["right_hook", "red_runners"])
    p.add_argument("--seeds", nargs="+", default=["0..4"])
    p.add_argument("--duration", type=float, default=60.0, help="the sweep's --duration (60)")
    p.add_argument("--warmup", type=float, default=20.0, help="the sweep's --warmup (20)")
    p.add_argument("--out", type=Path, required=True, help="folder for causes.md / causes.json")
    p.add_argument("--oracle-passes", type=int, default=RunSpec.oracle_passes,
                   help="the sweep's --oracle-passes (default %(default)s)")
    p.add_argument("--planner", choices=PLANNERS, default="yield",
                   help="the sweep's --planner (default %(default)s)")
    args = p.parse_args(argv)
    from metrics.closed_loop.batch import BatchInputError, check_oracle_passes

    try:
        seeds = parse_seeds(args.seeds)
        check_oracle_passes(args.oracle_passes)
    except BatchInputError as e:
        print(f"metrics.closed_loop.sensitivity_causes: {e}", file=sys.stderr)
        return 2
    specs = [RunSpec(sc, sd, "oracle", args.duration, args.warmup,
                     oracle_passes=args.oracle_passes, planner=args.planner)
             for sc in args.scenarios for sd in seeds]
    found = [(s, load_result(args.sweep, s)) for s in specs]
    missing = [s.run_id for s, r in found if r is None]
    if missing:
        print(f"metrics.closed_loop.sensitivity_causes: {args.sweep}: no finished run "
              f"{', '.join(missing)} with these settings (run the sweep first, with the same "
              f"--duration, --warmup, --oracle-passes and --planner; a folder made by another "
              f"CLOSED_LOOP_VERSION of the code is not read: re-run the sweep)", file=sys.stderr)
        return 2
    runs = [_diagnose(r.metrics, args.duration, args.warmup, args.oracle_passes)
            for _, r in found]
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "causes.json").write_text(json.dumps(runs, indent=1) + "\n")
    md = causes_markdown(runs)
    (args.out / "causes.md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
