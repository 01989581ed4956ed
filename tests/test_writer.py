"""The streaming shard writer (sim.dataset.writer.ShardWriter.stream) on ticks built in code:
same tables as the in-memory writer, row groups at fixed tick counts, same bytes, checksums in
meta.json, a unique staging folder that a failure removes; and generate's streamed sample counts
against the reader's."""

from __future__ import annotations

import hashlib
import json
import os

import numpy as np
import pyarrow.parquet as pq
import pytest

from sim.dataset import Shard, ShardWriter, list_shards
from sim.dataset.writer import staging_dir
from sim.dataset.counts import ShardCounts
from sim.tracking.tracker import Tracker
from sim.types import ActorStates, SignalStates
from tests.test_dataset import _map

FILES = ("map.parquet", "tracks.parquet", "signals.parquet")


def _ticks(n=230):
    """(frame, t_s, ActorStates, SignalStates) per tick: 5 actors entering and leaving at
    different frames (one leaves and comes back), tracked with dropouts by a seeded Tracker."""
    life = {"p0": (0, 230), "p1": (15, 120), "b0": (0, 90), "b1": (40, 230), "v0": (100, 200),
            "p2": (0, 60)}
    back = {"p2": (140, 230)}
    types = {"p": 0, "b": 1, "v": 2}
    tracker, out = Tracker(seed=4), []
    for f in range(n):
        ids = sorted(a for a, (lo, hi) in life.items()
                     if lo <= f < hi or (a in back and back[a][0] <= f < back[a][1]))
        t = (f + 1) * 0.1
        k = len(ids)
        st = ActorStates(np.array(ids, object), np.array([types[a[0]] for a in ids], np.int8),
                         np.array([[1.0 * t + i, 2.0 * i] for i, a in enumerate(ids)]).reshape(k, 2),
                         np.full(k, 0.2), np.full(k, 1.0), np.full(k, 1.0), np.full(k, 0.5))
        sig = SignalStates(np.array(["J"], object), np.array([f % 3], np.int32),
                           np.array(["rG"[f % 2]], "<U1"))
        out.append((f, t, st, tracker.step(t, st), sig))
    return out


def _stream(out_dir, name, ticks, row_group_ticks=25, on_flush=None):
    with ShardWriter.stream(out_dir, name, row_group_ticks=row_group_ticks,
                            on_flush=on_flush) as w:
        for f, t, st, trk, sig in ticks:
            w.add_tick(f, t, st, trk, sig)
        w.flush()
        return w.finish(_map(), {"scenario": "toy", "rows": w.rows})


def test_stream_equals_in_memory_tables_with_row_groups_every_n_ticks(tmp_path):
    ticks = _ticks()
    mem = ShardWriter()
    for f, t, st, trk, sig in ticks:
        mem.add_tick(f, t, st, trk, sig)
    want_tracks, want_signals = mem.tables()
    path = _stream(tmp_path, "toy_s000", ticks, row_group_ticks=25)
    tracks = pq.ParquetFile(path / "tracks.parquet")
    assert tracks.metadata.num_row_groups == 10  # 230 ticks / 25, the last one short
    frames = [tracks.read_row_group(i).column("frame").to_numpy() for i in range(10)]
    assert [(int(f.min()), int(f.max())) for f in frames] == \
        [(25 * i, min(25 * i + 24, 229)) for i in range(10)]
    assert pq.read_table(path / "tracks.parquet").equals(want_tracks)
    assert pq.read_table(path / "signals.parquet").equals(want_signals)
    shard = Shard.open(path)
    assert shard.meta["rows"] == want_tracks.num_rows
    assert shard.ground_truth(150).actor_ids.tolist() == ["b1", "p0", "p2", "v0"]


def test_meta_holds_sha256_of_each_file_and_bytes_repeat(tmp_path):
    ticks = _ticks()
    a, b = _stream(tmp_path, "a", ticks), _stream(tmp_path, "b", ticks)
    meta = json.loads((a / "meta.json").read_text())
    assert sorted(meta["files"]) == sorted(FILES)
    for f in FILES:
        assert meta["files"][f] == hashlib.sha256((a / f).read_bytes()).hexdigest()
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert (a / "meta.json").read_bytes() == (b / "meta.json").read_bytes()
    c = _stream(tmp_path, "c", ticks, row_group_ticks=30)  # other boundaries, other bytes
    assert (c / "tracks.parquet").read_bytes() != (a / "tracks.parquet").read_bytes()


def test_staging_folder_is_unique_per_process_and_removed_on_failure(tmp_path):
    one, two = staging_dir(tmp_path, "x"), staging_dir(tmp_path, "x")
    assert one != two and one.name.startswith(f".tmp-x-{os.getpid()}-")
    ticks = _ticks(40)
    with pytest.raises(RuntimeError, match="boom"):
        with ShardWriter.stream(tmp_path, "x", row_group_ticks=10) as w:
            for f, t, st, trk, sig in ticks:
                w.add_tick(f, t, st, trk, sig)
            assert any(p.name.startswith(".tmp-x-") for p in tmp_path.iterdir())
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []
    _stream(tmp_path, "x", ticks)
    with pytest.raises(FileExistsError, match="x: shard exists"):
        ShardWriter.stream(tmp_path, "x")
    # another process finishing the same shard first: this one refuses and cleans up
    w = ShardWriter.stream(tmp_path, "y")
    w.add_tick(*ticks[0][:3], ticks[0][3], ticks[0][4])
    (tmp_path / "y").mkdir()
    (tmp_path / "y" / "meta.json").write_text("{}")
    with pytest.raises(FileExistsError):
        w.finish(_map(), {})
    assert sorted(p.name for p in tmp_path.iterdir()) == ["x", "y"]
    assert [p.name for p in list_shards(tmp_path)] == ["x"]


def test_streamed_sample_counts_match_the_reader(tmp_path):
    """generate's per-row-group counts (with the carried tail of HISTORY + HORIZON frames) give
    the counts of Shard.samples on the whole shard, for row groups shorter than a sample."""
    ticks = _ticks()
    counts = ShardCounts()
    shard = Shard.open(_stream(tmp_path, "toy_s000", ticks, row_group_ticks=17,
                               on_flush=counts.add))
    counts.close()
    want = {"pedestrian": 0, "bicycle": 1, "vehicle": 2}
    got = {k: v for k, v in counts.samples.items()}
    for label, t in want.items():
        assert got[label] == len(shard.samples((t,))), label
    assert sum(got.values()) > 300  # the toy run has samples of every type
    assert all(got[label] > 0 for label in want)
    assert counts.actors == {"bicycle": 2, "pedestrian": 3, "vehicle": 1}
