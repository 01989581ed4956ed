"""Outputs checked before work: can a command write where it was told to, and may it?

Every command calls these before it starts its work, so a wrong `--out` costs a second, not the
results of a long run: `check_out_dir` (a folder that is created if needed and must be writable),
`check_out_file` (a file whose folder must be writable and which must not be a folder),
`check_run_dir` (a training run folder: an existing run needs `--resume` or `--overwrite`).
Each raises `OutputError`, whose str() is one line naming the flag and the path. And the one
atomic write (`atomic_path`, `write_text_atomic`, `write_bytes_atomic`): a file appears whole or
not at all, with the mode the umask gives (0644 under umask 022), as an ordinary file would.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from pathlib import Path

__all__ = ["OutputError", "atomic_path", "check_out_dir", "check_out_file", "check_run_dir",
           "write_bytes_atomic", "write_text_atomic"]


class OutputError(ValueError):
    """An output cannot or may not be written; str() is one line naming the flag and path."""


def _file_in_the_way(path: Path) -> Path | None:
    """The first existing non-folder among path and its parents (None when there is none)."""
    for p in (path, *path.parents):
        if p.exists():
            return None if p.is_dir() else p
    return None


def check_out_dir(path: str | Path, flag: str = "--out") -> Path:
    """Create folder `path` (and parents) and check that a file can be written in it. Returns
    the path. Raises OutputError when a file is in the way or the place is not writable."""
    path = Path(path)
    blocker = _file_in_the_way(path)
    if blocker is not None:
        raise OutputError(f"{flag} {path}: {blocker} is a file, not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise OutputError(f"{flag} {path}: cannot write there ({e.strerror or e})") from None
    return path


def check_out_file(path: str | Path, flag: str = "--out") -> Path:
    """Check that file `path` can be written: not a folder, its folder creatable and writable
    (the folder is created; the file is not). Returns the path. Raises OutputError."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{flag} {path}: is a folder, expected a file name")
    check_out_dir(path.parent, flag=f"{flag} {path}: folder")
    if path.exists():
        try:
            with path.open("ab"):
                pass
        except OSError as e:
            raise OutputError(f"{flag} {path}: cannot write it ({e.strerror or e})") from None
    return path


def check_run_dir(path: str | Path, *, resume: bool, overwrite: bool, flag: str = "--out",
                  can_resume: bool = True, markers: tuple[str, ...] = ("metrics.jsonl", "checkpoint.pt", "best.pt",
                                              "config.json")) -> Path:
    """A training run folder: refuse an existing run (a folder holding any of `markers`) unless
    `resume` or `overwrite` (both at once is refused too), then `check_out_dir`. `can_resume`
    says whether the command has a --resume (for the message). With overwrite
    the caller starts afresh (and truncates its logs). Returns the path. Raises OutputError."""
    path = Path(path)
    if resume and overwrite:
        raise OutputError("--resume and --overwrite exclude each other")
    if path.is_dir() and not (resume or overwrite):
        found = sorted(m for m in markers if (path / m).exists())
        if found:
            how = "--resume continues it, --overwrite replaces it" if can_resume else \
                "--overwrite replaces it (or choose another folder)"
            raise OutputError(f"{flag} {path}: already holds a run ({', '.join(found)}); {how}")
    return check_out_dir(path, flag)


def _umask() -> int:
    """The process umask, read without changing it where Linux tells it (/proc), else set and
    restored at once."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _final_mode(path: Path) -> int:
    """The mode an ordinary write would leave: an existing file's own, else 0666 less the umask."""
    try:
        return stat.S_IMODE(path.stat().st_mode)
    except OSError:
        return 0o666 & ~_umask()


@contextlib.contextmanager
def atomic_path(path: str | Path):
    """Yield a temporary path beside `path`; when the block ends without an error the file
    written there is synced to disk, given the mode an ordinary write would give it (an
    existing file's mode, else 0666 less the umask: the temporary file's 0600 does not survive)
    and replaces `path` in one rename (a reader never sees half a file); else it is removed.
    The one atomic write of the project: every command's result files go through it. Raises
    OSError when the folder cannot be written or `path` is a folder."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        yield Path(tmp)
        with open(tmp, "rb") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, _final_mode(path))
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_text_atomic(path: str | Path, text: str) -> None:
    """Write `text` to `path` through `atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


def write_bytes_atomic(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` through `atomic_path`."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
