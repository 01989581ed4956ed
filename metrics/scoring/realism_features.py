"""Realism features of VRU motion: the protocol of `realism_reference.json` (beside this file).

Tracks are positions every `STEP_S` (0.4 s, the real data's step), cut at gaps, at least
`MIN_POSITIONS` long. Per step: speed (m/s), speed over its track's median (tracks with a median
above `MOVING_MPS`), longitudinal acceleration (m/s^2), yaw rate (rad/s: the wrapped heading change
between consecutive displacements, both faster than `MOVING_MPS`), and per track the largest
|heading change| within one step (deg). Histograms on the reference's bin edges (values clipped
into the outer bins, normalised to sum 1) are compared by the Jensen-Shannon divergence in bits
(0 = same, 1 = disjoint).

Also: constant-velocity predictability (observe 8 positions, predict 12 = 4.8 s with the velocity
of the last two observed; windows at every step; ADE / FDE in metres, normalised by the window's
mean future speed x 4.8 s over windows faster than `MOVING_MPS`), the share of yaw steps with
zero heading change (|change| < `ZERO_TURN_RAD`), of steps within 5 % of the track's median speed,
of tracks with a step turning more than 60 degrees, and start / stop times on the same tracks at
10 Hz: from standstill (< `STILL_MPS`) to `CRUISE_FRACTION` of the track's cruise speed (median of
its moving 0.1 s steps) and back.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Sequence

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from sim.types import DT_S, wrap_angle

__all__ = ["BIG_TURN_DEG", "CRUISE_FRACTION", "FEATURES", "MIN_POSITIONS", "MOVING_MPS",
           "OBSERVED", "PREDICTED", "REFERENCE_PATH", "STEP_S", "STEP_TICKS", "STILL_MPS",
           "ZERO_TURN_RAD", "CVScores", "Features", "TrackSet", "big_turn_points", "cut_tracks", "cv_scores",
           "histogram", "js_divergence", "load_reference", "motion_shares", "start_stop_times",
           "step_features", "summarize"]

STEP_S = 0.4                         # s between positions (the real data's 2.5 Hz)
STEP_TICKS = int(round(STEP_S / DT_S))  # 4 shard ticks per step
MIN_POSITIONS = 20                   # positions per track (7.6 s)
MOVING_MPS = 0.3                     # steps faster than this have a heading
STILL_MPS = 0.2                      # standstill for start / stop times (m/s)
CRUISE_FRACTION = 0.8                # a start ends at this share of the cruise speed
ZERO_TURN_RAD = 1e-6                 # |heading change| below this is "zero" (float round-off)
NEAR_CONSTANT = 0.05                 # "near-constant speed": within 5 % of the track's median
BIG_TURN_DEG = 60.0                  # a track "jumps" when one step turns more than this
OBSERVED, PREDICTED = 8, 12          # constant-velocity windows: 3.2 s observed, 4.8 s predicted
FEATURES = ("speed", "speed_over_track_median", "accel", "yaw_rate", "max_turn_per_track")
REFERENCE_PATH = Path(__file__).with_name("realism_reference.json")


def load_reference(path: Path = REFERENCE_PATH) -> dict:
    """The reference statistics ({"protocol", "provenance", "sources"}); raises ValueError naming
    the file when it is missing or malformed."""
    try:
        ref = json.loads(Path(path).read_text())
        if not isinstance(ref.get("sources"), dict):
            raise ValueError("no 'sources' object")
    except (OSError, ValueError, AttributeError) as e:
        raise ValueError(f"{path}: cannot read the realism reference ({e})") from None
    return ref


@dataclasses.dataclass(frozen=True)
class TrackSet:
    """K tracks of one actor type.

    coarse: K arrays (T_k, 2) float64, world metres, one position every STEP_S (T_k >= MIN_POSITIONS).
    fine: K arrays (F_k, 2) float64, the same tracks every 0.1 s (start / stop times).
    """

    coarse: tuple
    fine: tuple

    @property
    def num(self) -> int:
        return len(self.coarse)

    @property
    def steps(self) -> int:
        """Number of 0.4 s displacements."""
        return int(sum(len(t) - 1 for t in self.coarse))

    def __add__(self, other: "TrackSet") -> "TrackSet":
        return TrackSet(self.coarse + other.coarse, self.fine + other.fine)


def cut_tracks(frame: np.ndarray, xy_m: np.ndarray, every: int = STEP_TICKS,
               min_positions: int = MIN_POSITIONS) -> TrackSet:
    """Tracks of one actor: frame (N,) int64 ticks sorted ascending, xy_m (N, 2) metres. Cut at
    every gap in the frames, each run kept at every `every`-th tick from its start; runs with at
    least `min_positions` such positions are kept (with their full-rate positions)."""
    frame = np.asarray(frame, dtype=np.int64)
    cuts = np.flatnonzero(np.diff(frame) != 1) + 1
    coarse, fine = [], []
    for a, b in zip(np.r_[0, cuts], np.r_[cuts, len(frame)]):
        run = np.asarray(xy_m[a:b], dtype=np.float64)
        if len(run[::every]) >= min_positions:
            coarse.append(run[::every])
            fine.append(run)
    return TrackSet(tuple(coarse), tuple(fine))


@dataclasses.dataclass(frozen=True)
class Features:
    """Pooled per-step features of a TrackSet (see the module docstring): speed (S,) m/s,
    speed_over_track_median (S',) ratio, accel (A,) m/s^2, yaw_rate (Y,) rad/s, max_turn_per_track
    (K',) deg (tracks with at least one yaw step)."""

    speed: np.ndarray
    speed_over_track_median: np.ndarray
    accel: np.ndarray
    yaw_rate: np.ndarray
    max_turn_per_track: np.ndarray

    def get(self, name: str) -> np.ndarray:
        return getattr(self, name)


def _turns(p: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(speed (T-1,) m/s, moving (T-2,) both steps of a turn faster than MOVING_MPS, turn (T-2,)
    wrapped heading change in rad) of a track (T, 2) with one position every step_s."""
    d = np.diff(p, axis=0)  # (T-1, 2)
    speed = np.hypot(d[:, 0], d[:, 1]) / step_s
    moving = (speed[:-1] > MOVING_MPS) & (speed[1:] > MOVING_MPS)
    turn = wrap_angle(np.diff(np.arctan2(d[:, 1], d[:, 0])))
    return speed, moving, turn


def _track_features(p: np.ndarray, step_s: float) -> tuple:
    speed, moving, turn = _turns(p, step_s)
    med = float(np.median(speed))
    ratio = speed / med if med > MOVING_MPS else np.zeros(0)
    turn = turn[moving]  # rad per step
    max_turn = np.degrees(np.abs(turn)).max(initial=0.0) if len(turn) else None
    return speed, ratio, np.diff(speed) / step_s, turn / step_s, max_turn


def big_turn_points(p: np.ndarray, step_s: float = STEP_S) -> np.ndarray:
    """(K, 2) metres: where a track (T, 2), one position every step_s, turns by more than
    BIG_TURN_DEG between two moving steps (the position between the two steps): the steps that
    make `motion_shares`' "tracks with a > 60 degree step"."""
    p = np.asarray(p, dtype=np.float64)
    if len(p) < 3:
        return np.zeros((0, 2))
    _, moving, turn = _turns(p, step_s)
    return p[1:-1][moving & (np.degrees(np.abs(turn)) > BIG_TURN_DEG)]


def step_features(tracks: Sequence[np.ndarray], step_s: float = STEP_S) -> Features:
    """Features of tracks (each (T, 2) metres, one position every step_s seconds)."""
    parts = [_track_features(np.asarray(p, dtype=np.float64), step_s) for p in tracks]
    cat = [np.concatenate([q[i] for q in parts]) if parts else np.zeros(0) for i in range(4)]
    max_turn = np.array([q[4] for q in parts if q[4] is not None], dtype=np.float64)
    return Features(*cat, max_turn)


def histogram(values: np.ndarray, edges: Sequence[float]) -> np.ndarray:
    """(B,) normalised histogram (sums to 1; zeros when there are no values) of values on the B+1
    edges, values clipped into the outer bins."""
    edges = np.asarray(edges, dtype=np.float64)
    counts, _ = np.histogram(np.clip(values, edges[0], edges[-1]), bins=edges)
    total = counts.sum()
    return counts / total if total else counts.astype(np.float64)


def js_divergence(p: np.ndarray, q: np.ndarray) -> float:
    """Jensen-Shannon divergence in bits (base 2, in [0, 1]) of two histograms (each normalised
    here). Raises ValueError on different lengths, negative or all-zero histograms."""
    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    if p.shape != q.shape or (p < 0).any() or (q < 0).any() or p.sum() <= 0 or q.sum() <= 0:
        raise ValueError(f"js_divergence: need two non-negative, non-empty histograms of one "
                         f"length, got {p.shape} and {q.shape}")
    p, q = p / p.sum(), q / q.sum()
    m = 0.5 * (p + q)

    def kl(a):
        k = a > 0
        return float(np.sum(a[k] * np.log2(a[k] / m[k])))

    return max(0.0, 0.5 * kl(p) + 0.5 * kl(q))


@dataclasses.dataclass(frozen=True)
class CVScores:
    """Constant-velocity predictability over the windows faster than MOVING_MPS: n windows,
    ade_m / fde_m their means (m), nade / nfde = sum(error) / sum(mean speed x 4.8 s)."""

    n: int
    ade_m: float
    fde_m: float
    nade: float
    nfde: float


def cv_scores(tracks: Sequence[np.ndarray], step_s: float = STEP_S) -> CVScores:
    """Constant-velocity ADE / FDE of every window of OBSERVED + PREDICTED positions."""
    ade, fde, norm = [], [], []
    w = OBSERVED + PREDICTED
    k = np.arange(1, PREDICTED + 1)[None, :, None]  # (1, 12, 1)
    for p in tracks:
        if len(p) < w:
            continue
        win = sliding_window_view(np.asarray(p, np.float64), (w, 2))[:, 0]  # (W, 20, 2)
        last = win[:, OBSERVED - 1]  # (W, 2)
        pred = last[:, None] + (last - win[:, OBSERVED - 2])[:, None] * k  # (W, 12, 2)
        err = np.linalg.norm(pred - win[:, OBSERVED:], axis=-1)  # (W, 12)
        path = np.linalg.norm(np.diff(win[:, OBSERVED - 1:], axis=1), axis=-1).sum(1)  # (W,) m
        keep = path / (PREDICTED * step_s) > MOVING_MPS
        ade.append(err.mean(1)[keep]), fde.append(err[keep, -1]), norm.append(path[keep])
    if not ade or not sum(len(a) for a in ade):
        return CVScores(0, float("nan"), float("nan"), float("nan"), float("nan"))
    ade, fde, norm = (np.concatenate(v) for v in (ade, fde, norm))
    return CVScores(len(ade), float(ade.mean()), float(fde.mean()), float(ade.sum() / norm.sum()),
                    float(fde.sum() / norm.sum()))


def motion_shares(f: Features) -> dict:
    """{zero_heading_share: yaw steps with |change| < ZERO_TURN_RAD, near_constant_share: steps
    within NEAR_CONSTANT of the track median speed, big_turn_track_share: tracks with a step over
    BIG_TURN_DEG}; NaN where nothing counts."""
    def share(mask):
        return float(mask.mean()) if mask.size else float("nan")

    return {"zero_heading_share": share(np.abs(f.yaw_rate * STEP_S) < ZERO_TURN_RAD),
            "near_constant_share": share(np.abs(f.speed_over_track_median - 1.0) <= NEAR_CONSTANT),
            "big_turn_track_share": share(f.max_turn_per_track > BIG_TURN_DEG)}


def _events(speed: np.ndarray, cruise: float) -> tuple[list, list]:
    still, fast = speed < STILL_MPS, speed >= CRUISE_FRACTION * cruise
    starts, stops = [], []
    for i in np.flatnonzero(still[:-1] & ~still[1:]):  # leaves standstill after step i
        later = np.flatnonzero(fast[i + 1:] | still[i + 1:])
        if len(later) and fast[i + 1 + later[0]]:
            starts.append(int(later[0]) + 1)
    for i in np.flatnonzero(~still[:-1] & still[1:]):  # standstill from step i + 1
        before = np.flatnonzero(fast[:i + 1] | still[:i + 1])
        if len(before) and fast[before[-1]]:
            stops.append(int(i + 1 - before[-1]))
    return starts, stops


def start_stop_times(fine: Sequence[np.ndarray], dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """(start_s, stop_s): seconds from standstill to CRUISE_FRACTION of cruise speed and back, of
    every start / stop in tracks at dt_s (each (F, 2) metres); an instant one takes one tick."""
    starts, stops = [], []
    for p in fine:
        d = np.diff(np.asarray(p, np.float64), axis=0)
        speed = np.hypot(d[:, 0], d[:, 1]) / dt_s
        moving = speed[speed > MOVING_MPS]
        if len(speed) < 2 or not len(moving):
            continue
        a, b = _events(speed, float(np.median(moving)))
        starts += a
        stops += b
    return np.asarray(starts, np.float64) * dt_s, np.asarray(stops, np.float64) * dt_s


def _quantiles(x: np.ndarray) -> dict:
    if not len(x):
        return {"n": 0, "median": float("nan"), "p10": float("nan"), "p90": float("nan"),
                "within_one_tick": float("nan")}
    return {"n": int(len(x)), "median": float(np.median(x)), "p10": float(np.percentile(x, 10)),
            "p90": float(np.percentile(x, 90)),
            "within_one_tick": float(np.mean(x <= DT_S + 1e-9))}


def summarize(tracks: TrackSet, sources: dict) -> dict:
    """Every realism figure of `tracks` against the reference `sources` ({key: source} of one
    actor type): tracks, steps, speed quantiles, the shares, cv, start / stop, and per source the
    histograms on its edges with the divergence per feature and their mean."""
    f = step_features(tracks.coarse)
    cv = cv_scores(tracks.coarse)
    starts, stops = start_stop_times(tracks.fine)
    pct = (lambda q: float(np.percentile(f.speed, q))) if len(f.speed) else (lambda q: float("nan"))
    out = {"tracks": tracks.num, "steps": tracks.steps,
           "speed_mps": {"median": pct(50), "p90": pct(90), "p99": pct(99)},
           **motion_shares(f), "cv": dataclasses.asdict(cv),
           "start_s": _quantiles(starts), "stop_s": _quantiles(stops), "sources": {}}
    for key, src in sources.items():
        hists, div = {}, {}
        for name in FEATURES:
            ref = src["features"][name]
            hists[name] = histogram(f.get(name), ref["bin_edges"])
            div[name] = (js_divergence(hists[name], ref["density"]) if hists[name].sum() > 0
                         else float("nan"))
        div["mean"] = float(np.mean([div[n] for n in FEATURES]))
        out["sources"][key] = {"divergence": div,
                               "histogram": {n: h.round(6).tolist() for n, h in hists.items()}}
    return out
