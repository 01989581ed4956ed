"""The one atomic write (`sim.common.outputs.atomic_path`): a file appears whole or not at all and
ends with the mode an ordinary write gives it (0644 under umask 022, not the temporary file's
0600); an existing file keeps its mode; a failed write leaves nothing behind."""

from __future__ import annotations

import contextlib
import os
import stat

import pytest

from sim.common.outputs import atomic_path, write_bytes_atomic, write_text_atomic


@contextlib.contextmanager
def umask(mask: int):
    old = os.umask(mask)
    try:
        yield
    finally:
        os.umask(old)


def _mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


@pytest.mark.parametrize("mask, want", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_get_the_mode_the_umask_gives(tmp_path, mask, want):
    with umask(mask):
        write_text_atomic(tmp_path / "results.md", "| a |\n")
        write_bytes_atomic(tmp_path / "x.rrd", b"\x00\x01")
        with atomic_path(tmp_path / "errors.parquet") as tmp:
            tmp.write_bytes(b"PAR1")
        (tmp_path / "plain.txt").write_text("an ordinary file")
    for name in ("results.md", "x.rrd", "errors.parquet", "plain.txt"):
        assert _mode(tmp_path / name) == want, name
    assert (tmp_path / "results.md").read_text() == "| a |\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "errors.parquet", "plain.txt", "results.md", "x.rrd"]  # no temporary file left


def test_an_existing_file_keeps_its_mode_and_a_failed_write_leaves_it_alone(tmp_path):
    path = tmp_path / "eval.json"
    path.write_text("old")
    path.chmod(0o640)
    with umask(0o022):
        write_text_atomic(path, "new")
    assert _mode(path) == 0o640 and path.read_text() == "new"
    with pytest.raises(RuntimeError, match="half-way"):
        with atomic_path(path) as tmp:
            tmp.write_text("half")
            raise RuntimeError("half-way")
    assert path.read_text() == "new" and [p.name for p in tmp_path.iterdir()] == ["eval.json"]


def test_a_folder_in_the_way_is_an_oserror_and_leaves_no_temporary_file(tmp_path):
    (tmp_path / "runs.parquet").mkdir()
    with pytest.raises(IsADirectoryError):
        write_text_atomic(tmp_path / "runs.parquet", "x")
    assert [p.name for p in tmp_path.iterdir()] == ["runs.parquet"]


def test_a_checkpoint_gets_the_mode_the_umask_gives(tmp_path):
    torch = pytest.importorskip("torch")
    from predictor.models.checkpoint import export_checkpoint, save_checkpoint

    class Tiny(torch.nn.Linear):
        def config(self):
            return {"arch": "tiny"}

    with umask(0o022):
        save_checkpoint(tmp_path / "best.pt", Tiny(2, 2))
        export_checkpoint(tmp_path / "best.pt", tmp_path / "shipped.pt")
    assert _mode(tmp_path / "best.pt") == 0o644 and _mode(tmp_path / "shipped.pt") == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["best.pt", "shipped.pt"]
