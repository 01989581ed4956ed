"""The shard schema, declared once: column names and Arrow types of tracks.parquet and
signals.parquet (docs/dataset.md). `sim.dataset.writer` builds its tables from it and
`sim.dataset.reader` checks and reads the columns it names.

Positions (gt_*, det_*, trk_* x / y) stay float64: OSM networks have large coordinates, where
float32 would lose centimetres. Every other measured quantity is float32.
"""

from __future__ import annotations

import pyarrow as pa

__all__ = ["SHARD_FILES", "TRACK_SCHEMA", "TRACK_COLUMNS", "SIGNAL_SCHEMA", "SIGNAL_COLUMNS"]

SHARD_FILES = ("map.parquet", "tracks.parquet", "signals.parquet", "meta.json")

_F32, _F64 = pa.float32(), pa.float64()

# One row per (frame, actor) present in the simulation at that frame.
TRACK_SCHEMA = pa.schema([
    ("frame", pa.int64()),          # tick number, 0 = the state after the first 0.1 s step
    ("t", _F32),                    # simulation time (s)
    ("actor_id", pa.string()),
    ("actor_type", pa.string()),    # ActorType label
    ("length", _F32), ("width", _F32),                              # m
    ("gt_x", _F64), ("gt_y", _F64), ("gt_heading", _F32), ("gt_speed", _F32),  # ground truth
    ("det_valid", pa.bool_()),
    ("det_x", _F64), ("det_y", _F64), ("det_heading", _F32),        # noisy detection
    ("trk_valid", pa.bool_()),
    ("trk_x", _F64), ("trk_y", _F64), ("trk_vx", _F32), ("trk_vy", _F32),  # UKF track
    ("trk_ax", _F32), ("trk_ay", _F32), ("trk_heading", _F32), ("trk_heading_rate", _F32),
])
TRACK_COLUMNS = tuple(TRACK_SCHEMA.names)

# One row per (frame, controlled TLS link).
SIGNAL_SCHEMA = pa.schema([("frame", pa.int64()), ("tls_id", pa.string()),
                           ("link_index", pa.int32()), ("state", pa.string())])
SIGNAL_COLUMNS = tuple(SIGNAL_SCHEMA.names)
