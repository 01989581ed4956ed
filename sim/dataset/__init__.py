"""Dataset shards: one folder per (scenario, seed) with map.parquet, tracks.parquet,
signals.parquet and meta.json (docs/dataset.md).

The package is the one dataset layer, one job per module: `schema` (column names and types,
declared once), `writer` (`ShardWriter`, atomic `write_shard`), `reader` (`Shard`, `open_shard`,
`list_shards`), `map_table` (HDMap <-> Arrow table), `splits` (seed / scenario splits).
"""

from sim.dataset.map_table import map_from_table, map_to_table
from sim.dataset.reader import Shard, ShardError, is_complete, list_shards, open_shard
from sim.dataset.schema import (SHARD_FILES, SIGNAL_COLUMNS, SIGNAL_SCHEMA, TRACK_COLUMNS,
                                TRACK_SCHEMA)
from sim.dataset.splits import Splits, shard_meta, split_shards
from sim.dataset.writer import ShardWriter, write_shard

__all__ = [
    "SHARD_FILES",
    "SIGNAL_COLUMNS",
    "SIGNAL_SCHEMA",
    "TRACK_COLUMNS",
    "TRACK_SCHEMA",
    "Shard",
    "ShardError",
    "ShardWriter",
    "Splits",
    "is_complete",
    "list_shards",
    "map_from_table",
    "map_to_table",
    "open_shard",
    "shard_meta",
    "split_shards",
    "write_shard",
]
