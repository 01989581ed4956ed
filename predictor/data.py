"""Torch training data: actor-frame state features and the raster sample dataset (seed / scenario
splits of shards: sim.dataset.split_shards).

Actor frame (docs/architecture.md; transforms in sim.geometry): origin at the target's tracked
centroid at the current tick, x forward along the tracked heading at that tick, y to the left;
metres. Rasters are made on the fly per item
by `predictor.raster.Rasterizer` (`predictor.raster_cache` serves the same samples from a raster
cache on disk); shards are opened lazily once per
process, so the dataset works with `DataLoader(num_workers > 0)`.
"""

from __future__ import annotations

from collections import OrderedDict
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import torch

from sim.geometry import rotate_to_actor, to_actor_frame
from sim.types import DT_S, HORIZON, ActorType, Tracks

__all__ = [
    "STATE_DIM",
    "STATE_FIELDS",
    "PAST_VELOCITY_LAGS",
    "state_features",
    "constant_velocity_actor",
    "Sample",
    "batch_to_device",
    "index_samples",
    "sample_subset",
    "RasterSampleDataset",
    "ResumableBatchSampler",
]

PAST_VELOCITY_LAGS = (5, 10)  # ticks before "now" (0.5 s and 1.0 s at 10 Hz)

# Column layout of `state_features` (all in the actor frame at the current tick).
STATE_FIELDS = (
    "vx_mps", "vy_mps",            # 0:2  tracked velocity at t
    "vx_m05_mps", "vy_m05_mps",    # 2:4  tracked velocity at t - 0.5 s
    "vx_m10_mps", "vy_m10_mps",    # 4:6  tracked velocity at t - 1.0 s
    "ax_mps2", "ay_mps2",          # 6:8  tracked acceleration at t
    "heading_rate_rps",            # 8    tracked heading rate at t (CCW positive)
)
STATE_DIM = len(STATE_FIELDS)


def _past_velocity(tracks: Tracks, cols: np.ndarray, lag: int) -> np.ndarray:
    """(K, 2) world velocity `lag` ticks before now; the current velocity where the track does
    not reach back that far (window too short or actor not yet tracked)."""
    now = tracks.num_ticks - 1
    cur = tracks.vel_now_mps[cols]
    t = now - lag
    if t < 0:
        return cur
    ok = tracks.valid[t, cols][:, None]
    return np.where(ok, tracks.vel_mps[t, cols], cur)


def state_features(tracks: Tracks, cols) -> np.ndarray:
    """Auxiliary state input of the raster models (the paper's "current and past" actor state).

    tracks: window whose last tick is "now"; cols: (K,) column indices of the targets (valid now).
    Returns (K, STATE_DIM) float32 laid out as STATE_FIELDS: velocity at t, t-0.5 s, t-1.0 s (m/s),
    acceleration at t (m/s^2) — all rotated into the actor frame at t — and heading rate at t
    (rad/s). A past velocity the window does not hold falls back to the current velocity.
    Raises ValueError if a target is not valid at the current tick.
    """
    cols = np.asarray(cols, dtype=np.int64).reshape(-1)
    if cols.size and not tracks.valid_now[cols].all():
        bad = tracks.actor_ids[cols[~tracks.valid_now[cols]]]
        raise ValueError(f"state_features: actors not tracked at the current tick: {list(bad)}")
    heading = tracks.heading_now_rad[cols]
    vecs = [tracks.vel_now_mps[cols]] + [_past_velocity(tracks, cols, lag) for lag in PAST_VELOCITY_LAGS]
    vecs.append(tracks.acc_mps2[-1, cols])
    rotated = rotate_to_actor(np.stack(vecs, axis=1), heading)  # (K, 4, 2)
    out = np.concatenate([rotated.reshape(len(cols), -1), tracks.heading_rate_rps[-1, cols][:, None]], 1)
    return out.astype(np.float32)


def constant_velocity_actor(state: torch.Tensor, horizon: int = HORIZON) -> torch.Tensor:
    """Constant-velocity rollout in the actor frame from `state_features` columns 0:2.

    state: (B, STATE_DIM). Returns (B, horizon, 2) metres: v * (h+1) * DT_S.
    """
    steps = torch.arange(1, horizon + 1, dtype=state.dtype, device=state.device) * DT_S
    return state[:, None, 0:2] * steps[None, :, None]


class Sample(NamedTuple):
    """One training sample (or, collated, a batch with a leading B axis).

    raster: (C, n, n) uint8 (float32 in [0, 1] after `batch_to_device`).
    state: (STATE_DIM,) float32 (`state_features`).
    target_xy_m: (HORIZON, 2) float32 ground-truth future centroids, actor frame.
    target_valid: (HORIZON,) bool.
    """

    raster: torch.Tensor
    state: torch.Tensor
    target_xy_m: torch.Tensor
    target_valid: torch.Tensor


def batch_to_device(batch: Sample, device: torch.device | str) -> Sample:
    """Move a collated batch to `device`, converting the uint8 raster to float32 / 255."""
    nb = torch.device(device).type == "cuda"
    raster = batch.raster.to(device, non_blocking=nb).float().div_(255.0)
    return Sample(raster, *(t.to(device, non_blocking=nb) for t in batch[1:]))


def index_samples(shards: Sequence[Any], actor_type: ActorType, stride: int = 1):
    """Every sample of `actor_type` in the open `shards`, in dataset order (shard, then frame,
    then actor id): (shard_index (S,) int64, frame (S,) int64, actor_id (S,) object)."""
    shard_idx, frames, ids = [], [], []
    for i, shard in enumerate(shards):
        s = shard.samples(actor_types=(ActorType(actor_type),), stride=stride)
        shard_idx.append(np.full(len(s), i, np.int64))
        frames.append(np.asarray(s["frame"], np.int64))
        ids.append(np.asarray(s["actor_id"], dtype=object))
    if not shard_idx:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, object)
    return np.concatenate(shard_idx), np.concatenate(frames), np.concatenate(ids)


def sample_subset(num: int, max_samples: int | None, *, seed: int) -> np.ndarray | None:
    """Sorted indices of the seeded random subset of `max_samples` of `num` samples that
    `RasterSampleDataset` keeps, or None when every sample is kept."""
    if max_samples is None or max_samples >= num:
        return None
    return np.sort(np.random.default_rng(seed).choice(num, max_samples, replace=False))


def _default_opener(path):
    from sim.dataset import Shard

    return Shard.open(path)


class RasterSampleDataset(torch.utils.data.Dataset):
    """Every (frame, actor) sample of one actor type over one or more shards, rasterized on the fly.

    shards: shard directories (opened with `sim.dataset.Shard.open`) or already-open shard objects
    (anything with .hdmap, .context(frame), .future(frame, ids), .samples(actor_types, stride)).
    raster_config: a `predictor.raster` RasterConfig. max_samples: keep a seeded random subset.
    Shards given as paths are opened once to index samples, then dropped; each process (DataLoader
    worker) re-opens a shard on its first item from it. Raises ValueError if no sample matches.
    """

    def __init__(self, shards: Sequence[Any], actor_type: ActorType, raster_config, *,
                 stride: int = 1, max_samples: int | None = None, seed: int = 0,
                 context_cache: int = 8):
        self.sources = list(shards)
        self.actor_type = ActorType(actor_type)
        self.raster_config = raster_config
        self.context_cache = int(context_cache)
        self.shard_index, self.frame, self.actor_id = index_samples(
            (self._open_source(src) for src in self.sources), self.actor_type, stride)
        keep = sample_subset(len(self.frame), max_samples, seed=seed)
        if keep is not None:
            self.shard_index, self.frame, self.actor_id = (
                self.shard_index[keep], self.frame[keep], self.actor_id[keep])
        if len(self.frame) == 0:
            raise ValueError(f"no {self.actor_type.label} samples in {len(self.sources)} shard(s)")
        self._reset_caches()

    @staticmethod
    def _open_source(src):
        return _default_opener(src) if isinstance(src, (str, Path)) else src

    def _reset_caches(self) -> None:
        self._open: dict[int, Any] = {}
        self._rasterizers: dict[int, Any] = {}
        self._contexts: OrderedDict = OrderedDict()

    def __getstate__(self):
        state = self.__dict__.copy()
        for k in ("_open", "_rasterizers", "_contexts"):
            state.pop(k, None)
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._reset_caches()

    def __len__(self) -> int:
        return int(len(self.frame))

    def _shard(self, i: int):
        if i not in self._open:
            self._open[i] = self._open_source(self.sources[i])
        return self._open[i]

    def _rasterizer(self, i: int):
        if i not in self._rasterizers:
            from predictor.raster import Rasterizer

            self._rasterizers[i] = Rasterizer(self._shard(i).hdmap, self.raster_config)
        return self._rasterizers[i]

    def _context(self, i: int, frame: int):
        key = (i, frame)
        if key in self._contexts:
            self._contexts.move_to_end(key)
            return self._contexts[key]
        ctx = self._shard(i).context(frame)
        self._contexts[key] = ctx
        while len(self._contexts) > self.context_cache:
            self._contexts.popitem(last=False)
        return ctx

    def frame_arrays(self, i: int, frame: int, ids: list):
        """All requested actors of one frame of shard i: one context, one render call, one
        future lookup. Returns images (K, C, n, n) uint8, state (K, STATE_DIM) float32,
        target_xy_m (K, HORIZON, 2) float32, target_valid (K, HORIZON) bool."""
        ctx = self._context(i, frame)
        cols = ctx.tracks.index_of(ids)
        images = self._rasterizer(i).render(ctx.tracks, ctx.signals, ids).images  # (K, C, n, n)
        state = state_features(ctx.tracks, cols)  # (K, D)
        fut_xy, fut_valid = self._shard(i).future(frame, ids)  # (K, 60, 2), (K, 60)
        target = to_actor_frame(fut_xy, ctx.tracks.xy_now_m[cols], ctx.tracks.heading_now_rad[cols])
        return images, state, target.astype(np.float32), np.asarray(fut_valid, bool)

    def _frame_samples(self, i: int, frame: int, ids: list) -> list[Sample]:
        images, state, target, valid = self.frame_arrays(i, frame, ids)
        return [Sample(torch.from_numpy(np.ascontiguousarray(images[k])), torch.from_numpy(state[k]),
                       torch.from_numpy(target[k]), torch.from_numpy(valid[k]))
                for k in range(len(ids))]

    def __getitem__(self, idx: int) -> Sample:
        idx = int(idx)
        return self._frame_samples(int(self.shard_index[idx]), int(self.frame[idx]), [self.actor_id[idx]])[0]

    def __getitems__(self, indices) -> list[Sample]:
        """Batched fetch used by DataLoader: samples sharing a frame are rasterized together."""
        indices = [int(i) for i in indices]
        groups: dict[tuple[int, int], list[int]] = {}
        for pos, idx in enumerate(indices):
            groups.setdefault((int(self.shard_index[idx]), int(self.frame[idx])), []).append(pos)
        out: list[Sample | None] = [None] * len(indices)
        for (i, frame), positions in groups.items():
            samples = self._frame_samples(i, frame, [self.actor_id[indices[p]] for p in positions])
            for p, s in zip(positions, samples):
                out[p] = s
        return out


class _Sized:
    """A stand-in with only a length, for DistributedSampler over dataset indices."""

    def __init__(self, n: int):
        self.n = n

    def __len__(self) -> int:
        return self.n


class ResumableBatchSampler(torch.utils.data.Sampler):
    """Endless seeded batches of dataset indices, one process's share, that can start mid-run.

    Epoch e orders the indices as `DistributedSampler(shuffle=True, seed=seed, drop_last=True)` with
    `set_epoch(e)` does for (rank, world_size), cut into full batches of `batch` indices. Iteration
    begins at global batch `start_batch`, so a resumed run sees exactly the batches the
    uninterrupted run would have seen. Raises ValueError if an epoch holds no full batch.
    """

    def __init__(self, num_samples: int, batch: int, *, rank: int = 0, world_size: int = 1,
                 seed: int = 0, start_batch: int = 0):
        self.num_samples, self.batch = int(num_samples), int(batch)
        self.rank, self.world_size, self.seed = int(rank), int(world_size), int(seed)
        self.start_batch = int(start_batch)
        if self.batches_per_epoch < 1:
            raise ValueError(f"{num_samples} samples hold no full batch of {batch} per process "
                             f"for {world_size} process(es)")

    @property
    def batches_per_epoch(self) -> int:
        return (self.num_samples // self.world_size) // self.batch

    def epoch_batches(self, epoch: int) -> list[list[int]]:
        """The batches of one epoch for this rank."""
        from torch.utils.data.distributed import DistributedSampler

        s = DistributedSampler(_Sized(self.num_samples), num_replicas=self.world_size, rank=self.rank,
                               shuffle=True, seed=self.seed, drop_last=True)
        s.set_epoch(epoch)
        idx = list(s)
        return [idx[k * self.batch:(k + 1) * self.batch] for k in range(self.batches_per_epoch)]

    def __iter__(self):
        epoch, k = divmod(self.start_batch, self.batches_per_epoch)
        while True:
            yield from self.epoch_batches(epoch)[k:]
            epoch, k = epoch + 1, 0
