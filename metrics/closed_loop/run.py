"""One closed-loop run: a predictor drives the ego planner in the SUMO env; per-run metrics.

`run_closed_loop(RunSpec(...))` builds the env (`sim.closed_loop.env`), the predictor
(`predictor.predictors.make_predictors`) and the planner (`sim.closed_loop.planner`, calling the predictor at
the spec's `predict_hz` or else at the predictor's own `predict_hz`), drives one episode and
returns a `RunResult`:

- online prediction accuracy: every prediction the planner made is scored once its 6 s future has
  happened (ADE / FDE from `metrics.scoring.displacement`, full 60-step ground truth only; predictions
  whose future runs past the episode end are not scored);
- safety: ego-VRU collisions reported by SUMO, conflicts (a VRU within 1.5 m of the ego's box or
  with a time to collision under 1 s; counted per VRU), TTC conflicts (`ttc_conflicts`: a VRU
  with a time to collision under 1 s while the ego moved faster than 0.1 m/s; per VRU), the
  time exposed to such a TTC (`ttc_exposure_s`, the classic surrogate safety measure TET: 0.1 s
  for every tick with a TTC conflict), minimum gap and TTC to any VRU;
- comfort / progress: hard-brake events (deceleration > 4 m/s^2, counted once per episode of
  braking);
- the scores of `metrics.scoring.closed_loop.score_run` (VRU encounters, at-fault collisions,
  TTC / PET at conflict points, progress, travel time (the episode length when timed out),
  jerk / comfort, the PDM-form composite `pdm_score`, and `ego_route_offset_max_m`, the ego's
  largest lateral distance from its route polyline, on which the planner lays its corridor: 0
  where the ego keeps the route's lanes, up to a lane width and more on a route whose lane
  changes SUMO makes elsewhere than the polyline does);
- runtime: predictor latency per call (median, p99) and the real-time factor of the whole loop
  (simulated seconds / wall seconds, world + tracker + planner + scoring).

The `oracle` predictor (plain or degraded) is an *iterated replay oracle*: the same scenario
and seed is first run with the constant-velocity planner, recording every VRU's ground truth
per frame; then up to `RunSpec.oracle_passes - 1` times the oracle's own planner drives a pass
bound to the last recording (`bind_truth(..., RecordedFuture(...))`) and records the next one.
The scored run is bound to the last recording. VRUs react to the ego (a bicycle waits behind it,
a walker waits for it at a crossing), so a recording made behind another ego differs from what
happens behind this one; each pass replays the VRUs' reaction to an ego that drives more like
the oracle's, and a pass whose recording equals the one it was bound to is a fixed point (SUMO
is deterministic per seed), where the iteration stops early. `oracle_passes` = 1 is the
one-pass replay oracle of earlier versions. What is left of the divergence is measured in the
scored run: `oracle_replay_gap_m` (mean) and `oracle_replay_gap_max_m`, the distance between
the recorded and the actual position of every VRU within the planner's radius of the ego,
over the ticks of the episode, and `oracle_replay_unmatched`, the VRU ticks near the ego the
recording lacks (the oracle held a position there; a fixed point has none); `oracle_passes_used`
is the number of passes driven before the scored run and `oracle_passes_asked` the RunSpec's
value (both 0 for a predictor that is not an oracle). `wall_s` and `rtf` time the scored run
only: an oracle run's passes take 1-4 times as long again (mind `--run-timeout`). Where an
actor's recorded future is missing the oracle holds the last position, and `oracle_fill_frac`
reports the fraction of steps so filled.

`recorder`: a `Recorder` (e.g. `metrics.closed_loop.rerun_recorder.RerunRecorder`, writing a Rerun .rrd) called from the run loop.
"""

from __future__ import annotations

import collections
import dataclasses
import time
from typing import Protocol

import numpy as np

from metrics.closed_loop.replay_oracle import RecordedFuture, ReplayGap, oracle_record
from metrics.scoring.closed_loop import TrackLog
from metrics.scoring.displacement import ade, fde
from predictor.predictors import spec_label
from sim.types import DT_S, HORIZON, ActorType

__all__ = ["RunSpec", "RunResult", "Recorder", "OnlineScorer", "RecordedFuture",
           "run_closed_loop", "HARD_BRAKE_MPS2", "MAX_ORACLE_PASSES", "ORACLE_NAMES",
           "CLOSED_LOOP_VERSION"]

HARD_BRAKE_MPS2 = 4.0
MAX_ORACLE_PASSES = 10
# What a stored run was made by: bump it with every change that alters what a run measures (the
# env, the planner, the oracle's replay, the scores), so a batch folder's older results are run
# again instead of reused (metrics.closed_loop.batch_exec). 2: the ego's lane-change mode;
# 3: arrivals and collisions read over both SUMO half-steps of a motion-layer tick (only the
# last half-step's were read); 4: at-fault collisions in nuPlan's form (a VRU hit beside the
# ego's body or from behind is not the ego's fault; metrics.scoring.closed_loop.collision_kind).
CLOSED_LOOP_VERSION = 4
ORACLE_NAMES = frozenset({"oracle", "degraded_oracle"})  # the built-ins bound to a recording


class Recorder(Protocol):
    """What the run loop calls: `on_reset(env)` once after the env's reset, `on_tick(env,
    plan_result, planner)` after every step, `close()` once when the run ends (also on error)."""

    def on_reset(self, env) -> None: ...

    def on_tick(self, env, plan_result, planner) -> None: ...

    def close(self) -> None: ...


@dataclasses.dataclass(frozen=True)
class RunSpec:
    """One closed-loop run. duration_s: ego driving time (s); warmup_s before the ego enters;
    predict_hz: planner prediction rate (None: the predictor's own, `predict_hz_of`);
    oracle_passes: recordings an oracle's truth is iterated over, 1..10 (module docstring; other
    predictors ignore it); planner: "yield" (`sim.closed_loop.planner`, the baseline) or "pdm"
    (`sim.closed_loop.pdm_planner`, PDM-Closed-style), which also drives an oracle's passes."""

    scenario: str
    seed: int
    predictor: str
    duration_s: float = 120.0
    warmup_s: float = 30.0
    predict_hz: float | None = None
    rrd_path: str | None = None
    oracle_passes: int = 3
    planner: str = "yield"

    def __post_init__(self):
        from sim.closed_loop.pdm_planner import PLANNERS

        if self.planner not in PLANNERS:
            raise ValueError(f"RunSpec.planner: expected one of {', '.join(PLANNERS)}, "
                             f"got {self.planner!r}")
        n = self.oracle_passes
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= MAX_ORACLE_PASSES:
            raise ValueError(f"RunSpec.oracle_passes: must be an integer in 1..{MAX_ORACLE_PASSES}, "
                             f"got {n!r}")

    @property
    def uses_oracle_passes(self) -> bool:
        """True when `oracle_passes` can change the run: an oracle (plain or degraded) or a
        user's own predictor (which may answer from the truth)."""
        from predictor.predictors import PredictorSpec

        spec = PredictorSpec.parse(self.predictor)
        return spec.is_external or spec.name in ORACLE_NAMES

    @property
    def run_id(self) -> str:
        """A file-name-safe id: a scenario given as a .toml path is named by its file stem and
        a short hash of the path, so its results stay inside the batch folder."""
        tail = "" if self.planner == "yield" else f"_{self.planner}"  # the baseline's ids as before
        return f"{scenario_label(self.scenario)}_s{self.seed:03d}_{spec_label(self.predictor)}{tail}"


def scenario_label(scenario: str) -> str:
    """A built-in name as it is; a path (anything with a slash or a .toml suffix) as its stem
    plus the first 8 hex digits of the sha256 of the path as given."""
    import hashlib
    from pathlib import PurePath

    if "/" not in scenario and "\\" not in scenario and not scenario.endswith(".toml"):
        return scenario
    stem = PurePath(scenario).name.removesuffix(".toml")
    return f"{stem}-{hashlib.sha256(scenario.encode()).hexdigest()[:8]}"


@dataclasses.dataclass(frozen=True)
class RunResult:
    """metrics: flat {name: scalar} (see module docstring); predictions: {column: (M,) array}
    of the scored predictions; latencies_s: (C,) predictor call latencies."""

    spec: RunSpec
    metrics: dict
    predictions: dict
    latencies_s: np.ndarray


class OnlineScorer:
    """Scores predictions once their future has happened.

    `observe(frame, actors)` stores ground-truth VRU centroids per frame (the last HORIZON+1
    frames are kept); `add(frame, ids, types, xy)` queues a (K, H, 2) prediction made at frame;
    `score_ready(frame)` scores the ones whose last step (frame + H) has been observed.
    """

    def __init__(self, horizon: int = HORIZON):
        self.horizon = horizon
        self._gt: collections.OrderedDict = collections.OrderedDict()
        self._pending: collections.deque = collections.deque()
        self.rows: dict[str, list] = {"frame": [], "actor_id": [], "actor_type": [],
                                      "ade_m": [], "fde_m": []}

    def observe(self, frame: int, actors) -> None:
        vru = actors.is_vru
        self._gt[frame] = dict(zip(actors.actor_ids[vru], actors.xy_m[vru]))
        while len(self._gt) > self.horizon + 1:
            self._gt.popitem(last=False)

    def add(self, frame: int, ids, types, xy: np.ndarray) -> None:
        if len(ids):
            self._pending.append((frame, list(ids), np.asarray(types), np.asarray(xy)))

    def score_ready(self, frame: int) -> None:
        while self._pending and self._pending[0][0] + self.horizon <= frame:
            f0, ids, types, xy = self._pending.popleft()
            gt = np.zeros_like(xy)
            valid = np.zeros(xy.shape[:2], bool)
            for h in range(self.horizon):
                at = self._gt.get(f0 + h + 1, {})
                for k, a in enumerate(ids):
                    if a in at:
                        gt[k, h], valid[k, h] = at[a], True
            e_ade, ok = ade(xy, gt, valid)
            e_fde, _ = fde(xy, gt, valid)
            for k in np.flatnonzero(ok):
                self.rows["frame"].append(f0)
                self.rows["actor_id"].append(ids[k])
                self.rows["actor_type"].append(ActorType(int(types[k])).label)
                self.rows["ade_m"].append(float(e_ade[k]))
                self.rows["fde_m"].append(float(e_fde[k]))

    def table(self) -> dict:
        return {"frame": np.array(self.rows["frame"], np.int64),
                "actor_id": np.array(self.rows["actor_id"], dtype=object),
                "actor_type": np.array(self.rows["actor_type"], dtype=object),
                "ade_m": np.array(self.rows["ade_m"]), "fde_m": np.array(self.rows["fde_m"])}


class _Tally:
    """Per-tick safety / comfort accumulators."""

    def __init__(self):
        self.vru_hits, self.other_hits, self.conflict_ids = set(), set(), set()
        self.ttc_conflict_ids: set = set()
        self.conflict_ticks = self.ttc_conflict_ticks = self.hard_brakes = 0
        self.min_gap, self.min_ttc, self.max_decel = np.inf, np.inf, 0.0
        self._braking = False

    def add(self, info: dict) -> None:
        self.vru_hits.update(info["vru_collisions"])
        self.other_hits.update(info["other_collisions"])
        self.conflict_ids.update(info["conflict_ids"])
        self.ttc_conflict_ids.update(info["ttc_conflict_ids"])
        self.conflict_ticks += bool(info["conflict_ids"])
        self.ttc_conflict_ticks += bool(info["ttc_conflict_ids"])
        self.min_gap = min(self.min_gap, info["min_vru_gap_m"])
        self.min_ttc = min(self.min_ttc, info["min_vru_ttc_s"])
        decel = -info["ego_accel_mps2"]
        self.max_decel = max(self.max_decel, decel)
        hard = decel > HARD_BRAKE_MPS2
        self.hard_brakes += hard and not self._braking
        self._braking = hard


def run_closed_loop(spec: RunSpec, *, recorder: Recorder | None = None,
                    progress: bool = False) -> RunResult:
    """Drive one episode; see the module docstring. Raises PredictorSpecError, ScenarioError,
    WorldError as the parts do; `recorder.close()` is called in every case."""
    import torch

    from predictor.predictors import NeedsTruth, bind_truth, make_predictors, predict_hz_of
    from sim.closed_loop.env import EnvConfig, VRUHarnessEnv
    from sim.closed_loop.pdm_planner import make_planner
    from sim.closed_loop.planner import PlannerConfig

    # One intra-op thread: SUMO, the tracker and the planner share the cores with the model, and
    # OpenMP threads spinning against them made FMNet calls ~10x slower (measured: 29 ms vs
    # 392 ms median for 5 VRUs at 64 px on a loaded 2-core machine). Runs scale out by process.
    torch.set_num_threads(1)
    env_config = EnvConfig(scenario=spec.scenario, episode_s=spec.duration_s,
                           warmup_s=spec.warmup_s)
    env = None
    try:
        (predictor,) = make_predictors([spec.predictor]).values()  # built once, checked first
        hz = spec.predict_hz or predict_hz_of(predictor)
        record, passes = None, 0
        if isinstance(predictor, NeedsTruth):  # the oracle (plain or degraded) answers from
            record, passes = oracle_record(spec, env_config, predictor, hz)  # recordings
            env = VRUHarnessEnv(env_config)
            (predictor,) = bind_truth({"p": predictor}, RecordedFuture(record, env)).values()
        env = env or VRUHarnessEnv(env_config)
        planner = make_planner(spec.planner, predictor, hz)
        result = _drive(spec, env, planner, recorder, progress, hz,
                        ReplayGap(record, PlannerConfig().radius_m))
        result.metrics["planner"] = spec.planner
        result.metrics["oracle_passes_used"] = passes
        result.metrics["oracle_passes_asked"] = spec.oracle_passes if record is not None else 0
        return result
    finally:
        if env is not None:
            env.close()
        if recorder is not None:
            recorder.close()


def _drive(spec, env, planner, recorder, progress, hz, replay_gap) -> RunResult:
    from tqdm import tqdm

    env.reset(seed=spec.seed)
    if recorder is not None:
        recorder.on_reset(env)
    scorer, tally, tracks = OnlineScorer(), _Tally(), TrackLog()
    tracks.add(env, [])
    ticks, n_vrus, start = 0, [], time.perf_counter()
    t0, s0, done = env.t_s, env.ego.s_m, False
    terminated = False
    with tqdm(total=int(round(spec.duration_s * 10)), desc=spec.run_id, disable=not progress,
              unit="tick", leave=False) as bar:
        while not done:
            action = planner.act(env)
            if planner.last_result.predicted:
                pred = planner.last_prediction
                scorer.add(env.frame, list(pred.actor_ids), pred.actor_type, pred.xy_m)
                n_vrus.append(pred.num)
            _, _, terminated, truncated, info = env.step(action)
            done = terminated or truncated
            scorer.observe(env.frame, env.tick.actors)
            scorer.score_ready(env.frame)
            tally.add(info)
            tracks.add(env, info["collision_events"])
            replay_gap.add(env)
            if recorder is not None:
                recorder.on_tick(env, planner.last_result, planner)
            ticks += 1
            bar.update(1)
    wall_s = time.perf_counter() - start
    sim_s = env.t_s - t0
    lat = np.asarray(planner.latencies_s, dtype=np.float64)
    preds = scorer.table()
    metrics = {
        "run_id": spec.run_id, "scenario": spec.scenario, "seed": spec.seed,
        "predictor": spec_label(spec.predictor), "predictor_spec": spec.predictor,
        "predict_hz": hz, "ticks": ticks, "sim_s": sim_s, "wall_s": wall_s,
        "rtf": sim_s / wall_s if wall_s > 0 else float("nan"),
        "vru_collisions": len(tally.vru_hits), "other_collisions": len(tally.other_hits),
        "conflicts": len(tally.conflict_ids), "conflict_ticks": tally.conflict_ticks,
        "ttc_conflicts": len(tally.ttc_conflict_ids),
        "ttc_exposure_s": tally.ttc_conflict_ticks * DT_S,
        "min_vru_gap_m": tally.min_gap, "min_vru_ttc_s": tally.min_ttc,
        "hard_brakes": tally.hard_brakes, "max_decel_mps2": tally.max_decel,
        "completed": bool(terminated), "distance_m": env.ego.s_m - s0, "route_length_m": env.route.length_m,
        "mean_speed_mps": (env.ego.s_m - s0) / sim_s if sim_s > 0 else float("nan"),
        "predict_calls": int(lat.size),
        "mean_vrus_per_call": float(np.mean(n_vrus)) if n_vrus else 0.0,
        "latency_median_ms": float(np.median(lat) * 1e3) if lat.size else float("nan"),
        "latency_p99_ms": float(np.quantile(lat, 0.99) * 1e3) if lat.size else float("nan"),
        "oracle_fill_frac": float(getattr(planner.predictor, "fill_fraction", float("nan"))),
        "oracle_replay_gap_m": replay_gap.mean_m if replay_gap.record is not None else float("nan"),
        "oracle_replay_gap_max_m": (replay_gap.max_m if replay_gap.record is not None
                                    else float("nan")),
        "oracle_replay_unmatched": replay_gap.unmatched,
    }
    metrics.update(tracks.scores(env, completed=bool(terminated), episode_s=spec.duration_s))
    for label in ("all", "pedestrian", "bicycle"):
        sel = np.ones(len(preds["ade_m"]), bool) if label == "all" else preds["actor_type"] == label
        metrics[f"n_scored_{label}"] = int(sel.sum())
        metrics[f"ade_{label}_m"] = float(preds["ade_m"][sel].mean()) if sel.any() else float("nan")
        metrics[f"fde_{label}_m"] = float(preds["fde_m"][sel].mean()) if sel.any() else float("nan")
    return RunResult(spec, metrics, preds, lat)
