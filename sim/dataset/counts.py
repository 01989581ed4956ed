"""Actor and sample counts of a shard while it is streamed, in bounded memory (the summary that
`sim.generate` prints and records in meta.json)."""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from sim.types import HISTORY, HORIZON, ActorType, VRU_TYPES

__all__ = ["ShardCounts"]

_SAMPLE_TYPES = (*VRU_TYPES, ActorType.VEHICLE)  # sample counts in the summary


def _codes(column: pa.ChunkedArray) -> tuple[np.ndarray, list]:
    """(int codes (N,), distinct values) of a string column."""
    enc = column.combine_chunks().dictionary_encode()
    return enc.indices.to_numpy(zero_copy_only=False), enc.dictionary.to_pylist()


class ShardCounts:
    """Actor and sample counts of a streamed shard, fed one tracks row group at a time (`add`)
    in bounded memory. A sample is what `Shard.samples` counts: an actor tracked at every frame
    f-HISTORY..f with rows at every frame f+1..f+HORIZON (tests/test_writer.py checks the two
    agree). Each row group is counted together with the last HISTORY + HORIZON frames before it
    (`_tail`), for the frames not counted yet; `close` counts the frames left at the end.
    """

    def __init__(self):
        self._types: dict[str, str] = {}  # actor id -> type label
        self._tail: pa.Table | None = None
        self._counted = -1  # samples at frames <= this are counted
        self.samples = {ActorType(t).label: 0 for t in _SAMPLE_TYPES}

    def add(self, tracks: pa.Table, *, final: bool = False) -> None:
        import pyarrow.compute as pc

        window = tracks if self._tail is None else pa.concat_tables([self._tail, tracks])
        if window.num_rows == 0:
            return
        code, names = _codes(window.column("actor_id"))
        tcode, labels = _codes(window.column("actor_type"))
        first = np.unique(code, return_index=True)[1]
        for a, t in zip(np.asarray(names, object)[code[first]], np.asarray(labels, object)[tcode[first]]):
            self._types.setdefault(a, t)
        frame = window.column("frame").to_numpy()
        last = int(frame.max())
        upto = last if final else last - HORIZON
        if upto > self._counted:
            order = np.lexsort((frame, code))  # by actor, then frame
            code, frame, tcode = code[order], frame[order], tcode[order]
            trk = window.column("trk_valid").to_numpy(zero_copy_only=False)[order]
            n, idx = len(order), np.arange(len(order))
            new_seg = np.ones(n, bool)  # a new actor or a gap in frames
            new_seg[1:] = (code[1:] != code[:-1]) | (frame[1:] != frame[:-1] + 1)
            seg_start = np.flatnonzero(new_seg)
            seg_end = np.append(seg_start[1:], n)[np.cumsum(new_seg) - 1]
            prev = np.concatenate([[False], trk[:-1]])
            run_start = np.maximum.accumulate(np.where(trk & (new_seg | ~prev), idx, -1))
            ok = trk & (idx - run_start + 1 >= HISTORY + 1) & (seg_end - idx - 1 >= HORIZON)
            ok &= (frame > self._counted) & (frame <= upto)
            per_label = np.bincount(tcode[ok], minlength=len(labels))
            for label, k in zip(labels, per_label):
                if label in self.samples:
                    self.samples[label] += int(k)
            self._counted = upto
        self._tail = window.filter(pc.greater(window.column("frame"), last - HISTORY - HORIZON))

    def close(self) -> None:
        """Count the samples of the frames after the last full window (end of the shard)."""
        if self._tail is not None:
            self.add(self._tail.schema.empty_table(), final=True)

    @property
    def actors(self) -> dict:
        """{actor type label: number of distinct actors}, sorted by label."""
        out: dict[str, int] = {}
        for t in self._types.values():
            out[t] = out.get(t, 0) + 1
        return dict(sorted(out.items()))
