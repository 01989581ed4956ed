"""sim.dataset.lock: one writer per shard; the busy message names the holder's pid, and a lock
file its holder has not written yet (empty) reads as an unknown holder, not a crash."""

from __future__ import annotations

import os

import pytest

from sim.dataset.lock import ShardBusy, _holder, shard_lock


def test_second_writer_is_refused_with_the_holders_pid(tmp_path):
    with shard_lock(tmp_path, "s000") as path:
        assert path.read_text() == f"{os.getpid()}\n"
        # flock locks of two open file descriptions conflict, in one process too
        with pytest.raises(ShardBusy, match=rf"another writer \(pid {os.getpid()}\)"):
            with shard_lock(tmp_path, "s000", wait=False):
                pass
    with shard_lock(tmp_path, "s000", wait=False):  # released when the holder left
        pass


def test_empty_or_garbled_lock_file_is_an_unknown_holder(tmp_path):
    # the holder creates the file, takes the lock, then writes its pid: a reader in between
    # sees an empty file (two one-thread training runs building one raster cache hit this)
    empty = tmp_path / ".s000.lock"
    empty.write_text("")
    assert _holder(empty) == "?"
    empty.write_text("not-a-pid\n")
    assert _holder(empty) == "?"
    assert _holder(tmp_path / "missing.lock") == "?"
    empty.write_text("123\n")
    assert _holder(empty) == "123"
