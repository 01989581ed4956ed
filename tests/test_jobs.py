"""The one job runner (`sim.common.jobs`): outcomes in item order, the worker guards (one BLAS
thread, death with the parent) applied to every worker, one-line errors, a dead worker and an
over-time job reported, and the command's own environment left as it was."""

from __future__ import annotations

import os
import signal
import time

import pytest

from sim.common.jobs import JobOutcome, run_jobs
from sim.common.workers import ONE_THREAD_ENV, JobError


def _job(x):
    """A job for the runner: environment and parent as the worker sees them."""
    if x == "raise":
        raise ValueError("bad\nitem")
    if x == "job-error":
        raise JobError("made with other settings", 2)
    if x == "die":
        os.kill(os.getpid(), signal.SIGKILL)
    if x == "sleep":
        time.sleep(60)
    return {"x": x, "env": {k: os.environ.get(k) for k in ONE_THREAD_ENV}, "pid": os.getpid(),
            "ppid": os.getppid()}


def test_outcomes_come_back_in_item_order_with_the_guards_set(monkeypatch):
    for k in ONE_THREAD_ENV:
        monkeypatch.setenv(k, "7")  # what the command has: the workers get 1 all the same
    done = []
    out = run_jobs(_job, [1, 2, 3], workers=2, on_done=lambda i, o: done.append(i))
    assert [o.value["x"] for o in out] == [1, 2, 3] and all(o.ok for o in out)
    assert all(o.value["env"] == ONE_THREAD_ENV for o in out)
    assert all(o.value["ppid"] == os.getpid() for o in out)  # children of this process
    assert len({o.value["pid"] for o in out}) == 3  # a fresh worker per job
    assert sorted(done) == [0, 1, 2]
    assert {k: os.environ[k] for k in ONE_THREAD_ENV} == {k: "7" for k in ONE_THREAD_ENV}


def test_failures_are_one_line_outcomes_and_the_other_jobs_finish():
    out = run_jobs(_job, ["raise", "job-error", "die", 4], workers=2)
    assert str(out[0].error) == "ValueError: bad item" and out[0].error.code == 1
    assert str(out[1].error) == "made with other settings" and out[1].error.code == 2
    assert str(out[2].error) == ("ChildProcessError: the job's process died with exit code "
                                 f"-{int(signal.SIGKILL)}")
    assert out[3] == JobOutcome(value=out[3].value) and out[3].value["x"] == 4


def test_a_job_past_its_time_limit_is_killed():
    start = time.monotonic()
    out = run_jobs(_job, ["sleep", 5], workers=2, timeout_s=3.0)
    assert str(out[0].error) == "TimeoutError: run exceeded the per-run limit of 3 s"
    assert out[1].value["x"] == 5 and time.monotonic() - start < 30
