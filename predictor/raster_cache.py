"""Raster cache: every training sample's raster rendered once into file-backed uint8 arrays,
shared by every run and seed that trains on the same shards, actor type and raster config.

    ds = cached_dataset(root, shard_dirs, ActorType.PEDESTRIAN, raster_config, stride=5,
                        max_samples=20_000, seed=0)    # builds what is missing, then reads
    python -m predictor.train ... --raster-cache ROOT  # the same, for the train and val splits

Format: NumPy `.npy` files read through `np.load(mmap_mode="r")` (a memmap). Rows are fixed-size
(C, n, n) uint8 rasters read at random by DataLoader workers: a memmap row read is one page-cache
copy with no decoding, needs no new dependency, and the OS page cache shares one copy between all
processes and runs on the machine. Zarr would add a dependency and a per-chunk decode on every
random read (its compression buys little on 3-channel map rasters that are read many times);
Arrow is columnar and record oriented, not a fixed-shape tensor store with cheap row slicing.

Key. A cache folder ROOT/<actor>-<n>px-<key16> is named by the sha256 `key` of its identity
(`cache_identity`): the format version, the code version (sha256 of the rasterizer, dataset and
reader sources, `CODE_FILES`), the versions of numpy / OpenCV / shapely, the actor type, sample stride, history / horizon, every
RasterConfig field, and for each shard its folder name, identity key and file checksums from
meta.json. Other settings give another folder, and a folder whose manifest.json holds another key
is refused (`CacheError` naming the fields that differ), so a cache is never silently reused.

Layout: manifest.json (key + identity), candidates.npz (the full sample list of the shards at
this stride, in `RasterSampleDataset` order: shard index, frame, actor id), and chunks/NNNNNN/
folders (raster.npy (R, C, n, n) uint8 memmap + aux.npz: candidate numbers, state features,
actor-frame targets and their mask). A chunk is written in a private staging folder and renamed
into place (atomic), so a killed build leaves only whole chunks and `ensure` renders just the
missing rows (resume). A chunk whose files are unreadable or the wrong size is removed and its
rows rendered again; an unreadable manifest makes the cache be remade from nothing. Rows are
added on demand: a run with another seed (another `max_samples` subset) renders only the rows
the cache does not hold yet. Builders take the cache's lock (`sim.dataset.lock`): one at a time.
The pixels are those of `RasterSampleDataset` (same code path, `frame_arrays`): byte-identical.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
from multiprocessing import get_context
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from predictor.data import STATE_DIM, RasterSampleDataset, Sample, sample_subset
from predictor.raster import num_channels
from sim.dataset.identity import content_key, file_sha256, identity_diff
from sim.dataset.lock import publish, shard_lock, stage_dir
from sim.common.outputs import write_text_atomic
from sim.types import HISTORY, HORIZON, ActorType

__all__ = ["CACHE_VERSION", "CODE_FILES", "CacheError", "RasterCache", "CachedSampleDataset",
           "cache_identity", "code_version", "cached_dataset"]

CACHE_VERSION = 1
CHUNK_ROWS = 256
_ROOT = Path(__file__).resolve().parents[1]
CODE_FILES = ("predictor/raster/config.py", "predictor/raster/palette.py",
              "predictor/raster/transforms.py", "predictor/raster/static_map.py",
              "predictor/raster/scene.py", "predictor/raster/rasterizer.py", "predictor/data.py",
              "sim/geometry.py", "sim/types.py", "sim/dataset/reader.py",
              "sim/dataset/map_table.py", "sim/dataset/schema.py", "sim/hdmap.py",
              "sim/tracking/track_window.py")
_LIBRARIES = ("numpy", "opencv-python-headless", "opencv-python", "shapely")  # drawing numerics


class CacheError(RuntimeError):
    """A cache folder cannot be used (made with other settings, unwritable); one line."""


def code_version() -> str:
    """sha256 hex over the sources that decide a cached sample's bytes (`CODE_FILES`)."""
    h = hashlib.sha256()
    for rel in CODE_FILES:
        h.update(rel.encode() + b"\0" + (_ROOT / rel).read_bytes() + b"\0")
    return h.hexdigest()


def _shard_identity(path: Path) -> dict:
    try:
        meta = json.loads((Path(path) / "meta.json").read_text())
    except (OSError, ValueError) as e:
        raise CacheError(f"{Path(path) / 'meta.json'}: unreadable ({e})") from None
    files = meta.get("files") or {f: file_sha256(Path(path) / f)
                                  for f in ("map.parquet", "tracks.parquet", "signals.parquet")}
    return {"name": Path(path).name, "key": meta.get("key", ""), "files": files}


def _library_versions() -> dict:
    """Installed versions of the libraries whose numerics make the pixels ('' if absent)."""
    import importlib.metadata as md

    out = {}
    for name in _LIBRARIES:
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            out[name] = ""
    return out


def cache_identity(shards: Sequence[str | Path], actor_type: ActorType, raster_config, *,
                   stride: int) -> dict:
    """Everything a cache's bytes depend on (see the module docstring)."""
    return {"version": CACHE_VERSION, "code": code_version(), "libraries": _library_versions(),
            "actor_type": ActorType(actor_type).label, "stride": int(stride),
            "history": HISTORY, "horizon": HORIZON,
            "raster_config": json.loads(json.dumps(dataclasses.asdict(raster_config))),
            "shards": [_shard_identity(p) for p in shards]}


def _write_npy(path: Path, arr: np.ndarray) -> None:
    with open(path, "wb") as f:
        np.save(f, arr)
        f.flush()
        os.fsync(f.fileno())


def _render_chunk(ds: RasterSampleDataset, chunks: Path, chunk_id: int, cands: np.ndarray) -> int:
    """Render candidates `cands` (sorted) of `ds` into chunk `chunk_id`, published atomically."""
    c, n = num_channels(ds.raster_config), ds.raster_config.size_px
    images = np.zeros((len(cands), c, n, n), np.uint8)
    state = np.zeros((len(cands), STATE_DIM), np.float32)
    target = np.zeros((len(cands), HORIZON, 2), np.float32)
    valid = np.zeros((len(cands), HORIZON), bool)
    keys = np.stack([ds.shard_index[cands], ds.frame[cands]], 1)
    start = 0
    while start < len(cands):
        stop = start + 1
        while stop < len(cands) and (keys[stop] == keys[start]).all():
            stop += 1
        i, frame = (int(v) for v in keys[start])
        out = ds.frame_arrays(i, frame, list(ds.actor_id[cands[start:stop]]))
        for dst, src in zip((images, state, target, valid), out):
            dst[start:stop] = src
        start = stop
    name = f"{chunk_id:06d}"
    staged = stage_dir(chunks, name)
    _write_npy(staged / "raster.npy", images)
    with open(staged / "aux.npz", "wb") as f:
        np.savez(f, cand=cands.astype(np.int64), state=state, target=target, valid=valid)
        f.flush()
        os.fsync(f.fileno())
    publish(staged, chunks / name)
    return len(cands)


_WORKER_DS: RasterSampleDataset | None = None


def _init_worker(ds) -> None:
    global _WORKER_DS
    torch.set_num_threads(1)
    _WORKER_DS = ds


def _worker_chunk(task) -> int:
    chunks, chunk_id, cands = task
    return _render_chunk(_WORKER_DS, chunks, chunk_id, cands)


class RasterCache:
    """One cache folder (see the module docstring). `RasterCache(folder, identity)` creates or
    checks it; raises CacheError if it holds another key. Call `ensure` before reading."""

    def __init__(self, folder: str | Path, identity: dict, candidates: RasterSampleDataset):
        self.folder, self.identity = Path(folder), identity
        self.key = content_key(identity)
        self.source = candidates
        self.num_candidates = len(candidates)
        self.chunks = self.folder / "chunks"
        self._chunk_of = self._offset_of = None

    @property
    def lock_name(self) -> str:
        return self.folder.name

    def _check_or_create(self) -> None:
        """Under the lock: refuse another key, remake a damaged manifest, create a new one."""
        man = self.folder / "manifest.json"
        if man.exists():
            try:
                doc = json.loads(man.read_text())
                key, old = doc["key"], doc["identity"]
            except (OSError, ValueError, KeyError, TypeError):
                shutil.rmtree(self.folder)  # damaged: remade from nothing
            else:
                if key != self.key:
                    diff = identity_diff(old, self.identity)
                    raise CacheError(f"raster cache {self.folder} was made with other settings "
                                     f"({'; '.join(diff[:3]) or 'key differs'}): refusing to "
                                     "reuse it; use another cache folder or delete it")
                return
        self.chunks.mkdir(parents=True, exist_ok=True)
        ds = self.source
        with open(self.folder / "candidates.npz", "wb") as f:
            np.savez(f, shard_index=ds.shard_index, frame=ds.frame,
                     actor_id=ds.actor_id.astype(str))
        write_text_atomic(man, json.dumps({"key": self.key, "identity": self.identity,
                                           "candidates": self.num_candidates}, indent=1) + "\n")

    def _scan(self, repair: bool) -> None:
        """Read every chunk's candidate numbers; with `repair` remove damaged chunks."""
        c, n = num_channels(self.source.raster_config), self.source.raster_config.size_px
        chunk_of = np.full(self.num_candidates, -1, np.int64)
        offset_of = np.full(self.num_candidates, -1, np.int64)
        self._aux: dict[int, dict] = {}
        for d in sorted(self.chunks.iterdir()) if self.chunks.is_dir() else []:
            if d.name.startswith("."):
                if repair:
                    shutil.rmtree(d, ignore_errors=True)  # a killed writer's staging folder
                continue
            try:
                with np.load(d / "aux.npz") as z:
                    aux = {k: z[k] for k in ("cand", "state", "target", "valid")}
                mm = np.load(d / "raster.npy", mmap_mode="r")
                if mm.shape != (len(aux["cand"]), c, n, n) or mm.dtype != np.uint8:
                    raise ValueError(f"raster.npy shape {mm.shape}")
            except (OSError, ValueError, KeyError, EOFError) as e:
                if not repair:
                    raise CacheError(f"raster cache chunk {d} is damaged ({e})") from None
                shutil.rmtree(d, ignore_errors=True)  # its rows are rendered again
                continue
            k = int(d.name)
            chunk_of[aux["cand"]] = k
            offset_of[aux["cand"]] = np.arange(len(aux["cand"]))
            self._aux[k] = aux
        self._chunk_of, self._offset_of = chunk_of, offset_of

    def ensure(self, cands: np.ndarray, *, workers: int = 1, progress: bool = True) -> int:
        """Render the candidates `cands` the cache lacks (in `workers` processes, chunks of
        CHUNK_ROWS rows, a tqdm bar); returns how many rows were rendered."""
        from tqdm import tqdm

        self.folder.parent.mkdir(parents=True, exist_ok=True)
        with shard_lock(self.folder.parent, self.lock_name, who="predictor.raster_cache"):
            self._check_or_create()
            self._scan(repair=True)
            missing = np.unique(np.asarray(cands, np.int64))
            missing = missing[self._chunk_of[missing] < 0]
            if len(missing):
                first = max([int(d.name) for d in self.chunks.iterdir()
                             if not d.name.startswith(".")], default=-1) + 1
                tasks = [(self.chunks, first + k, missing[a:a + CHUNK_ROWS])
                         for k, a in enumerate(range(0, len(missing), CHUNK_ROWS))]
                bar = tqdm(total=len(missing), desc=f"raster cache {self.folder.name}",
                           unit="row", disable=not progress, dynamic_ncols=True)
                if workers <= 1 or len(tasks) == 1:
                    for t in tasks:
                        bar.update(_render_chunk(self.source, *t))
                else:
                    with get_context("spawn").Pool(min(workers, len(tasks)), _init_worker,
                                                   (self.source,)) as pool:
                        for done in pool.imap_unordered(_worker_chunk, tasks):
                            bar.update(done)
                bar.close()
                self._scan(repair=False)
        return int(len(missing))

    def arrays(self, cands: np.ndarray) -> tuple[np.ndarray, ...]:
        """(chunk, offset, state, target, valid) of candidates `cands` (all cached)."""
        cands = np.asarray(cands, np.int64)
        chunk, off = self._chunk_of[cands], self._offset_of[cands]
        if (chunk < 0).any():
            raise CacheError(f"raster cache {self.folder}: {int((chunk < 0).sum())} requested "
                             "samples are not cached (call ensure first)")
        out = [np.empty((len(cands),) + self._aux[int(chunk[0])][k].shape[1:],
                        self._aux[int(chunk[0])][k].dtype) for k in ("state", "target", "valid")]
        for k in np.unique(chunk).tolist():
            sel = chunk == k
            for dst, name in zip(out, ("state", "target", "valid")):
                dst[sel] = self._aux[k][name][off[sel]]
        return (chunk, off, *out)


class CachedSampleDataset(torch.utils.data.Dataset):
    """The samples `cands` of a `RasterCache`, in that order: the same `Sample`s (same bytes) as
    the `RasterSampleDataset` they were rendered from. Memmaps open lazily per process."""

    def __init__(self, cache: RasterCache, cands: np.ndarray):
        self.cache = cache
        self.cands = np.asarray(cands, np.int64)
        self.chunk, self.offset, self.state, self.target, self.valid = cache.arrays(self.cands)
        src = cache.source
        self.shard_index, self.frame = src.shard_index[self.cands], src.frame[self.cands]
        self.actor_id = src.actor_id[self.cands]
        self._maps: dict[int, np.ndarray] = {}

    def __getstate__(self):
        st = self.__dict__.copy()
        st["_maps"] = {}
        return st

    def __len__(self) -> int:
        return int(len(self.cands))

    def _map(self, k: int) -> np.ndarray:
        if k not in self._maps:
            self._maps[k] = np.load(self.cache.chunks / f"{k:06d}" / "raster.npy", mmap_mode="r")
        return self._maps[k]

    def __getitem__(self, idx: int) -> Sample:
        return self.__getitems__([idx])[0]

    def __getitems__(self, indices) -> list[Sample]:
        out = []
        for i in (int(v) for v in indices):
            raster = np.array(self._map(int(self.chunk[i]))[int(self.offset[i])])
            out.append(Sample(torch.from_numpy(raster), torch.from_numpy(self.state[i].copy()),
                              torch.from_numpy(self.target[i].copy()),
                              torch.from_numpy(self.valid[i].copy())))
        return out


def cache_folder(root: str | Path, identity: dict) -> Path:
    """ROOT/<actor>-<n>px-<first 16 hex digits of the key>."""
    n = identity["raster_config"]["size_px"]
    return Path(root) / f"{identity['actor_type']}-{n}px-{content_key(identity)[:16]}"


def cached_dataset(root: str | Path, shards: Sequence[str | Path], actor_type: ActorType,
                   raster_config, *, stride: int = 1, max_samples: int | None = None,
                   seed: int = 0, workers: int | None = None,
                   progress: bool = True) -> CachedSampleDataset:
    """The samples `RasterSampleDataset(shards, actor_type, raster_config, stride=...,
    max_samples=..., seed=...)` would give, read from the cache under `root` (rows it lacks are
    rendered first, in `workers` processes: default every CPU this process may use). Raises
    ValueError if no sample matches, CacheError for a cache made with other settings."""
    shards = [Path(s) for s in shards]
    full = RasterSampleDataset(shards, actor_type, raster_config, stride=stride)
    identity = cache_identity(shards, actor_type, raster_config, stride=stride)
    cache = RasterCache(cache_folder(root, identity), identity, full)
    keep = sample_subset(len(full), max_samples, seed=seed)
    cands = np.arange(len(full)) if keep is None else keep
    if workers is None:
        workers = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else 1
    cache.ensure(cands, workers=workers, progress=progress)
    return CachedSampleDataset(cache, cands)
