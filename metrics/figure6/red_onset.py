"""Find the cases of the paper's Figure 6 in a shard: a bicyclist approaching a stop line at the
tick its signal turns red.

A case is a (frame, bicyclist) where
  * the signal (tls_id, link_index) of a `lane` stop line of the map (`sim.hdmap.StopLines`: the
    end of a signal-controlled lane that allows bicycles) is red at `frame` and was green or
    yellow at frame - 1 (`predictor.raster.palette.signal_class`: 'r' / 's' red, 'y' / 'Y' /
    'u' / 'o' yellow, 'g' / 'G' green), i.e. `frame` is the first red tick (the red onset);
  * the bicyclist's TRUE position at `frame` projects onto that lane's centreline within
    `lateral_tol_m` of it, at 0.5 m < distance along the lane to its end (the stop line)
    <= `max_distance_m`, its true heading within `max_heading_diff_rad` of the lane's direction
    there and its true speed >= `min_speed_mps`: approaching the line, not standing at it;
  * that lane is the bicyclist's nearest such lane (smallest lateral offset among all
    controlled bicycle lanes it is approaching), so a bicyclist beside a turning lane whose light
    changed is not counted;
  * (frame, bicyclist) is a sample (`Shard.samples`): tracked over the 1 s history and with
    ground truth over the whole 6 s horizon, so every case can be scored.

`find_red_onset_cases(shard)` returns them as one `RedOnsetCases` (frozen arrays), sorted by
(frame, actor id). Deterministic: no randomness.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from predictor.raster.palette import signal_class
from sim.geometry import project_to_segments
from sim.types import ActorType

__all__ = ["RedOnsetCases", "find_red_onset_cases", "signal_series", "lane_position",
           "approach_line"]

RED, YELLOW, GREEN = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class RedOnsetCases:
    """C red-onset cases of one shard.

    shard: the shard folder name. frame: (C,) int64 first red tick. actor_id: (C,) str (object)
    the bicyclist. tls_id: (C,) str (object), link_index: (C,) int32 the signal of its lane's stop
    line. lane_id: (C,) str (object) the approach lane. prev_class: (C,) int8 signal class at
    frame - 1 (1 yellow, 2 green). distance_m: (C,) float64 true distance along the lane to the
    stop line at `frame` (m). lateral_m: (C,) float64 true offset from the centreline (m).
    speed_mps: (C,) float64 true speed at `frame`.
    """

    shard: str
    frame: np.ndarray
    actor_id: np.ndarray
    tls_id: np.ndarray
    link_index: np.ndarray
    lane_id: np.ndarray
    prev_class: np.ndarray
    distance_m: np.ndarray
    lateral_m: np.ndarray
    speed_mps: np.ndarray

    @property
    def num(self) -> int:
        return int(self.frame.shape[0])

    def validate(self) -> None:
        """Raise ValueError if a field's shape or dtype is not the documented one."""
        c = self.num
        want = {"frame": np.int64, "link_index": np.int32, "prev_class": np.int8,
                "distance_m": np.float64, "lateral_m": np.float64, "speed_mps": np.float64,
                "actor_id": object, "tls_id": object, "lane_id": object}
        for name, dtype in want.items():
            v = getattr(self, name)
            if v.shape != (c,) or v.dtype != np.dtype(dtype):
                raise ValueError(f"RedOnsetCases.{name}: {v.shape} {v.dtype}, expected "
                                 f"({c},) {np.dtype(dtype)}")

    def take(self, idx) -> "RedOnsetCases":
        """The cases at integer indices / boolean mask `idx`, in that order."""
        return dataclasses.replace(self, **{f.name: getattr(self, f.name)[idx]
                                            for f in dataclasses.fields(self)
                                            if f.name != "shard"})

    @classmethod
    def empty(cls, shard: str) -> "RedOnsetCases":
        o = np.zeros(0, dtype=object)
        f = np.zeros(0, np.float64)
        return cls(shard, np.zeros(0, np.int64), o, o.copy(), np.zeros(0, np.int32), o.copy(),
                   np.zeros(0, np.int8), f, f.copy(), f.copy())


def signal_series(shard, keys) -> np.ndarray:
    """(F, K) int8 signal class (0 red, 1 yellow, 2 green, -1 none) of the K (tls_id, link_index)
    keys at each of the shard's F frames (`shard.frames` order); a key given twice (crosswalks
    of one joined signal share a link index on imported maps) gets its column twice."""
    keys = [(str(t), int(i)) for t, i in keys]
    slot = {key: k for k, key in enumerate(dict.fromkeys(keys))}
    out = np.full((len(shard.frames), len(slot)), -1, dtype=np.int8)
    for r, frame in enumerate(shard.frames):
        s = shard.signals_at(int(frame))
        cls = signal_class(s.state)
        for t, i, c in zip(s.tls_id, s.link_index, cls):
            k = slot.get((str(t), int(i)))
            if k is not None:
                out[r, k] = c
    return out[:, [slot[key] for key in keys]]


def lane_position(line_m: np.ndarray, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray,
                                                                  np.ndarray]:
    """Project points (N, 2) onto a directed polyline (P >= 2, 2), metres: (N,) lateral offset,
    (N,) distance left along the line to its end (negative past the end: the last segment is
    extended) and (N,) heading (rad) of the segment each point projects onto."""
    a, b = line_m[:-1], line_m[1:]
    seg_len = np.linalg.norm(b - a, axis=1)
    ok = seg_len > 1e-9
    a, b, seg_len = a[ok], b[ok], seg_len[ok]
    g, along, lat, _ = project_to_segments(a, b, np.asarray(xy_m, np.float64), extend_last=True)
    before = np.concatenate([[0.0], np.cumsum(seg_len)])[:-1]
    d = b[g] - a[g]
    return lat, seg_len.sum() - (before[g] + along), np.arctan2(d[:, 1], d[:, 0])


def approach_line(hdmap, lane_index: int, length_m: float, *, join_m: float = 0.5,
                  max_turn_rad: float = math.pi / 6) -> np.ndarray:
    """(P, 2) centreline ending at the end of lane `lane_index`, extended upstream by chaining
    the bicycle centrelines whose last vertex lies within `join_m` of the current first vertex
    and whose last direction is within `max_turn_rad` of the current first direction (the
    nearest such one each time), until it is at least `length_m` long. SUMO splits an edge where
    a turn lane begins, so a controlled lane can be a few metres long: the approach runs over
    the lanes before it."""
    cl = hdmap.centerlines
    line = cl.line(lane_index)
    ends = np.array([cl.line(i)[-1] if len(cl.line(i)) >= 2 else (np.inf, np.inf)
                     for i in range(cl.num)])
    used = {lane_index}
    while np.linalg.norm(np.diff(line, axis=0), axis=1).sum() < length_m and len(used) < 16:
        d0 = line[1] - line[0]
        gap = np.linalg.norm(ends - line[0], axis=1)
        best, best_gap = -1, join_m
        for i in np.flatnonzero(gap <= join_m):
            prev = cl.line(i)
            d1 = prev[-1] - prev[-2]
            turn = abs(math.atan2(d0[0] * d1[1] - d0[1] * d1[0], float(d0 @ d1)))
            if i not in used and cl.allows_bicycle[i] and turn <= max_turn_rad \
                    and gap[i] < best_gap + 1e-12:
                best, best_gap = int(i), gap[i]
        if best < 0:
            break
        used.add(best)
        line = np.concatenate([cl.line(best)[:-1] if best_gap < 1e-6 else cl.line(best), line])
    return line


def _bicycle_stop_lines(hdmap, length_m: float) -> list[tuple[int, np.ndarray]]:
    """[(stop line index, approach centreline (P, 2))] of the lane stop lines on bicycle lanes."""
    cl, sl = hdmap.centerlines, hdmap.stop_lines
    lane_of = {str(lid): i for i, lid in enumerate(cl.lane_ids)}
    out = []
    for s in range(sl.num):
        i = lane_of.get(str(sl.element_id[s]))
        if sl.kind[s] == "lane" and i is not None and cl.allows_bicycle[i] and len(cl.line(i)) >= 2:
            out.append((s, approach_line(hdmap, i, length_m)))
    return out


def find_red_onset_cases(shard, *, max_distance_m: float = 30.0, lateral_tol_m: float = 2.0,
                         max_heading_diff_rad: float = math.pi / 4,
                         min_speed_mps: float = 1.0) -> RedOnsetCases:
    """Every red-onset case of `shard` (module docstring), sorted by (frame, actor id).

    Raises ValueError for a non-positive max_distance_m / lateral_tol_m or a negative
    min_speed_mps."""
    if max_distance_m <= 0 or lateral_tol_m <= 0 or min_speed_mps < 0:
        raise ValueError(f"find_red_onset_cases: max_distance_m {max_distance_m}, lateral_tol_m "
                         f"{lateral_tol_m} must be > 0 and min_speed_mps {min_speed_mps} >= 0")
    lines = _bicycle_stop_lines(shard.hdmap, max_distance_m)
    if not lines or not len(shard.frames):
        return RedOnsetCases.empty(shard.name)
    sl = shard.hdmap.stop_lines
    keys = [(str(sl.tls_id[s]), int(sl.link_index[s])) for s, _ in lines]
    series = signal_series(shard, keys)  # (F, L)
    onset = (series[1:] == RED) & ((series[:-1] == YELLOW) | (series[:-1] == GREEN))
    onset &= np.diff(shard.frames)[:, None] == 1
    samples = shard.samples(actor_types=(ActorType.BICYCLE,))
    rows = []
    for r in np.unique(np.nonzero(onset)[0]):
        frame = int(shard.frames[r + 1])
        ids = set(samples["actor_id"][samples["frame"] == frame].tolist())
        if not ids:
            continue
        gt = shard.ground_truth(frame)
        cols = np.array([k for k, a in enumerate(gt.actor_ids) if a in ids], dtype=np.int64)
        if not len(cols):
            continue
        xy, hdg, spd = gt.xy_m[cols], gt.heading_rad[cols], gt.speed_mps[cols]
        best = np.full(len(cols), -1)
        best_lat = np.full(len(cols), np.inf)
        best_dist = np.zeros(len(cols))
        for j, (_, line) in enumerate(lines):
            lat, dist, lane_hdg = lane_position(line, xy)
            dh = np.abs(np.angle(np.exp(1j * (hdg - lane_hdg))))
            ok = (lat <= lateral_tol_m) & (dist > 0.5) & (dist <= max_distance_m)
            ok &= (dh <= max_heading_diff_rad) & (lat < best_lat)
            best[ok], best_lat[ok], best_dist[ok] = j, lat[ok], dist[ok]
        for k in np.flatnonzero((best >= 0) & (spd >= min_speed_mps)):
            j = int(best[k])
            if onset[r, j]:
                s = lines[j][0]
                rows.append((frame, str(gt.actor_ids[cols[k]]), keys[j][0], keys[j][1],
                             str(sl.element_id[s]), int(series[r, j]), float(best_dist[k]),
                             float(best_lat[k]), float(spd[k])))
    if not rows:
        return RedOnsetCases.empty(shard.name)
    rows.sort(key=lambda x: (x[0], x[1]))
    col = list(zip(*rows))
    return RedOnsetCases(shard.name, np.array(col[0], np.int64), np.array(col[1], dtype=object),
                         np.array(col[2], dtype=object), np.array(col[3], np.int32),
                         np.array(col[4], dtype=object), np.array(col[5], np.int8),
                         np.array(col[6], np.float64), np.array(col[7], np.float64),
                         np.array(col[8], np.float64))
