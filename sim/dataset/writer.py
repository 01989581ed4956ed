"""Writing shards: `ShardWriter` takes the ground truth, detections, tracks and signals of each
tick and either collects them in memory (`ShardWriter()`, then `tables` / `write`) or streams
them to Parquet row groups as the simulation runs (`ShardWriter.stream(out_dir, name)`, then
`finish`); `write_shard` writes whole tables as a shard.

Both ways are atomic: files go to a staging folder `out_dir/.tmp-<name>-<pid>-<hex>` (unique per
process, so two processes never share one) that is renamed to `out_dir/name` at the end and
removed on any failure. meta.json carries `"files": {file: sha256}` of the three Parquet files.
Bytes are deterministic: no timestamps, fixed compression, and streamed row groups end every
`row_group_ticks` ticks (a count of ticks, never a memory threshold), so one scenario and seed
give the same bytes whatever the worker count.
"""

from __future__ import annotations

import hashlib
import json
import os
import secrets
import shutil
from pathlib import Path
from typing import Callable

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sim.dataset.map_table import map_to_table
from sim.dataset.schema import SIGNAL_SCHEMA, TRACK_SCHEMA
from sim.hdmap import HDMap
from sim.types import ActorType

__all__ = ["ROW_GROUP_TICKS", "ShardWriter", "staging_dir", "write_shard"]

_LABELS = np.array([t.label for t in ActorType], dtype=object)
ROW_GROUP_TICKS = 600  # ticks per streamed row group (60 s at 0.1 s: ~50k rows in urban_grid)
_PARQUET = dict(compression="zstd")  # every shard file is written with these options
# Dictionary pages only for the string columns: on float columns Parquet's dictionary attempt
# (abandoned once the dictionary grows) cost 4x the write time and made files ~40 % larger.
_DICT = {"tracks": ["actor_id", "actor_type"], "signals": ["tls_id", "state"]}
_HASHED = ("map.parquet", "tracks.parquet", "signals.parquet")


def _array(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """One column: strings go through a list (~10x faster than an object array), numbers are
    converted at their NumPy dtype, then cast to the schema type (float64 -> float32)."""
    if values.dtype == object:
        return pa.array(values.tolist(), type=type_)
    arr = pa.array(values)
    return arr if arr.type == type_ else arr.cast(type_)


def _table(store: dict[str, list], schema: pa.Schema) -> pa.Table:
    if not store:
        return schema.empty_table()
    return pa.table({f.name: _array(np.concatenate(store[f.name]), f.type) for f in schema})


def staging_dir(out_dir: Path, name: str) -> Path:
    """A fresh staging folder path for shard `name`: `.tmp-<name>-<pid>-<8 hex>` under out_dir
    (never shared between processes; list_shards skips dot folders)."""
    return Path(out_dir) / f".tmp-{name}-{os.getpid()}-{secrets.token_hex(4)}"


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _finish_folder(tmp: Path, final: Path, meta: dict) -> Path:
    """Write meta.json (with the files' sha256) into `tmp` and rename it to `final`."""
    meta = {**meta, "files": {f: _sha256(tmp / f) for f in _HASHED}}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
    try:
        os.rename(tmp, final)
    except OSError as e:
        if final.exists():  # another process finished the same shard first
            raise FileExistsError(f"{final}: shard exists") from e
        raise
    return final


class ShardWriter:
    """Per-tick shard rows (`add_tick`), kept in memory or streamed to Parquet row groups.

    `ShardWriter()` collects everything; `tables()` builds the tables and `write()` writes them.
    `ShardWriter.stream(out_dir, name)` opens the staging folder at once and writes a row group of
    tracks.parquet and signals.parquet every `row_group_ticks` ticks, so memory stays bounded by
    one row group whatever the duration; `finish(hdmap, meta)` writes the last row group, the map
    and meta.json and renames the folder; `abort()` (or leaving a `with` block by an exception)
    removes it. `on_flush(tracks)` is called with every streamed tracks row group (pa.Table).
    """

    def __init__(self):
        self._tracks: dict[str, list] = {}
        self._signals: dict[str, list] = {}
        self._tmp: Path | None = None
        self._final: Path | None = None
        self._writers: dict[str, pq.ParquetWriter] = {}
        self._ticks_buffered = 0
        self.row_group_ticks = ROW_GROUP_TICKS
        self.on_flush: Callable[[pa.Table], None] | None = None
        self.rows = 0  # track rows added so far

    @classmethod
    def stream(cls, out_dir: Path, name: str, *, row_group_ticks: int = ROW_GROUP_TICKS,
               on_flush: Callable[[pa.Table], None] | None = None) -> "ShardWriter":
        """A streaming writer for shard out_dir/name. Raises FileExistsError when it exists."""
        if row_group_ticks < 1:
            raise ValueError(f"ShardWriter.stream: row_group_ticks must be >= 1, got {row_group_ticks}")
        out_dir = Path(out_dir)
        final = out_dir / name
        if final.exists():
            raise FileExistsError(f"{final}: shard exists")
        out_dir.mkdir(parents=True, exist_ok=True)
        self = cls()
        self.row_group_ticks, self.on_flush, self._final = int(row_group_ticks), on_flush, final
        self._tmp = staging_dir(out_dir, name)
        self._tmp.mkdir()
        try:
            self._writers = {
                key: pq.ParquetWriter(self._tmp / f"{key}.parquet", schema,
                                      use_dictionary=_DICT[key], **_PARQUET)
                for key, schema in (("tracks", TRACK_SCHEMA), ("signals", SIGNAL_SCHEMA))}
        except BaseException:
            self.abort()
            raise
        return self

    @property
    def streaming(self) -> bool:
        return self._tmp is not None

    @staticmethod
    def _add(store: dict[str, list], **cols) -> None:
        for k, v in cols.items():
            store.setdefault(k, []).append(v)

    def add_tick(self, frame: int, t_s: float, actors, tracked, signals) -> None:
        """One tick: `actors` (ActorStates, ground truth), `tracked` (the tracker's
        `TrackedFrame` for the same actors in the same order), `signals` (SignalStates)."""
        n = actors.num
        if n:
            xy, det, trk = actors.xy_m, tracked.det_xy_m, tracked.xy_m
            vel, acc = tracked.vel_mps, tracked.acc_mps2
            self._add(self._tracks, frame=np.full(n, frame, np.int64), t=np.full(n, t_s),
                      actor_id=actors.actor_ids, actor_type=_LABELS[actors.actor_type],
                      length=actors.length_m, width=actors.width_m, gt_x=xy[:, 0],
                      gt_y=xy[:, 1], gt_heading=actors.heading_rad,
                      gt_speed=actors.speed_mps, det_valid=tracked.det_valid,
                      det_x=det[:, 0], det_y=det[:, 1],
                      det_heading=tracked.det_heading_rad, trk_valid=tracked.trk_valid,
                      trk_x=trk[:, 0], trk_y=trk[:, 1], trk_vx=vel[:, 0], trk_vy=vel[:, 1],
                      trk_ax=acc[:, 0], trk_ay=acc[:, 1],
                      trk_heading=tracked.heading_rad, trk_heading_rate=tracked.heading_rate_rps)
            self.rows += n
        m = len(signals.tls_id)
        if m:
            self._add(self._signals, frame=np.full(m, frame, np.int64), tls_id=signals.tls_id,
                      link_index=signals.link_index, state=signals.state)
        if self._tmp is not None:
            self._ticks_buffered += 1
            if self._ticks_buffered >= self.row_group_ticks:
                self.flush()

    def flush(self) -> None:
        """Streaming writer: write the ticks buffered since the last row group as one row group
        of each file (no-op when none). `add_tick` calls it every `row_group_ticks` ticks; call
        it yourself only at the end (before reading counts that `on_flush` gathers)."""
        if not self.streaming:
            raise RuntimeError("ShardWriter.flush: only for a writer made by ShardWriter.stream")
        if not self._ticks_buffered:
            return
        self._ticks_buffered = 0
        tracks, signals = self.tables()
        self._tracks, self._signals = {}, {}
        for key, table in (("tracks", tracks), ("signals", signals)):
            if table.num_rows:
                self._writers[key].write_table(table, row_group_size=table.num_rows)
        if self.on_flush is not None and tracks.num_rows:
            self.on_flush(tracks)

    def tables(self) -> tuple[pa.Table, pa.Table]:
        """(tracks, signals) tables of the buffered ticks, exactly TRACK_SCHEMA / SIGNAL_SCHEMA
        columns (all ticks for an in-memory writer)."""
        return _table(self._tracks, TRACK_SCHEMA), _table(self._signals, SIGNAL_SCHEMA)

    def write(self, out_dir: Path, name: str, hdmap: HDMap, meta: dict) -> Path:
        """`write_shard` of the collected tables (in-memory writer); returns the shard folder."""
        if self.streaming:
            raise RuntimeError("ShardWriter.write: a streaming writer ends with finish()")
        tracks, signals = self.tables()
        return write_shard(out_dir, name, hdmap, tracks, signals, meta)

    def finish(self, hdmap: HDMap, meta: dict) -> Path:
        """Streaming writer: write the last row group, map.parquet and meta.json (plus
        "files": sha256 of each Parquet file), rename the staging folder; returns the shard
        folder. Raises FileExistsError when another process finished the shard first."""
        if not self.streaming:
            raise RuntimeError("ShardWriter.finish: only for a writer made by ShardWriter.stream")
        try:
            self.flush()
            for w in self._writers.values():
                w.close()
            self._writers = {}
            pq.write_table(map_to_table(hdmap), self._tmp / "map.parquet", **_PARQUET)
            path = _finish_folder(self._tmp, self._final, meta)
        except BaseException:
            self.abort()
            raise
        self._tmp = None
        return path

    def abort(self) -> None:
        """Close the files and remove the staging folder (nothing half-written stays)."""
        for w in self._writers.values():
            try:
                w.close()
            except Exception:  # the folder goes anyway
                pass
        self._writers = {}
        if self._tmp is not None:
            shutil.rmtree(self._tmp, ignore_errors=True)
            self._tmp = None

    def __enter__(self) -> "ShardWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._tmp is not None:  # an exception, or finish() never called
            self.abort()


def write_shard(out_dir: Path, name: str, hdmap: HDMap, tracks: pa.Table, signals: pa.Table,
                meta: dict) -> Path:
    """Write one shard atomically: files go to a staging folder (`staging_dir`) renamed to
    out_dir/name at the end; meta.json gets "files": sha256 of the Parquet files.

    `tracks` / `signals` are written as given (ShardWriter.tables builds them to the schema).
    Raises FileExistsError when the shard already exists (callers skip finished shards).
    """
    out_dir = Path(out_dir)
    final = out_dir / name
    if final.exists():
        raise FileExistsError(f"{final}: shard exists")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = staging_dir(out_dir, name)
    tmp.mkdir()
    try:
        pq.write_table(map_to_table(hdmap), tmp / "map.parquet", **_PARQUET)
        pq.write_table(tracks, tmp / "tracks.parquet", row_group_size=1 << 20,
                       use_dictionary=_DICT["tracks"], **_PARQUET)
        pq.write_table(signals, tmp / "signals.parquet", use_dictionary=_DICT["signals"],
                       **_PARQUET)
        return _finish_folder(tmp, final, meta)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
