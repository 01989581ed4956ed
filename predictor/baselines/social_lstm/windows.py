"""Target-centred windows, the unit that Social-LSTM trains and predicts on, cut from scenes or
from dataset shards, and their batching (padded to the maximum agent count, or bucketed by the
real count so that a sparse window costs less than a crowded one).

A window holds the target (column 0) plus up to `max_neighbors` nearest agents valid at the last
observed frame and within `neighbor_radius_m` of the target there (every actor type counts as a
neighbour); the remaining columns are padding. It spans obs_len + pred_len frames for training,
obs_len for prediction.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from tqdm import tqdm

from predictor.baselines.social_lstm.config import SocialLSTMConfig
from predictor.baselines.social_lstm.scenes import Scene, last_frames
from sim.types import HORIZON, VRU_TYPES, PredictionContext

__all__ = ["Windows", "crop_windows", "windows_from_scene", "windows_from_scenes",
           "windows_from_shards", "context_scene", "batch_indices", "score_windows",
           "check_finite"]


@dataclasses.dataclass(frozen=True)
class Windows:
    """B windows of T frames and N agent columns; column 0 is the target, the filled columns
    come first.

    xy_m: (B, T, N, 2) float32 world-frame positions in metres; valid: (B, T, N) bool (padding
    is False).
    """

    xy_m: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return int(self.xy_m.shape[0])

    def take(self, idx) -> "Windows":
        """The windows at `idx` (an index array or slice)."""
        return Windows(self.xy_m[idx], self.valid[idx])

    def n_agents(self) -> np.ndarray:
        """(B,) int64: filled columns of each window (the target + its neighbours)."""
        filled = self.valid.any(axis=1)  # (B, N)
        cols = np.arange(1, filled.shape[1] + 1)
        return np.where(filled, cols, 0).max(axis=1, initial=0).astype(np.int64)

    @classmethod
    def concat(cls, parts: list["Windows"], config: SocialLSTMConfig, frames: int) -> "Windows":
        """Concatenate; an empty list gives zero windows of the config's shape."""
        if not parts:
            n = config.window_agents
            return cls(np.zeros((0, frames, n, 2), np.float32), np.zeros((0, frames, n), bool))
        return cls(np.concatenate([p.xy_m for p in parts]),
                   np.concatenate([p.valid for p in parts]))


def crop_windows(xy_m: np.ndarray, valid: np.ndarray, targets: np.ndarray, ref: int,
                 config: SocialLSTMConfig) -> Windows:
    """Target-centred windows from one scene.

    xy_m: (T, M, 2), valid: (T, M) over all M agents; targets: (K,) columns valid at frame `ref`
    (the last observed frame). Neighbours: agents valid at `ref` within neighbor_radius_m of the
    target there, nearest first, at most max_neighbors; remaining columns are padding.
    """
    t, n = xy_m.shape[0], config.window_agents
    out_xy = np.zeros((len(targets), t, n, 2), np.float32)
    out_valid = np.zeros((len(targets), t, n), bool)
    here = np.flatnonzero(valid[ref])
    for k, target in enumerate(targets):
        dist = np.linalg.norm(xy_m[ref, here] - xy_m[ref, target], axis=-1)
        order = np.argsort(dist, kind="stable")
        near = here[order][(dist[order] <= config.neighbor_radius_m) & (here[order] != target)]
        cols = np.concatenate([[target], near[:config.max_neighbors]]).astype(np.int64)
        out_xy[k, :, :len(cols)] = xy_m[:, cols]
        out_valid[k, :, :len(cols)] = valid[:, cols]
    return Windows(out_xy, out_valid)


def windows_from_scene(scene: Scene, config: SocialLSTMConfig, *, stride: int = 1) -> Windows:
    """Training windows of one scene: every window start on a `stride` grid, every agent present
    in all seq_len frames of it as a target."""
    xy, valid, t = scene.xy_m, scene.valid, config.seq_len
    parts = []
    for start in range(0, xy.shape[0] - t + 1, max(int(stride), 1)):
        v = valid[start:start + t]
        targets = np.flatnonzero(v.all(axis=0))
        if len(targets):
            parts.append(crop_windows(xy[start:start + t], v, targets, config.obs_len - 1, config))
    return Windows.concat(parts, config, t)


def windows_from_scenes(scenes, config: SocialLSTMConfig, *, stride: int = 1) -> Windows:
    """`windows_from_scene` of every scene, concatenated; neighbours never cross scenes."""
    parts = [windows_from_scene(s, config, stride=stride) for s in scenes]
    return Windows.concat([p for p in parts if len(p)], config, config.seq_len)


def context_scene(context: PredictionContext, obs_len: int) -> tuple[np.ndarray, np.ndarray]:
    """The last obs_len ticks of a context's tracks: xy (obs_len, M, 2), valid (obs_len, M),
    padded with invalid ticks at the front when the tracks are shorter."""
    return last_frames(context.tracks.xy_m, context.tracks.valid, obs_len)


def windows_from_shards(shard_dirs, config: SocialLSTMConfig, *, actor_types=VRU_TYPES,
                        stride: int = 5, max_windows: int | None = None, seed: int | None = None,
                        progress: bool = False) -> Windows:
    """Windows from dataset shards: tracked history (the predictors' input) + ground-truth future,
    one per `Shard.samples(actor_types, stride)` entry; neighbours are all actors tracked now.
    A random subset of `max_windows` is kept if given. Raises ValueError if pred_len > HORIZON."""
    from sim.dataset import Shard

    if config.pred_len > HORIZON:
        raise ValueError(f"pred_len {config.pred_len} exceeds the dataset horizon {HORIZON}")
    parts = []
    for path in tqdm(list(shard_dirs), desc="shards", disable=not progress):
        shard = Shard.open(path)
        samples = shard.samples(actor_types=tuple(actor_types), stride=stride,
                                history=config.obs_len - 1, horizon=config.pred_len)
        frames, first = np.unique(samples["frame"], return_index=True)  # samples sorted by frame
        for frame, ids in zip(frames, np.split(samples["actor_id"], first[1:])):
            ctx = shard.context(int(frame), history=config.obs_len - 1)
            xy_obs, v_obs = context_scene(ctx, config.obs_len)
            fut_xy, fut_v = shard.future(int(frame), ctx.tracks.actor_ids, config.pred_len)
            xy = np.concatenate([xy_obs, fut_xy.transpose(1, 0, 2)])  # (T, M, 2)
            valid = np.concatenate([v_obs, fut_v.T])  # (T, M)
            targets = ctx.tracks.index_of(ids)
            parts.append(crop_windows(xy, valid, targets, config.obs_len - 1, config))
    windows = Windows.concat(parts, config, config.seq_len)
    if max_windows is not None and len(windows) > max_windows:
        keep = np.sort(np.random.default_rng(seed).choice(len(windows), max_windows, replace=False))
        windows = windows.take(keep)
    return windows


def batch_indices(n_agents: np.ndarray, batch_size: int, *, rng: np.random.Generator | None,
                  bucket: bool) -> list[np.ndarray]:
    """Index batches over windows with `n_agents` (B,) filled columns.

    Padded (bucket=False): consecutive chunks of `rng.permutation(B)` (of arange(B) when rng is
    None). Bucketed: the same shuffled order grouped by agent count, chunked within each group,
    and the batches shuffled (not when rng is None), so every batch holds one agent count.
    """
    order = rng.permutation(len(n_agents)) if rng is not None else np.arange(len(n_agents))
    if not bucket:
        return [order[b0:b0 + batch_size] for b0 in range(0, len(order), batch_size)]
    batches = []
    for n in np.unique(n_agents):
        group = order[n_agents[order] == n]
        batches += [group[b0:b0 + batch_size] for b0 in range(0, len(group), batch_size)]
    if rng is not None:
        batches = [batches[i] for i in rng.permutation(len(batches))]
    return batches


def score_windows(windows: Windows, pred_xy_m: np.ndarray, obs_len: int) -> dict:
    """{ade_m, fde_m, count}: mean displacement (metres) of the (B, P, 2) predicted target
    positions over windows whose P future frames (after obs_len) are all valid; NaN and 0
    when there is none."""
    gt = windows.xy_m[:, obs_len:obs_len + pred_xy_m.shape[1], 0].astype(np.float64)
    full = windows.valid[:, obs_len:obs_len + pred_xy_m.shape[1], 0].all(axis=1)
    err = np.linalg.norm(pred_xy_m - gt, axis=-1)[full]  # (B', P)
    if len(err) == 0:
        return {"ade_m": float("nan"), "fde_m": float("nan"), "count": 0}
    return {"ade_m": float(err.mean()), "fde_m": float(err[:, -1].mean()), "count": int(len(err))}


def check_finite(windows: Windows, what: str) -> None:
    """Raise ValueError when a valid position of the windows is NaN or infinite (it would turn
    the loss, the weights and every neighbour's prediction into NaN)."""
    bad = np.flatnonzero((windows.valid & ~np.isfinite(windows.xy_m).all(axis=-1)).any(axis=(1, 2)))
    if len(bad):
        raise ValueError(f"{what}: {len(bad)} window(s) hold a non-finite valid position (first: "
                         f"window {bad[0]})")
