"""Executing a closed-loop batch: one process (or Ray task) per run, faults and resume.

`execute(specs, out_dir, workers=..., use_ray=..., run_timeout_s=...)` runs every `RunSpec` and
returns an `ExecSummary`. Each run's result is written the moment it finishes, atomically, to
``out_dir/runs/<run_id>.json`` (metrics, latencies, scored predictions and the spec itself); a run
that raises, dies (e.g. a SUMO segfault) or exceeds `run_timeout_s` is written as
``<run_id>.failed.json`` with its error, and the others go on. Re-running the same batch skips
every run whose result file holds the same spec (resume); failed runs are tried again.

The process pool is spawn-context processes started and watched here (so an over-time run can
be killed); Ray runs one task per run (`max_calls=1`: a fresh worker each, like the pool) and
cancels a task past its limit (`ray.cancel(force=True)`). Both write the same files, so runs.parquet
rows do not depend on the engine.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import time
import traceback
from pathlib import Path

import numpy as np

from metrics.closed_loop.run import RunResult, RunSpec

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
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(payload, default=_jsonable))
    os.replace(tmp, path)


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON-serialisable: {type(x).__name__}")


def _spec_dict(spec: RunSpec) -> dict:
    return dataclasses.asdict(spec) | {"rrd_path": None}  # where a recording goes is not the run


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


def _one_line(e: BaseException) -> str:
    return f"{type(e).__name__}: {' '.join(str(e).split())}"


def _run_one(spec: RunSpec) -> RunResult:
    """One run (in a child process or a Ray worker); writes spec.rrd_path when set."""
    from metrics.closed_loop.run import run_closed_loop

    recorder = None
    if spec.rrd_path:
        from metrics.closed_loop.run import RerunRecorder
        from predictor.registry import spec_label

        recorder = RerunRecorder(spec.rrd_path, label=spec_label(spec.predictor))
    return run_closed_loop(spec, recorder=recorder)


def _child(spec: RunSpec, out_dir: str) -> None:
    """Process entry point: run, write the result or the error (the exit code says which)."""
    try:
        _write_result(Path(out_dir), _run_one(spec))
    except BaseException as e:  # noqa: BLE001 - every failure is recorded, then the exit code
        _write_failure(Path(out_dir), spec, _one_line(e) + " | " +
                       traceback.format_exc(limit=3).strip().splitlines()[-1])
        raise SystemExit(1) from None


def _ray_task(spec: RunSpec) -> RunResult:
    return _run_one(spec)


def execute(specs: list[RunSpec], out_dir: Path, *, workers: int = 1, use_ray: bool = False,
            run_timeout_s: float | None = None, ray_address: str | None = None,
            progress: bool = True) -> ExecSummary:
    """Run the specs not finished yet in `out_dir` (module docstring); returns the counts."""
    from tqdm import tqdm

    todo = [s for s in specs if load_result(out_dir, s) is None]
    skipped = len(specs) - len(todo)
    (out_dir / "runs").mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(todo), desc="runs", unit="run", disable=not progress)
    run = _run_ray if use_ray else _run_processes
    try:
        failed = run(todo, out_dir, max(1, workers), run_timeout_s, ray_address, bar)
    finally:
        bar.close()
    return ExecSummary(ran=len(todo) - failed, failed=failed, skipped=skipped)


def _run_processes(todo, out_dir, workers, timeout_s, _address, bar) -> int:
    ctx = multiprocessing.get_context("spawn")
    queue, running, failed = list(todo), {}, 0
    while queue or running:
        while queue and len(running) < workers:
            spec = queue.pop(0)
            proc = ctx.Process(target=_child, args=(spec, str(out_dir)), daemon=False)
            proc.start()
            running[proc] = (spec, time.monotonic())
        time.sleep(0.05)
        for proc, (spec, t0) in list(running.items()):
            over = timeout_s is not None and time.monotonic() - t0 > timeout_s
            if proc.is_alive() and not over:
                continue
            if proc.is_alive():
                proc.kill()
                proc.join()
                _write_failure(out_dir, spec, f"TimeoutError: run exceeded the per-run limit of "
                                              f"{timeout_s:g} s")
            else:
                proc.join()
            if proc.exitcode != 0 and load_failure(out_dir, spec) is None:
                _write_failure(out_dir, spec, f"ChildProcessError: run process died with exit "
                                              f"code {proc.exitcode}")
            failed += load_result(out_dir, spec) is None
            del running[proc]
            bar.update(1)
    return failed


def _run_ray(todo, out_dir, workers, timeout_s, address, bar) -> int:
    import ray

    if address:
        ray.init(address=address, ignore_reinit_error=True, log_to_driver=False)
        slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
    else:
        ray.init(ignore_reinit_error=True, num_cpus=workers, log_to_driver=False,
                 include_dashboard=False)
        slots = workers
    remote = ray.remote(max_calls=1, num_cpus=1, max_retries=0)(_ray_task)
    queue, running, failed = list(todo), {}, 0  # at most `slots` submitted: submitted = started
    while queue or running:
        while queue and len(running) < slots:
            spec = queue.pop(0)
            running[remote.remote(spec)] = (spec, time.monotonic())
        done, _ = ray.wait(list(running), num_returns=1, timeout=0.5)
        for ref in done:
            spec, _ = running.pop(ref)
            try:
                _write_result(out_dir, ray.get(ref))
            except Exception as e:  # noqa: BLE001 - a task's error is the run's failure
                cause = getattr(e, "cause", None) or e
                _write_failure(out_dir, spec, _one_line(cause))
                failed += 1
            bar.update(1)
        if timeout_s is not None:
            for ref, (spec, t0) in list(running.items()):
                if time.monotonic() - t0 > timeout_s:
                    ray.cancel(ref, force=True)
                    _write_failure(out_dir, spec, f"TimeoutError: run exceeded the per-run "
                                                  f"limit of {timeout_s:g} s")
                    del running[ref]
                    failed += 1
                    bar.update(1)
    return failed
