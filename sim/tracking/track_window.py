"""The one place where tracked states of several ticks become a `Tracks` window.

Both readers of tracked history use it: `sim.dataset.Shard.context` (rows read from a shard's
tracks.parquet) and `sim.closed_loop.env.VRUHarnessEnv.prediction_context` (the tracker's last frames, kept in
memory). Input is long format, one row per (tick, actor) as the tracker reports them
(`TrackRows`); output is the time-major `Tracks` of the actors tracked at the window's last tick.
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import numpy as np

from sim.types import Tracks

__all__ = ["TrackRows", "tracks_window"]


@dataclasses.dataclass(frozen=True)
class TrackRows:
    """Tracked states in long format: R rows, one per (tick, actor) present at that tick.

    tick: (R,) int64 index of the row's tick in the window (0 .. T-1; T-1 is "now").
    actor_ids: (R,) str (object array). actor_type: (R,) int8 ActorType.
    length_m, width_m: (R,) float box size. valid: (R,) bool, the tracker reports a track.
    xy_m, vel_mps, acc_mps2: (R, 2) float world frame (m, m/s, m/s^2).
    heading_rad, heading_rate_rps: (R,) float.
    Float fields may be float32 (as a shard stores them); the window holds them as float64.
    """

    tick: np.ndarray
    actor_ids: np.ndarray
    actor_type: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    valid: np.ndarray
    xy_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray
    heading_rad: np.ndarray
    heading_rate_rps: np.ndarray

    @classmethod
    def from_frames(cls, frames: Sequence) -> "TrackRows":
        """Rows of consecutive tracker outputs (`sim.tracking.tracker.TrackedFrame`s, oldest first):
        frame k gives the rows of tick k."""
        frames = list(frames)
        counts = [len(f.actor_ids) for f in frames]

        def cat(name, tail=()):
            parts = [getattr(f, name) for f in frames]
            return np.concatenate(parts) if parts else np.zeros((0, *tail))

        return cls(np.repeat(np.arange(len(frames), dtype=np.int64), counts),
                   cat("actor_ids").astype(object), cat("actor_type").astype(np.int8),
                   cat("length_m"), cat("width_m"), cat("trk_valid").astype(bool),
                   cat("xy_m", (2,)), cat("vel_mps", (2,)), cat("acc_mps2", (2,)),
                   cat("heading_rad"), cat("heading_rate_rps"))


def _columns_of(ids: np.ndarray, row_ids: np.ndarray) -> np.ndarray:
    """(R,) column of each row's actor in `ids` ((N,) unique), -1 where it is not there."""
    if ids.size == 0 or row_ids.size == 0:
        return np.full(row_ids.shape[0], -1, dtype=np.int64)
    order = np.argsort(ids, kind="stable")
    pos = np.minimum(np.searchsorted(ids[order], row_ids), ids.size - 1)
    return np.where(ids[order][pos] == row_ids, order[pos], -1).astype(np.int64)


def tracks_window(t_s: np.ndarray, rows: TrackRows) -> Tracks:
    """The `Tracks` window of the actors valid at the last tick of `t_s` ((T,) s, one time per
    tick), in the order of their rows at that tick.

    Per-actor fields (type, size) come from the last tick. Entry (k, n) is valid where the rows
    hold a valid track of actor n at tick k; every other entry holds 0. Rows of actors not valid
    now are dropped. Raises ValueError if a row's tick is outside 0..T-1.
    """
    t_s = np.asarray(t_s, dtype=np.float64)
    t = t_s.shape[0]
    tick = np.asarray(rows.tick, dtype=np.int64)
    if tick.size and (tick.min() < 0 or tick.max() >= t):
        raise ValueError(f"tracks_window: row ticks {tick.min()}..{tick.max()} outside 0..{t - 1}")
    now = np.flatnonzero((tick == t - 1) & rows.valid)
    ids = rows.actor_ids[now].astype(object)
    col = _columns_of(ids, rows.actor_ids)
    keep = (col >= 0) & rows.valid
    k, c, n = tick[keep], col[keep], ids.shape[0]

    def grid(values: np.ndarray) -> np.ndarray:
        out = np.zeros((t, n) + values.shape[1:], dtype=np.float64)
        out[k, c] = values[keep]
        return out

    valid = np.zeros((t, n), dtype=bool)
    valid[k, c] = True
    return Tracks(ids, rows.actor_type[now].astype(np.int8), rows.length_m[now].astype(np.float64),
                  rows.width_m[now].astype(np.float64), t_s, valid, grid(rows.xy_m),
                  grid(rows.vel_mps), grid(rows.acc_mps2), grid(rows.heading_rad),
                  grid(rows.heading_rate_rps))
