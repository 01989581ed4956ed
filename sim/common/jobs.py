"""One job runner: every job in a fresh process (spawn) or a Ray task, the worker guards in one place.

`run_jobs(fn, items, workers=..., ray=..., ray_address=..., timeout_s=..., on_done=...)` calls
`fn(item)` for every item and returns one `JobOutcome` per item, in item order. `sim.generate`
(shard jobs) and `metrics.batch` (closed-loop runs) both run their work through it.

Every job gets a fresh worker (libsumo is one simulation per process): a spawn-context process
of its own (`--workers N` at a time), or a Ray task with `max_calls=1`. The guards are applied
here and only here, to both:
- one BLAS / OpenMP thread (`ONE_THREAD_ENV`, in the worker's environment from its start:
  multi-threaded reductions change the last bits of the UKF, and the same seed must give the
  same bytes);
- death with the parent (`die_with_parent`: a worker never outlives the command after a kill -9;
  a Ray worker dies with its raylet);
- one-line errors: whatever a job raises comes back as a `JobError` (its exit status kept), a
  worker that dies is a JobError naming its exit code, a job past `timeout_s` is killed (Ray:
  cancelled) and is a TimeoutError line.

Ray is started and shut down in one place (`ray_session`): without an address a local instance
with `workers` CPUs whose processes (GCS, raylet, workers) listen on 127.0.0.1 only, shut down
when the jobs end (so no Ray process is left); with `HOST:PORT` the cluster is joined and left.
"""

from __future__ import annotations

import contextlib
import dataclasses
import multiprocessing
import multiprocessing.connection
import os
import time
from typing import Any, Callable, Iterator

from sim.common.workers import ONE_THREAD_ENV, JobError, die_with_parent

__all__ = ["JobOutcome", "MAX_WORKERS", "RAY_MISSING", "check_ray_address", "ray_session",
           "run_jobs"]

MAX_WORKERS = 256  # workers at a time (the commands' --workers bound)
RAY_MISSING = "--ray needs Ray: pip install '.[ray]'"
LOOPBACK = "127.0.0.1"
_POLL_S = 0.2


@dataclasses.dataclass(frozen=True)
class JobOutcome:
    """What one job gave: `value` (fn's return value) or `error` (a one-line JobError)."""

    value: Any = None
    error: JobError | None = None

    @property
    def ok(self) -> bool:
        return self.error is None


def _as_job_error(e: BaseException) -> JobError:
    return e if isinstance(e, JobError) else JobError(f"{type(e).__name__}: {e}")


def _guarded(fn: Callable, item, parent_pid: int) -> JobOutcome:
    """fn(item) as an outcome, in a worker whose guards are set (parent death, one thread)."""
    die_with_parent(parent_pid)
    os.environ.update(ONE_THREAD_ENV)  # for what the job starts itself
    try:
        return JobOutcome(value=fn(item))
    except BaseException as e:  # noqa: BLE001 - every failure is one line for the parent
        return JobOutcome(error=_as_job_error(e))


def _process_main(fn: Callable, item, conn, parent_pid: int) -> None:
    """Entry point of a spawned worker: run the job, send its outcome to the parent."""
    outcome = _guarded(fn, item, parent_pid)
    try:
        conn.send(outcome)
    except Exception as e:  # noqa: BLE001 - an unpicklable value is the job's failure
        conn.send(JobOutcome(error=JobError(f"{type(e).__name__}: cannot send the result: {e}")))
    conn.close()


@contextlib.contextmanager
def _environment(extra: dict) -> Iterator[None]:
    """os.environ with `extra` set, restored afterwards (children started inside inherit it)."""
    old = {k: os.environ.get(k) for k in extra}
    os.environ.update(extra)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _timeout_error(timeout_s: float) -> JobError:
    return JobError(f"TimeoutError: run exceeded the per-run limit of {timeout_s:g} s")


def _run_processes(fn, items, workers, timeout_s, finish) -> None:
    ctx = multiprocessing.get_context("spawn")
    queue, running = list(enumerate(items)), {}  # proc -> (index, connection, start)
    try:
        while queue or running:
            while queue and len(running) < workers:
                i, item = queue.pop(0)
                recv, send = ctx.Pipe(duplex=False)
                proc = ctx.Process(target=_process_main, args=(fn, item, send, os.getpid()))
                with _environment(ONE_THREAD_ENV):
                    proc.start()
                send.close()
                running[proc] = (i, recv, time.monotonic())
            multiprocessing.connection.wait(
                [c for _, c, _ in running.values()] + [p.sentinel for p in running], _POLL_S)
            for proc, (i, conn, t0) in list(running.items()):
                outcome = None
                if conn.poll():
                    try:
                        outcome = conn.recv()
                    except (EOFError, OSError):
                        outcome = None
                elif proc.is_alive():
                    if timeout_s is None or time.monotonic() - t0 <= timeout_s:
                        continue
                    proc.kill()
                    outcome = JobOutcome(error=_timeout_error(timeout_s))
                proc.join()
                conn.close()
                if outcome is None:
                    outcome = JobOutcome(error=JobError(
                        f"ChildProcessError: the job's process died with exit code {proc.exitcode}"))
                del running[proc]
                finish(i, outcome)
    finally:
        for proc in running:  # interrupted: no worker outlives the runner
            proc.kill()
            proc.join()


def check_ray_address(address: str, timeout_s: float = 5.0) -> None:
    """JobError (code 2) unless HOST:PORT accepts a TCP connection: Ray itself retries an
    unreachable address for minutes without a word."""
    import socket

    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise JobError(f"--ray-address must be HOST:PORT, got {address!r}", 2)
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise JobError(f"--ray-address {address}: no Ray head answers there ({e}); start one "
                       f"with `ray start --head --port {port}`", 2) from None


def _init_local(ray, workers: int) -> None:
    """ray.init of a local instance on loopback. Ray 2.x turns `_node_ip_address='127.0.0.1'`
    into the machine's routable address, and its gRPC servers (GCS, raylet, workers) listen on
    every interface unless the node address is loopback; the node address comes from
    `ray._private.services.get_node_ip_address`, which answers 127.0.0.1 when Ray's
    `ENABLE_RAY_CLUSTER` constant is off. So it is switched off while the instance starts, and
    the node address is checked afterwards (JobError if Ray chose another one)."""
    try:
        from ray._private import ray_constants
    except ImportError:  # pragma: no cover - another Ray layout: the check below decides
        ray_constants = None
    before = getattr(ray_constants, "ENABLE_RAY_CLUSTER", None)
    if ray_constants is not None:
        ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        with _environment({"RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER": "0"}):
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
    finally:
        if ray_constants is not None:
            ray_constants.ENABLE_RAY_CLUSTER = before
    node_ip = ray.util.get_node_ip_address()
    if node_ip != LOOPBACK:
        ray.shutdown()
        raise JobError(f"a local Ray would listen on {node_ip}, not {LOOPBACK}: refused", 2)


@contextlib.contextmanager
def ray_session(*, workers: int = 1, address: str | None = None):
    """Ray for the length of a `with` block: a local instance on 127.0.0.1 with `workers` CPUs
    (address None), or the cluster at HOST:PORT; shut down (left) afterwards. Yields the ray
    module. Raises JobError (code 2) when Ray is not installed, cannot start, or is already
    initialised in this process."""
    try:
        import ray
    except ImportError:
        raise JobError(RAY_MISSING, 2) from None
    if address:
        check_ray_address(address)
    if ray.is_initialized():
        raise JobError("Ray is already initialised in this process: the job runner starts "
                       "and stops its own", 2)
    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            _init_local(ray, workers)
    except JobError:
        raise
    except Exception as e:  # noqa: BLE001 - any start failure is one line for the user
        raise JobError(f"Ray could not start ({'address ' + address if address else 'local'}): "
                       f"{type(e).__name__}: {e}", 2) from None
    try:
        yield ray
    finally:
        ray.shutdown()


def _ray_entry(fn: Callable, item) -> JobOutcome:
    """A Ray task: the job in a worker that dies with its raylet."""
    return _guarded(fn, item, os.getppid())


def _run_ray(fn, items, workers, timeout_s, finish, address) -> None:
    with ray_session(workers=workers, address=address) as ray:
        slots = workers
        if address:
            slots = max(1, int(ray.cluster_resources().get("CPU", workers)))
        remote = ray.remote(num_cpus=1, max_calls=1, max_retries=0,
                            runtime_env={"env_vars": dict(ONE_THREAD_ENV)})(_ray_entry)
        queue, running = list(enumerate(items)), {}  # at most `slots` submitted: all started
        while queue or running:
            while queue and len(running) < slots:
                i, item = queue.pop(0)
                running[remote.remote(fn, item)] = (i, time.monotonic())
            done, _ = ray.wait(list(running), num_returns=1, timeout=_POLL_S)
            for ref in done:
                i, _ = running.pop(ref)
                try:
                    outcome = ray.get(ref)
                except Exception as e:  # noqa: BLE001 - the task's worker died
                    outcome = JobOutcome(error=JobError(f"the job died in Ray: "
                                                        f"{type(e).__name__}: {e}"))
                finish(i, outcome)
            for ref, (i, t0) in list(running.items()):
                if timeout_s is not None and time.monotonic() - t0 > timeout_s:
                    ray.cancel(ref, force=True)
                    del running[ref]
                    finish(i, JobOutcome(error=_timeout_error(timeout_s)))


def run_jobs(fn: Callable, items: list, *, workers: int = 1, ray: bool = False,
             ray_address: str | None = None, timeout_s: float | None = None,
             on_done: Callable[[int, JobOutcome], None] | None = None,
             progress: str | None = None) -> list[JobOutcome]:
    """`fn(item)` for every item, each in a fresh guarded worker (module docstring), `workers`
    at a time (on a cluster: its CPUs). `fn` must be importable by name (a module-level
    function) and items picklable. `on_done(index, outcome)` is called in this process as each
    job ends; `progress`, when given, labels one progress bar over the jobs. Returns the
    outcomes in item order. Raises JobError (code 2) when Ray is asked for and cannot start."""
    from tqdm import tqdm

    outcomes: list[JobOutcome | None] = [None] * len(items)
    with tqdm(total=len(items), desc=progress, unit="job", disable=progress is None) as bar:
        def finish(i: int, outcome: JobOutcome) -> None:
            outcomes[i] = outcome
            if on_done is not None:
                on_done(i, outcome)
            bar.update(1)

        if ray or ray_address:
            _run_ray(fn, items, max(1, workers), timeout_s, finish, ray_address)
        else:
            _run_processes(fn, items, max(1, workers), timeout_s, finish)
    return outcomes
