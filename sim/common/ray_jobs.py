"""`sim.generate --ray`: the same shard jobs as the process pool, one Ray task each.

A task runs `sim.generate.run_job` (passed in) unchanged: the shard lock, staging folder,
identity stamp and atomic publish all happen in the task, in a fresh worker process
(`max_calls=1`: libsumo is one simulation per process) with one BLAS thread
(`sim.common.workers.ONE_THREAD_ENV`, as the process pool: the same seed gives the same bytes). So a
shard made by Ray is byte-identical to one made by `--workers N`
(tests/test_generate.py::test_ray_makes_the_same_shard_bytes_as_the_process_pool). On a cluster
(`--ray-address HOST:PORT`) `--out` must be a folder every node sees at the same path (a shared
file system); the tasks write there directly.

Errors: a job's JobError comes back as that JobError (first failed job, in job order, after every
job has ended); a task that dies (worker killed, node lost) is a JobError naming the shard.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from sim.common.workers import ONE_THREAD_ENV, JobError

__all__ = ["RAY_MISSING", "check_ray_address", "run_jobs_ray"]

RAY_MISSING = "--ray needs Ray: pip install '.[ray]'"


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


def run_jobs_ray(run_job: Callable, jobs: list, workers: int = 1, address: str | None = None,
                 progress: bool = True) -> list:
    """Run `run_job(job)` (sim.generate.run_job) for every job (sim.generate.ShardJob) as a Ray
    task; its summaries in job order.

    `address` None starts a local Ray instance with `workers` CPUs (and shuts it down after);
    otherwise joins that cluster, whose CPUs bound the parallelism. Raises JobError (code 2) when
    Ray is not installed or cannot start, and the first job's JobError when jobs fail.
    """
    try:
        import ray
    except ImportError:
        raise JobError(RAY_MISSING, 2) from None
    from tqdm import tqdm

    # Per-shard progress bars would come from many nodes at once: one bar over shards instead.
    jobs = [dataclasses.replace(j, out_dir=Path(j.out_dir).resolve(), progress=False)
            for j in jobs]
    if address:
        check_ray_address(address)
    started_here = not ray.is_initialized()
    if address and not started_here:  # ray.init would keep the session this process has
        raise JobError(f"Ray is already initialised in this process; it cannot join {address} "
                       f"as well", 2)
    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        elif started_here:
            ray.init(num_cpus=max(1, workers), include_dashboard=False, log_to_driver=False)
    except Exception as e:  # noqa: BLE001 - any start failure is one line for the user
        raise JobError(f"Ray could not start ({'address ' + address if address else 'local'}): "
                       f"{type(e).__name__}: {e}", 2) from None
    try:
        remote = ray.remote(num_cpus=1, max_calls=1, max_retries=0,
                            runtime_env={"env_vars": ONE_THREAD_ENV})(run_job)
        refs = [remote.remote(j) for j in jobs]
        index = {ref: i for i, ref in enumerate(refs)}
        results: list = [None] * len(jobs)
        pending = list(refs)
        with tqdm(total=len(jobs), desc="shards (ray)", unit="shard",
                  disable=not progress) as bar:
            while pending:
                done, pending = ray.wait(pending, num_returns=1)
                for ref in done:
                    i = index[ref]
                    try:
                        results[i] = ray.get(ref)
                    except Exception as e:  # noqa: BLE001 - kept; raised in job order below
                        cause = getattr(e, "cause", None)
                        results[i] = cause if isinstance(cause, JobError) else JobError(
                            f"shard job {jobs[i].scenario} seed {jobs[i].seed} died in Ray: "
                            f"{type(e).__name__}: {e}")
                    bar.update(1)
    finally:
        if started_here:  # a local instance stops; a cluster is only disconnected from
            ray.shutdown()
    for r in results:
        if isinstance(r, JobError):
            raise r
    return results
