"""Dataset splits: shards by simulation seed, whole scenarios held out for test."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

__all__ = ["Splits", "shard_meta", "split_shards"]


@dataclasses.dataclass(frozen=True)
class Splits:
    """Shard paths per split (sorted as given) with the seeds / scenarios that chose them."""

    train: tuple
    val: tuple
    test: tuple

    def as_json(self) -> dict:
        """{split: [{"shard": name, "path": str, "scenario": .., "seed": ..}, ...]}."""
        out = {}
        for name in ("train", "val", "test"):
            rows = []
            for p in getattr(self, name):
                meta = shard_meta(p)
                rows.append({"shard": Path(p).name, "path": str(p), "scenario": meta.get("scenario"),
                             "seed": meta.get("seed")})
            out[name] = rows
        return out


def shard_meta(path) -> dict:
    """A shard's meta.json as a dict. Raises ValueError naming the file if missing or malformed."""
    f = Path(path) / "meta.json"
    try:
        meta = json.loads(f.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{f}: cannot read shard meta ({e})") from None
    for key in ("scenario", "seed"):
        if key not in meta:
            raise ValueError(f"{f}: field {key!r} missing")
    return meta


def split_shards(shards: Sequence, val_seeds: Sequence[int] = (), test_seeds: Sequence[int] = (),
                 test_scenarios: Sequence[str] = ()) -> Splits:
    """Split shards by simulation seed, holding whole scenarios out for test.

    A shard goes to test if its scenario is in `test_scenarios` or its seed in `test_seeds`, else
    to val if its seed is in `val_seeds`, else to train; so no test shard and no shard of a test
    scenario ever reaches training. Raises ValueError if val and test seeds overlap or the train
    split ends up empty.
    """
    val_seeds, test_seeds = {int(s) for s in val_seeds}, {int(s) for s in test_seeds}
    if val_seeds & test_seeds:
        raise ValueError(f"seeds {sorted(val_seeds & test_seeds)} are in both val and test")
    test_scen = set(test_scenarios)
    train, val, test = [], [], []
    for p in shards:
        meta = shard_meta(p)
        if meta["scenario"] in test_scen or int(meta["seed"]) in test_seeds:
            test.append(p)
        elif int(meta["seed"]) in val_seeds:
            val.append(p)
        else:
            train.append(p)
    if not train:
        raise ValueError(f"no training shards left among {len(shards)} after the val/test split")
    return Splits(tuple(train), tuple(val), tuple(test))
