"""One writer per shard: a per-shard lock file, private staging folders, an atomic publish.

`shard_lock(out_dir, name)` holds an exclusive `fcntl.flock` on ``out_dir/.<name>.lock`` (the
kernel drops it when the holder dies, even by kill -9, so a lock is never stale). While it is
held, `stage_dir` gives a staging folder unique to the process (``.stage-<name>-<pid>-<hex>``),
`publish` moves a finished shard from it to ``out_dir/<name>`` (replacing an old one: the old
folder is first renamed aside, so readers see the old shard or the new one, never a mix) and
`clean_stale` removes what killed writers of that shard left behind.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import re
import secrets
import shutil
import sys
from pathlib import Path

from sim.common.workers import JobError

__all__ = ["ShardBusy", "clean_stale", "publish", "shard_lock", "stage_dir"]


class ShardBusy(JobError):
    """Another process holds the shard's lock (and the caller chose not to wait); exit code 2."""

    def __init__(self, message: str, code: int = 2):
        super().__init__(message, code)


def _holder(path: Path) -> str:
    """The pid written in the lock file, or "?" (unreadable, or empty: its holder took the lock
    and has not written its pid yet)."""
    with contextlib.suppress(OSError, ValueError, IndexError):
        return str(int(path.read_text().split()[0]))
    return "?"


@contextlib.contextmanager
def shard_lock(out_dir: Path, name: str, *, wait: bool = True, who: str = "sim.generate"):
    """Hold the lock of shard `name` under `out_dir` (created). With wait=False raise ShardBusy
    when another process holds it; with wait=True print one line to stderr and block."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f".{name}.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = _holder(path)
            if not wait:
                raise ShardBusy(f"{out_dir / name}: another writer (pid {holder}) is making this "
                                "shard; wait for it or use another --out") from None
            print(f"{who}: {name}: waiting for pid {holder}, which is writing it",
                  file=sys.stderr, flush=True)
            fcntl.flock(fd, fcntl.LOCK_EX)
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        yield path
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def _leftovers(out_dir: Path, name: str) -> list[Path]:
    pattern = re.compile(rf"^\.(stage|old)-{re.escape(name)}-\d+-[0-9a-f]+$")
    return [p for p in Path(out_dir).iterdir() if pattern.match(p.name)]


def clean_stale(out_dir: Path, name: str) -> int:
    """Remove the staging / replaced folders of shard `name` that killed writers left; call with
    the shard's lock held. Returns how many were removed."""
    found = _leftovers(out_dir, name)
    for p in found:
        shutil.rmtree(p, ignore_errors=True)
    return len(found)


def stage_dir(out_dir: Path, name: str) -> Path:
    """A new, empty staging folder for shard `name`, unique to this process."""
    path = Path(out_dir) / f".stage-{name}-{os.getpid()}-{secrets.token_hex(4)}"
    path.mkdir()
    return path


def publish(staged: Path, final: Path) -> None:
    """Move the finished shard folder `staged` to `final` (same file system); an existing
    `final` is renamed aside first and deleted after. Call with the shard's lock held."""
    final = Path(final)
    old = None
    if final.exists() or final.is_symlink():
        old = final.parent / f".old-{final.name}-{os.getpid()}-{secrets.token_hex(4)}"
        os.replace(final, old)
    os.replace(staged, final)
    if old is not None:
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            old.unlink(missing_ok=True)
