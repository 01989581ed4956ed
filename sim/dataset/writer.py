"""Writing shards: `ShardWriter` collects the ground truth, detections, tracks and signals of
each tick and builds the tables of `sim.dataset.schema`; `write_shard` writes a shard folder
atomically (temp folder + rename) with deterministic bytes.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sim.dataset.map_table import map_to_table
from sim.dataset.schema import SIGNAL_SCHEMA, TRACK_SCHEMA
from sim.hdmap import HDMap
from sim.types import ActorType

__all__ = ["ShardWriter", "write_shard"]

_LABELS = np.array([t.label for t in ActorType], dtype=object)


def _array(values: np.ndarray, type_: pa.DataType) -> pa.Array:
    """One column: strings go through a list (~10x faster than an object array), numbers are
    converted at their NumPy dtype, then cast to the schema type (float64 -> float32)."""
    if values.dtype == object:
        return pa.array(values.tolist(), type=type_)
    arr = pa.array(values)
    return arr if arr.type == type_ else arr.cast(type_)


def _table(store: dict[str, list], schema: pa.Schema) -> pa.Table:
    if not store:
        return pa.table({f.name: pa.array([], type=f.type) for f in schema})
    return pa.table({f.name: _array(np.concatenate(store[f.name]), f.type) for f in schema})


class ShardWriter:
    """Accumulates per-tick arrays (`add_tick`), concatenated once into the shard tables
    (`tables`) or written as a shard (`write`)."""

    def __init__(self):
        self._tracks: dict[str, list] = {}
        self._signals: dict[str, list] = {}

    @staticmethod
    def _add(store: dict[str, list], **cols) -> None:
        for k, v in cols.items():
            store.setdefault(k, []).append(v)

    def add_tick(self, frame: int, t_s: float, actors, tracked, signals) -> None:
        """One tick: `actors` (ActorStates, ground truth), `tracked` (the tracker's
        `TrackedFrame` for the same actors in the same order), `signals` (SignalStates)."""
        n = actors.num
        if n:
            self._add(self._tracks, frame=np.full(n, frame, np.int64), t=np.full(n, t_s),
                      actor_id=actors.actor_ids, actor_type=_LABELS[actors.actor_type],
                      length=actors.length_m, width=actors.width_m, gt_x=actors.xy_m[:, 0],
                      gt_y=actors.xy_m[:, 1], gt_heading=actors.heading_rad,
                      gt_speed=actors.speed_mps, det_valid=tracked.det_valid,
                      det_x=tracked.det_xy_m[:, 0], det_y=tracked.det_xy_m[:, 1],
                      det_heading=tracked.det_heading_rad, trk_valid=tracked.trk_valid,
                      trk_x=tracked.xy_m[:, 0], trk_y=tracked.xy_m[:, 1],
                      trk_vx=tracked.vel_mps[:, 0], trk_vy=tracked.vel_mps[:, 1],
                      trk_ax=tracked.acc_mps2[:, 0], trk_ay=tracked.acc_mps2[:, 1],
                      trk_heading=tracked.heading_rad, trk_heading_rate=tracked.heading_rate_rps)
        m = len(signals.tls_id)
        if m:
            self._add(self._signals, frame=np.full(m, frame, np.int64), tls_id=signals.tls_id,
                      link_index=signals.link_index, state=signals.state)

    def tables(self) -> tuple[pa.Table, pa.Table]:
        """(tracks, signals) tables with exactly TRACK_SCHEMA / SIGNAL_SCHEMA columns."""
        return _table(self._tracks, TRACK_SCHEMA), _table(self._signals, SIGNAL_SCHEMA)

    def write(self, out_dir: Path, name: str, hdmap: HDMap, meta: dict) -> Path:
        """`write_shard` of the collected tables; returns the shard folder."""
        tracks, signals = self.tables()
        return write_shard(out_dir, name, hdmap, tracks, signals, meta)


def write_shard(out_dir: Path, name: str, hdmap: HDMap, tracks: pa.Table, signals: pa.Table,
                meta: dict) -> Path:
    """Write one shard atomically: files go to a temp folder renamed to out_dir/name at the end.

    `tracks` / `signals` are written as given (ShardWriter.tables builds them to the schema).
    Raises FileExistsError when the shard already exists (callers skip finished shards).
    """
    out_dir = Path(out_dir)
    final = out_dir / name
    if final.exists():
        raise FileExistsError(f"{final}: shard exists")
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = out_dir / f".tmp-{name}"  # a stale one from a killed run is replaced
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    try:
        # Deterministic bytes: no timestamps in the files, fixed row order and compression.
        pq.write_table(map_to_table(hdmap), tmp / "map.parquet", compression="zstd")
        pq.write_table(tracks, tmp / "tracks.parquet", compression="zstd", row_group_size=1 << 20)
        pq.write_table(signals, tmp / "signals.parquet", compression="zstd")
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        os.replace(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return final
