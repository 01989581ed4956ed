"""Executing a closed-loop batch: one process (or Ray task) per run, faults and resume.

`execute(specs, out_dir, workers=..., use_ray=..., run_timeout_s=...)` runs every `RunSpec` and
returns an `ExecSummary`. Each run's result is written the moment it finishes, atomically, to
``out_dir/runs/<run_id>.json`` (metrics, latencies, scored predictions and the spec itself); a run
that raises, dies (e.g. a SUMO segfault) or exceeds `run_timeout_s` is written as
``<run_id>.failed.json`` with its error, and the others go on. Re-running the same batch skips
every run whose result file holds the same spec, was made by the same `run.CLOSED_LOOP_VERSION`
and on a scenario of the same content (`scenario_sha256`; resume); failed runs, runs of an older
version and runs of an edited scenario are run again.

Runs go through the one job runner (`sim.common.jobs.run_jobs`, as `sim.generate`'s shards do):
a fresh spawn-context process per run or a Ray task per run (`max_calls=1`), each worker with one
BLAS thread and dying with the command, an over-time run killed (Ray: cancelled), a local Ray on
127.0.0.1 shut down at the end. The results come back to this process, which writes the files,
so runs.parquet rows do not depend on the engine (tests/test_batch_engines.py).
"""

from __future__ import annotations

import dataclasses
import functools
import json
from pathlib import Path

import numpy as np

from metrics.closed_loop.run import CLOSED_LOOP_VERSION, RunResult, RunSpec
from sim.common.outputs import write_text_atomic

__all__ = ["ExecSummary", "execute", "load_result", "result_path", "failure_path",
           "load_failure"]


@dataclasses.dataclass(frozen=True)
class ExecSummary:
    """Counts of one invocation: ran (finished now), failed (now), skipped (finished before)."""

    ran: int
    failed: int
    skipped: int

    def line(self) -> str:
        return f"runs: {self.ran} ran, {self.failed} failed, {self.skipped} skipped (already done)"


def result_path(out_dir: Path, spec: RunSpec) -> Path:
    return out_dir / "runs" / f"{spec.run_id}.json"


def failure_path(out_dir: Path, spec: RunSpec) -> Path:
    return out_dir / "runs" / f"{spec.run_id}.failed.json"


def _atomic_write(path: Path, payload: dict) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, json.dumps(payload, default=_jsonable))


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


@functools.lru_cache(maxsize=64)
def _scenario_sha256(scenario: str) -> str | None:
    """`Scenario.content_hash` of a built-in name or a file (one process reads each once); None
    for a scenario that does not load (its run fails with that error, which is recorded)."""
    from sim.scenario.spec import ScenarioError, load_scenario

    try:
        return load_scenario(scenario).content_hash()
    except (ScenarioError, OSError):
        return None


def _spec_dict(spec: RunSpec) -> dict:
    """The spec as stored and compared: where a recording goes is not the run, nor are the
    oracle's passes for a predictor that is not an oracle (`RunSpec.uses_oracle_passes`); the
    code version that made it is (`CLOSED_LOOP_VERSION`), and so is the scenario's content
    (`scenario_sha256`: a scenario named like a stored run's but with other settings, e.g. a
    built-in file edited since, makes the run again instead of reusing it). The planner is
    stored when it is not the baseline "yield", with its version (`PDM_VERSION`)."""
    d = dataclasses.asdict(spec) | {"rrd_path": None, "closed_loop_version": CLOSED_LOOP_VERSION,
                                    "scenario_sha256": _scenario_sha256(spec.scenario)}
    if not spec.uses_oracle_passes:
        d["oracle_passes"] = None
    if spec.planner == "yield":  # the baseline's results from before the field existed stay valid
        del d["planner"]
    else:
        from sim.closed_loop.pdm_planner import PDM_VERSION

        d["pdm_version"] = PDM_VERSION
    return d


def _write_result(out_dir: Path, result: RunResult) -> None:
    preds = {k: np.asarray(v).tolist() for k, v in result.predictions.items()}
    _atomic_write(result_path(out_dir, result.spec), {
        "spec": _spec_dict(result.spec), "metrics": result.metrics,
        "latencies_s": np.asarray(result.latencies_s).tolist(), "predictions": preds})
    failure_path(out_dir, result.spec).unlink(missing_ok=True)


def _write_failure(out_dir: Path, spec: RunSpec, error: str) -> None:
    _atomic_write(failure_path(out_dir, spec), {"spec": _spec_dict(spec), "error": error})


def load_result(out_dir: Path, spec: RunSpec) -> RunResult | None:
    """The stored result of `spec` (None when absent, unreadable or of another spec)."""
    path = result_path(out_dir, spec)
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if data.get("spec") != json.loads(json.dumps(_spec_dict(spec))):
        return None
    p = data["predictions"]
    preds = {"frame": np.asarray(p["frame"], np.int64),
             "actor_id": np.asarray(p["actor_id"], dtype=object),
             "actor_type": np.asarray(p["actor_type"], dtype=object),
             "ade_m": np.asarray(p["ade_m"], np.float64), "fde_m": np.asarray(p["fde_m"], np.float64)}
    return RunResult(spec, data["metrics"], preds, np.asarray(data["latencies_s"], np.float64))


def load_failure(out_dir: Path, spec: RunSpec) -> str | None:
    """The stored error of a failed `spec`, or None."""
    try:
        data = json.loads(failure_path(out_dir, spec).read_text())
    except (OSError, ValueError):
        return None
    return data.get("error") if data.get("spec") == json.loads(json.dumps(_spec_dict(spec))) else None


def _run_one(spec: RunSpec) -> RunResult:
    """One run (in a child process or a Ray worker); writes spec.rrd_path when set."""
    from metrics.closed_loop.run import run_closed_loop

    recorder = None
    if spec.rrd_path:
        from metrics.closed_loop.rerun_recorder import RerunRecorder
        from predictor.predictors import spec_label

        recorder = RerunRecorder(spec.rrd_path, label=spec_label(spec.predictor))
    return run_closed_loop(spec, recorder=recorder)


def execute(specs: list[RunSpec], out_dir: Path, *, workers: int = 1, use_ray: bool = False,
            run_timeout_s: float | None = None, ray_address: str | None = None,
            progress: bool = True) -> ExecSummary:
    """Run the specs not finished yet in `out_dir` (module docstring); returns the counts.
    Raises JobError (code 2) when Ray is asked for and cannot start."""
    from sim.common.jobs import run_jobs

    todo = [s for s in specs if load_result(out_dir, s) is None]
    skipped = len(specs) - len(todo)
    (out_dir / "runs").mkdir(parents=True, exist_ok=True)

    def done(i: int, outcome) -> None:  # written the moment a run ends
        if outcome.ok:
            _write_result(out_dir, outcome.value)
        else:
            _write_failure(out_dir, todo[i], str(outcome.error))

    outcomes = run_jobs(_run_one, todo, workers=workers, ray=use_ray, ray_address=ray_address,
                        timeout_s=run_timeout_s, on_done=done,
                        progress="runs" if progress else None)
    failed = sum(not o.ok for o in outcomes)
    return ExecSummary(ran=len(todo) - failed, failed=failed, skipped=skipped)
