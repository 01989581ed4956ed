"""Reading shards: `Shard` holds one shard folder (map.parquet, tracks.parquet, signals.parquet,
meta.json; docs/dataset.md) in memory and gives PredictionContexts, ground truth of a frame,
ground-truth futures and the sample index. `open_shard` / `list_shards` find shards in a folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from sim.common.errors import one_line
from sim.dataset.map_table import map_from_table
from sim.dataset.schema import SHARD_FILES, TRACK_COLUMNS
from sim.hdmap import HDMap
from sim.tracking.track_window import TrackRows, tracks_window
from sim.types import DT_S, HISTORY, HORIZON, ActorStates, ActorType, PredictionContext, SignalStates

__all__ = ["Shard", "ShardError", "is_complete", "list_shards", "open_shard"]


class ShardError(RuntimeError):
    """A shard folder is missing a file or a column, or a file is truncated / damaged; str() is
    one line naming the file."""


def is_complete(shard_dir: Path) -> bool:
    """True when every shard file is present (a finished, renamed shard)."""
    return all((Path(shard_dir) / f).is_file() for f in SHARD_FILES)


def list_shards(data_dir: Path) -> list[Path]:
    """Finished shard folders under data_dir, sorted by name (temp folders are skipped)."""
    data_dir = Path(data_dir)
    if not data_dir.is_dir():
        raise ShardError(f"{data_dir}: dataset folder not found")
    return sorted(p for p in data_dir.iterdir() if not p.name.startswith(".") and is_complete(p))


# ----------------------------------------------------------------------------- reading

def open_shard(data_dir: str | Path, name: str | None = None) -> "Shard":
    """Open the finished shard `name` under `data_dir` (the first one by name when None).

    Raises ShardError naming the folder and the shards it holds when there is no such shard, or
    the file / column that is missing when the shard is broken.
    """
    data_dir = Path(data_dir)
    shards = list_shards(data_dir)
    if name is None:
        if not shards:
            raise ShardError(f"{data_dir}: no shards")
        return Shard.open(shards[0])
    match = [p for p in shards if p.name == name]
    if not match:
        have = ", ".join(p.name for p in shards[:8]) + (", ..." if len(shards) > 8 else "")
        raise ShardError(f"{data_dir}: no shard {name!r} (have: {have or 'none'})")
    return Shard.open(match[0])


class Shard:
    """A read-only shard held in memory as NumPy columns sorted by (frame, actor)."""

    def __init__(self, path: Path, hdmap: HDMap, tracks: pa.Table, signals: pa.Table, meta: dict):
        self.path = Path(path)
        self.name = self.path.name
        self.hdmap = hdmap
        self.meta = meta
        self._init_tracks(tracks)
        self._init_signals(signals)

    @classmethod
    def open(cls, path: str | Path, *, verify: bool = True) -> "Shard":
        """Load a shard folder; raises ShardError naming the missing, truncated or damaged file
        or the missing column. With `verify` (default) the files are checked against the sha256
        sums in meta.json ("files"; a shard written before checksums existed is read as is)."""
        path = Path(path)
        for f in SHARD_FILES:
            if not (path / f).is_file():
                raise ShardError(f"{path}: missing {f}")
        try:
            meta = json.loads((path / "meta.json").read_text())
            if not isinstance(meta, dict):
                raise ValueError("not a JSON object")
        except (OSError, ValueError) as e:
            raise ShardError(f"{path / 'meta.json'}: corrupted shard file ({e})") from None
        if verify:
            _verify(path, meta)
        tracks = _read_parquet(path / "tracks.parquet")
        missing = [c for c in TRACK_COLUMNS if c not in tracks.column_names]
        if missing:
            raise ShardError(f"{path / 'tracks.parquet'}: missing column(s) {', '.join(missing)}")
        map_table, signals = _read_parquet(path / "map.parquet"), _read_parquet(path / "signals.parquet")
        try:
            hdmap = map_from_table(map_table)
        except (KeyError, ValueError, TypeError, pa.ArrowException) as e:
            raise ShardError(f"{path / 'map.parquet'}: corrupted shard file "
                             f"({type(e).__name__}: {e})") from None
        return cls(path, hdmap, tracks, signals, meta)

    def _init_tracks(self, table: pa.Table) -> None:
        c = {k: _to_numpy(table.column(k)) for k in TRACK_COLUMNS}
        order = np.lexsort((c["actor_id"].astype(str), c["frame"]))
        c = {k: v[order] for k, v in c.items()}
        self.actor_names, self._code = np.unique(c["actor_id"].astype(str), return_inverse=True)
        self.actor_names = self.actor_names.astype(object)
        self._col = c
        labels, inverse = np.unique(c["actor_type"].astype(str), return_inverse=True)
        codes = np.array([int(ActorType.from_label(t)) for t in labels], dtype=np.int8)
        self._type_code = codes[inverse].reshape(-1) if len(labels) else np.zeros(0, np.int8)
        frames = c["frame"].astype(np.int64)
        self.frames = np.unique(frames)
        lo = int(self.frames[0]) if len(self.frames) else 0
        hi = int(self.frames[-1]) + 2 if len(self.frames) else 1
        self._frame_lo = lo
        self._frame_start = np.searchsorted(frames, np.arange(lo, hi)).astype(np.int64)

    def _init_signals(self, table: pa.Table) -> None:
        s = {k: _to_numpy(table.column(k)) for k in table.column_names}
        order = np.argsort(s["frame"], kind="stable") if len(s.get("frame", [])) else []
        self._sig = {k: v[order] for k, v in s.items()} if len(order) else s
        f = self._sig.get("frame", np.zeros(0, np.int64)).astype(np.int64)
        self._sig_frames = f

    def _rows(self, first: int, last: int) -> slice:
        """Row slice of frames first..last inclusive (clipped to the shard)."""
        n = len(self._frame_start) - 1
        a = int(np.clip(first - self._frame_lo, 0, n))
        b = int(np.clip(last - self._frame_lo + 1, 0, n))
        return slice(int(self._frame_start[a]), int(self._frame_start[b]))

    @staticmethod
    def time_of(frame):
        """Simulation time (s) of a frame or array of frames: frame 0 is the state after the
        first 0.1 s step."""
        t = (np.asarray(frame, dtype=np.int64) + 1) * DT_S
        return float(t) if t.ndim == 0 else t

    def signals_at(self, frame: int) -> SignalStates:
        a, b = np.searchsorted(self._sig_frames, [frame, frame + 1])
        if a == b:
            return SignalStates.empty()
        s = self._sig
        return SignalStates(s["tls_id"][a:b].astype(object), s["link_index"][a:b].astype(np.int32),
                            s["state"][a:b].astype("<U1"))

    def context(self, frame: int, history: int = HISTORY) -> PredictionContext:
        """Context at `frame`: tracks of frames frame-history..frame (`sim.tracking.track_window`) of the
        actors tracked at frame, and the signals of frame."""
        rows, c = self._rows(frame - history, frame), self._col
        track_rows = TrackRows(
            tick=c["frame"][rows].astype(np.int64) - (frame - history),
            actor_ids=self.actor_names[self._code[rows]], actor_type=self._type_code[rows],
            length_m=c["length"][rows], width_m=c["width"][rows], valid=c["trk_valid"][rows],
            xy_m=np.stack([c["trk_x"][rows], c["trk_y"][rows]], -1),
            vel_mps=np.stack([c["trk_vx"][rows], c["trk_vy"][rows]], -1),
            acc_mps2=np.stack([c["trk_ax"][rows], c["trk_ay"][rows]], -1),
            heading_rad=c["trk_heading"][rows], heading_rate_rps=c["trk_heading_rate"][rows])
        tracks = tracks_window(self.time_of(np.arange(frame - history, frame + 1)), track_rows)
        return PredictionContext(self.hdmap, tracks, self.signals_at(frame))

    def ground_truth(self, frame: int) -> ActorStates:
        """True states (gt_* columns) of every actor in the simulation at `frame`, sorted by id;
        empty ActorStates for a frame the shard does not hold."""
        r, c = self._rows(frame, frame), self._col
        return ActorStates(
            actor_ids=self.actor_names[self._code[r]], actor_type=self._type_code[r].copy(),
            xy_m=np.stack([c["gt_x"][r], c["gt_y"][r]], -1).astype(np.float64).reshape(-1, 2),
            heading_rad=c["gt_heading"][r].astype(np.float64),
            speed_mps=c["gt_speed"][r].astype(np.float64),
            length_m=c["length"][r].astype(np.float64), width_m=c["width"][r].astype(np.float64))

    def future(self, frame: int, actor_ids, horizon: int = HORIZON) -> tuple[np.ndarray, np.ndarray]:
        """Ground-truth centroids at frame+1..frame+horizon: xy_m (K, H, 2), valid (K, H)."""
        ids = list(actor_ids)
        lookup = self._lookup()
        want = np.array([lookup.get(a, -1) for a in ids], dtype=np.int64)
        xy = np.zeros((len(ids), horizon, 2))
        valid = np.zeros((len(ids), horizon), dtype=bool)
        rows = self._rows(frame + 1, frame + horizon)
        codes = self._code[rows]
        slot = np.full(len(self.actor_names) + 1, -1, dtype=np.int64)
        slot[want[want >= 0]] = np.flatnonzero(want >= 0)
        k = slot[codes]
        sel = k >= 0
        h = self._col["frame"][rows][sel].astype(np.int64) - frame - 1
        xy[k[sel], h, 0] = self._col["gt_x"][rows][sel]
        xy[k[sel], h, 1] = self._col["gt_y"][rows][sel]
        valid[k[sel], h] = True
        return xy, valid

    def _lookup(self) -> dict:
        if not hasattr(self, "_id_lookup"):
            self._id_lookup = {a: i for i, a in enumerate(self.actor_names)}
        return self._id_lookup

    def samples(self, actor_types=(ActorType.PEDESTRIAN, ActorType.BICYCLE), stride: int = 1,
                history: int = HISTORY, horizon: int = HORIZON) -> np.ndarray:
        """Every (frame, actor) tracked at all of frame-history..frame with ground truth at all of
        frame+1..frame+horizon, for the given types; frames on a `stride` grid. Structured array
        (frame int64, actor_id object, actor_type int8), sorted by (frame, actor_id)."""
        c = self._col
        order = np.lexsort((c["frame"], self._code))  # by actor, then frame
        code, frame = self._code[order], c["frame"][order].astype(np.int64)
        trk = c["trk_valid"][order].astype(bool)
        new_seg = np.ones(len(order), dtype=bool)
        new_seg[1:] = (code[1:] != code[:-1]) | (frame[1:] != frame[:-1] + 1)
        seg = np.cumsum(new_seg) - 1
        seg_start = np.flatnonzero(new_seg)
        seg_end = np.append(seg_start[1:], len(order))
        remaining = seg_end[seg] - np.arange(len(order)) - 1  # rows after this one in the segment
        run = _run_length(trk, new_seg)  # consecutive tracked rows ending here
        types = self._type_code[order]
        ok = (run >= history + 1) & (remaining >= horizon) & np.isin(types, [int(t) for t in actor_types])
        ok &= frame % max(int(stride), 1) == 0
        out = np.zeros(int(ok.sum()), dtype=[("frame", np.int64), ("actor_id", object),
                                              ("actor_type", np.int8)])
        out["frame"], out["actor_id"], out["actor_type"] = frame[ok], self.actor_names[code[ok]], types[ok]
        return np.sort(out, order=["frame", "actor_id"]) if len(out) else out


def _verify(path: Path, meta: dict) -> None:
    """Raise ShardError naming the first file whose sha256 differs from meta["files"]."""
    from sim.dataset.identity import file_sha256

    sums = meta.get("files")
    if not isinstance(sums, dict):
        return
    for name, want in sorted(sums.items()):
        if file_sha256(path / name) != want:
            raise ShardError(f"{path / name}: corrupted shard file (checksum mismatch); "
                             "regenerate it with sim.generate")


def _read_parquet(path: Path) -> pa.Table:
    """The whole Parquet file; raises ShardError naming the file when it is truncated or damaged
    (a bit flip in a compressed page fails its decompression or its page checksum)."""
    try:
        return pq.read_table(path)
    except (OSError, pa.ArrowException, ValueError) as e:
        why = one_line(e)
        if "magic bytes not found" in why:
            why = "truncated: no Parquet footer"
        raise ShardError(f"{path}: corrupted shard file ({why[:160]}); regenerate it with "
                         "sim.generate") from None


def _to_numpy(column: pa.ChunkedArray) -> np.ndarray:
    """Arrow column -> NumPy; strings become object arrays via dictionary encoding (fast for the
    few distinct ids and labels a shard holds, and no pandas import)."""
    if pa.types.is_string(column.type) or pa.types.is_large_string(column.type):
        enc = column.combine_chunks().dictionary_encode() if column.num_chunks else None
        if enc is None or len(enc) == 0:
            return np.zeros(0, dtype=object)
        names = np.array(enc.dictionary.to_pylist(), dtype=object)
        return names[enc.indices.to_numpy(zero_copy_only=False)]
    return column.to_numpy()


def _run_length(flag: np.ndarray, reset: np.ndarray) -> np.ndarray:
    """Length of the run of True in `flag` ending at each index (0 where False); a run also
    restarts where `reset` is True (a new actor or a gap in frames)."""
    n = len(flag)
    idx = np.arange(n)
    prev = np.concatenate([[False], flag[:-1]]) if n else flag
    start = flag & (reset | ~prev)
    last_start = np.maximum.accumulate(np.where(start, idx, -1)) if n else idx
    return np.where(flag, idx - last_start + 1, 0).astype(np.int64)
