"""predictor.raster_cache on tiny code-written shards (32 px rasters): byte-identical samples,
refusal of a cache made with other settings, resume after a killed / damaged build, rows added
for another seed, and a training run with --raster-cache equal to one without."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch

from predictor import raster_cache as rc
from predictor.data import RasterSampleDataset
from predictor.raster import PAPER, RES_0_3, scaled
from predictor.train import TrainConfig, TrainError, train
from sim.types import ActorType
from tests.test_data import TINY, write_toy_shard

PED = ActorType.PEDESTRIAN


@pytest.fixture(scope="module")
def shards(tmp_path_factory):
    d = tmp_path_factory.mktemp("cache_toy")
    return [write_toy_shard(d, seed=s) for s in (0, 1, 2)]


def _same_samples(a, b) -> None:
    assert len(a) == len(b)
    for i in range(len(a)):
        for x, y in zip(a[i], b[i]):
            assert x.dtype == y.dtype and x.shape == y.shape
            assert x.numpy().tobytes() == y.numpy().tobytes(), f"sample {i} differs"


@pytest.mark.slow
def test_cached_samples_are_byte_identical_and_shared_across_seeds(shards, tmp_path, monkeypatch):
    monkeypatch.setattr(rc, "CHUNK_ROWS", 8)  # several chunks: the 2-process build runs
    cfg = scaled(PAPER, TINY)
    kw = dict(stride=2, max_samples=40)
    ds0 = rc.cached_dataset(tmp_path, shards[:2], PED, cfg, seed=0, workers=2, progress=False, **kw)
    _same_samples(ds0, RasterSampleDataset(shards[:2], PED, cfg, seed=0, **kw))
    folders = [p for p in tmp_path.iterdir() if p.is_dir()]
    assert len(folders) == 1 and folders[0].name.startswith("pedestrian-32px-")
    before = {p.name for p in (folders[0] / "chunks").iterdir()}
    # another seed picks another subset: only the rows the cache lacks are rendered, same folder
    ds1 = rc.cached_dataset(tmp_path, shards[:2], PED, cfg, seed=1, workers=1, progress=False, **kw)
    _same_samples(ds1, RasterSampleDataset(shards[:2], PED, cfg, seed=1, **kw))
    assert [p for p in tmp_path.iterdir() if p.is_dir()] == folders
    assert before < {p.name for p in (folders[0] / "chunks").iterdir()}
    full = RasterSampleDataset(shards[:2], PED, cfg, stride=2)
    ident = rc.cache_identity(shards[:2], PED, cfg, stride=2)
    cache = rc.RasterCache(folders[0], ident, full)
    assert cache.ensure(np.concatenate([ds0.cands, ds1.cands]), progress=False) == 0


def test_other_settings_other_folder_and_mismatch_refused(shards, tmp_path):
    cfg = scaled(PAPER, TINY)
    a = rc.cache_identity(shards[:2], PED, cfg, stride=2)
    for other in (rc.cache_identity(shards[:2], PED, scaled(RES_0_3, TINY), stride=2),
                  rc.cache_identity(shards[:2], PED, cfg, stride=3),
                  rc.cache_identity(shards[:2], PED, scaled(PAPER, TINY + 8), stride=2),
                  rc.cache_identity(shards[1:], PED, cfg, stride=2)):
        assert rc.cache_folder(tmp_path, other) != rc.cache_folder(tmp_path, a)
    full = RasterSampleDataset(shards[:2], PED, cfg, stride=2)
    folder = rc.cache_folder(tmp_path, a)
    rc.RasterCache(folder, a, full).ensure(np.arange(5), progress=False)
    b = rc.cache_identity(shards[:2], PED, scaled(RES_0_3, TINY), stride=2)
    with pytest.raises(rc.CacheError, match="other settings.*raster_config.resolution_m"):
        rc.RasterCache(folder, b, RasterSampleDataset(shards[:2], PED, scaled(RES_0_3, TINY),
                                                       stride=2)).ensure(np.arange(5))
    # a changed shard (another checksum) is another key too
    meta = json.loads((shards[0] / "meta.json").read_text())
    meta["files"]["tracks.parquet"] = "0" * 64
    tampered = tmp_path / "tampered" / shards[0].name
    tampered.mkdir(parents=True)
    (tampered / "meta.json").write_text(json.dumps(meta))
    assert rc.cache_identity([tampered, shards[1]], PED, cfg, stride=2)["shards"] != a["shards"]


@pytest.mark.slow
def test_resume_after_killed_and_damaged_build(shards, tmp_path):
    cfg = scaled(PAPER, TINY)
    root = tmp_path / "cache"
    script = textwrap.dedent(f"""
        import os, sys
        from predictor import raster_cache as rc
        from predictor.raster import PAPER, scaled
        from sim.types import ActorType
        rc.CHUNK_ROWS = 8
        real, n = rc.publish, [0]
        def dying_publish(staged, final):
            n[0] += 1
            if n[0] == 3:
                os._exit(9)  # killed while the third chunk is staged
            real(staged, final)
        rc.publish = dying_publish
        rc.cached_dataset({str(root)!r}, {[str(s) for s in shards[:2]]!r}, ActorType.PEDESTRIAN,
                          scaled(PAPER, {TINY}), stride=2, workers=1, progress=False)
    """)
    r = subprocess.run([sys.executable, "-c", script], cwd=Path(__file__).resolve().parents[1],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 9, r.stderr
    folder = next(p for p in root.iterdir() if p.is_dir())
    chunks = folder / "chunks"
    names = sorted(p.name for p in chunks.iterdir())
    assert names[1:] == ["000000", "000001"] and names[0].startswith(".stage-000002-")
    # damage one published chunk too: a truncated raster file
    raw = chunks / "000001" / "raster.npy"
    raw.write_bytes(raw.read_bytes()[:-100])
    full = RasterSampleDataset(shards[:2], PED, cfg, stride=2)
    cache = rc.RasterCache(folder, rc.cache_identity(shards[:2], PED, cfg, stride=2), full)
    rendered = cache.ensure(np.arange(len(full)), progress=False)
    assert rendered == len(full) - 8  # chunk 0 kept; the damaged and the missing rows redone
    assert not [p for p in chunks.iterdir() if p.name.startswith(".")]
    _same_samples(rc.CachedSampleDataset(cache, np.arange(len(full))), full)


def _cfg(data_dir, out, **kw) -> TrainConfig:
    base = dict(data_dir=str(data_dir), out_dir=str(out), raster_size=TINY, iterations=4, batch=4,
                val_every=2, log_every=1, workers=0, val_seeds=(1,), test_seeds=(2,),
                val_max_samples=16, max_samples=48, stride=2, lr=1e-3, seed=3)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.slow
def test_training_from_the_cache_equals_training_on_the_fly(shards, tmp_path, one_torch_thread):
    data = shards[0].parent
    plain = train(_cfg(data, tmp_path / "plain"), device="cpu", progress=False)
    cached = train(_cfg(data, tmp_path / "cached", raster_cache=str(tmp_path / "rc")),
                   device="cpu", progress=False)
    rows = [[json.loads(x) for x in (tmp_path / d / "metrics.jsonl").read_text().splitlines()]
            for d in ("plain", "cached")]
    assert [r["loss"] for r in rows[0]] == [r["loss"] for r in rows[1]]
    assert [r.get("val_ade") for r in rows[0]] == [r.get("val_ade") for r in rows[1]]
    for k, v in plain["state_dict"].items():
        assert torch.equal(v, cached["state_dict"][k]), k
    assert len([p for p in (tmp_path / "rc").iterdir() if p.is_dir()]) == 2  # train + val split
    (tmp_path / "blocker").write_text("")
    with pytest.raises(TrainError, match="--raster-cache"):
        train(_cfg(data, tmp_path / "c2", raster_cache=str(tmp_path / "blocker" / "x")),
              device="cpu", progress=False)
