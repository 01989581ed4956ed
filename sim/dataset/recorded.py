"""Recorded trajectories as shards: ETH/UCY and Stanford Drone annotation files are read into
`RecordedTracks`, resampled to the harness's 10 Hz (`resample`), run through the synthetic
perception + UKF tracker (sim.tracking) and written as an ordinary shard with an empty map by the
one shard writer (`ShardWriter.stream`), under the shard's lock, with its identity and checksums
(sim.dataset.identity / lock), exactly as `sim.generate` publishes a simulated one. docs/recorded.md
describes the formats.

- ETH/UCY (`eth_ucy`): one row `frame agent x y` (whitespace or tab separated; metres), a row
  every 0.4 s (2.5 Hz); the frame numbers step by a constant (10 in most files, 6 in some), taken
  as the smallest positive frame difference of one agent. Every agent is a pedestrian.
- Stanford Drone (`stanford_drone`): one row `track xmin ymin xmax ymax frame lost occluded
  generated "label"` (pixels, 30 frames per second); rows with lost = 1 are dropped, the position
  is the box centre times `metres_per_pixel`, image y (down) becomes world -y (up). Labels:
  Pedestrian -> pedestrian, Biker -> bicycle, Car / Bus / Cart -> vehicle; other labels (Skater)
  are dropped and counted.

A track is cut where two consecutive rows of one agent are more than 1.5 source steps apart; each
piece is linearly interpolated on the 0.1 s grid. Heading is the direction of motion (held while
the agent stands), speed the central-difference speed; box sizes are SUMO's defaults per type.
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import shutil
from pathlib import Path

import numpy as np

from sim.dataset.counts import ShardCounts
from sim.dataset.identity import check_shard, file_sha256, shard_identity, stamp_shard
from sim.dataset.lock import clean_stale, publish, shard_lock, stage_dir
from sim.dataset.writer import ShardWriter
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.tracking.config import TRACKER_DEFAULT, TrackerConfig
from sim.types import DT_S, ActorStates, ActorType, SignalStates

__all__ = ["ETH_UCY_STEP_S", "FORMATS", "SDD_FPS", "SDD_LABELS", "RecordError", "RecordedTracks",
           "Resampled", "empty_map", "read_eth_ucy", "read_stanford_drone", "resample",
           "source_info", "write_recorded_shard"]

FORMATS = ("eth_ucy", "stanford_drone")
ETH_UCY_STEP_S = 0.4   # s between annotated rows of ETH/UCY
SDD_FPS = 30.0         # Stanford Drone video frame rate
SDD_LABELS = {"Pedestrian": ActorType.PEDESTRIAN, "Biker": ActorType.BICYCLE,
              "Car": ActorType.VEHICLE, "Bus": ActorType.VEHICLE, "Cart": ActorType.VEHICLE}
GAP_STEPS = 1.5        # rows further apart than this many source steps cut a track
STANDING_MPS = 0.05    # below this the heading is held
_BOX_M = {ActorType.PEDESTRIAN: (0.215, 0.478), ActorType.BICYCLE: (1.7, 0.65),
          ActorType.VEHICLE: (5.0, 1.8)}  # (length, width): SUMO's default vTypes


class RecordError(ValueError):
    """A recorded file cannot be read or imported; str() is one line naming the file (and line)."""


@dataclasses.dataclass(frozen=True)
class RecordedTracks:
    """R recorded rows sorted by (actor, time): actor_ids (R,) str object array, actor_type (R,)
    int8 ActorType, t_s (R,) float64 seconds from the file's first row, xy_m (R, 2) float64 world
    metres; step_s the recording's step (s); dropped {reason: rows}."""

    actor_ids: np.ndarray
    actor_type: np.ndarray
    t_s: np.ndarray
    xy_m: np.ndarray
    step_s: float
    dropped: dict

    @classmethod
    def from_rows(cls, ids, types, t_s, xy_m, step_s: float, dropped: dict) -> "RecordedTracks":
        ids = np.asarray(ids, dtype=object)
        t = np.asarray(t_s, dtype=np.float64)
        order = np.lexsort((t, ids.astype(str))) if len(ids) else np.zeros(0, np.int64)
        t = t - (t.min() if len(t) else 0.0)
        return cls(ids[order], np.asarray(types, np.int8)[order], t[order],
                   np.asarray(xy_m, np.float64).reshape(-1, 2)[order], float(step_s), dropped)


def _rows(path: Path, width: int, what: str):
    """(line number, fields) of every non-blank, non-# line; RecordError on a short line."""
    try:
        text = Path(path).read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise RecordError(f"{path}: cannot read ({e})") from None
    for n, line in enumerate(text.splitlines(), 1):
        parts = line.split()
        if not parts or parts[0].startswith("#"):
            continue
        if len(parts) < width:
            raise RecordError(f"{path}:{n}: expected {width} fields `{what}`, got {line.strip()!r}")
        yield n, parts


def _numbers(path: Path, n: int, fields: list, names: str) -> list[float]:
    try:
        return [float(v) for v in fields]
    except ValueError:
        raise RecordError(f"{path}:{n}: fields `{names}` must be numbers, got "
                          f"{' '.join(fields)!r}") from None


def read_eth_ucy(path: Path) -> RecordedTracks:
    """An ETH/UCY file (`frame agent x y`, metres, 2.5 Hz). Raises RecordError naming the file
    and line of a bad row, or the file when it holds no agent with two rows."""
    rows = [_numbers(path, n, p[:4], "frame agent x y")
            for n, p in _rows(path, 4, "frame agent x y")]
    if not rows:
        raise RecordError(f"{path}: no rows")
    a = np.asarray(rows, dtype=np.float64)
    ids = np.array([f"ped_{int(v) if v == int(v) else v}" for v in a[:, 1]], dtype=object)
    order = np.lexsort((a[:, 0], ids.astype(str)))
    same = ids[order][1:] == ids[order][:-1]
    diffs = np.diff(a[order, 0])[same]
    if not (diffs > 0).any():
        raise RecordError(f"{path}: no agent has two rows with increasing frames")
    step = float(diffs[diffs > 0].min())
    types = np.full(len(a), int(ActorType.PEDESTRIAN), np.int8)
    return RecordedTracks.from_rows(ids, types, a[:, 0] / step * ETH_UCY_STEP_S, a[:, 2:4],
                                    ETH_UCY_STEP_S, {})


def read_stanford_drone(path: Path, metres_per_pixel: float) -> RecordedTracks:
    """A Stanford Drone annotations.txt (`track xmin ymin xmax ymax frame lost occluded generated
    "label"`, pixels, 30 fps) at `metres_per_pixel` (> 0). Raises RecordError naming the file and
    line of a bad row, or the scale when it is not a positive number."""
    if not (np.isfinite(metres_per_pixel) and metres_per_pixel > 0):
        raise RecordError(f"{path}: metres_per_pixel must be a positive number, got {metres_per_pixel}")
    what = 'track xmin ymin xmax ymax frame lost occluded generated "label"'
    ids, types, t, xy, dropped = [], [], [], [], {"lost": 0}
    for n, p in _rows(path, 10, what):
        v = _numbers(path, n, p[:9], what.rsplit(" ", 1)[0])
        label = " ".join(p[9:]).strip('"')
        if v[6] == 1:
            dropped["lost"] += 1
            continue
        if label not in SDD_LABELS:
            dropped[f"label {label}"] = dropped.get(f"label {label}", 0) + 1
            continue
        ids.append(f"{label.lower()}_{int(v[0])}"), types.append(int(SDD_LABELS[label]))
        t.append(v[5] / SDD_FPS)
        xy.append(((v[1] + v[3]) / 2 * metres_per_pixel, -(v[2] + v[4]) / 2 * metres_per_pixel))
    if not ids:
        raise RecordError(f"{path}: no row of a known label ({', '.join(SDD_LABELS)}) that is "
                          "not lost")
    return RecordedTracks.from_rows(ids, types, t, xy, 1.0 / SDD_FPS, dropped)


@dataclasses.dataclass(frozen=True)
class Resampled:
    """Rows on the 0.1 s grid sorted by (frame, actor id): frame (R,) int64 (frame k is k x 0.1 s
    after the recording's first row), actor_ids (R,) object, actor_type (R,) int8, xy_m (R, 2)
    float64 metres, heading_rad (R,) float64, speed_mps (R,) float64."""

    frame: np.ndarray
    actor_ids: np.ndarray
    actor_type: np.ndarray
    xy_m: np.ndarray
    heading_rad: np.ndarray
    speed_mps: np.ndarray

    def states(self, a: int, b: int) -> ActorStates:
        """ActorStates of rows a:b (one frame), with SUMO's default box per type."""
        types = self.actor_type[a:b]
        box = np.array([_BOX_M.get(ActorType(int(k)), (0.5, 0.5)) for k in types]).reshape(-1, 2)
        return ActorStates(self.actor_ids[a:b], types.copy(), self.xy_m[a:b],
                           self.heading_rad[a:b], self.speed_mps[a:b], box[:, 0], box[:, 1])


def _piece(t: np.ndarray, xy: np.ndarray, dt_s: float):
    """(frames, xy, heading, speed) of one gap-free piece on the dt_s grid (None if < 2 rows)."""
    k = np.arange(int(np.ceil(t[0] / dt_s - 1e-9)), int(np.floor(t[-1] / dt_s + 1e-9)) + 1)
    if len(k) < 2:
        return None
    g = np.stack([np.interp(k * dt_s, t, xy[:, 0]), np.interp(k * dt_s, t, xy[:, 1])], -1)
    v = np.gradient(g, dt_s, axis=0)  # (F, 2)
    speed = np.hypot(v[:, 0], v[:, 1])
    heading = np.where(speed >= STANDING_MPS, np.arctan2(v[:, 1], v[:, 0]), np.nan)
    moving = np.flatnonzero(~np.isnan(heading))
    if not len(moving):
        heading[:] = 0.0
    else:  # hold the last heading while standing (the first one before the first move)
        held = np.maximum.accumulate(np.where(~np.isnan(heading), np.arange(len(k)), moving[0]))
        heading = heading[held]
    return k, g, heading, speed


def resample(rec: RecordedTracks, dt_s: float = DT_S) -> Resampled:
    """Interpolate every gap-free piece of every track on the dt_s grid (module docstring)."""
    out = {k: [] for k in ("frame", "ids", "type", "xy", "heading", "speed")}
    bounds = np.r_[0, np.flatnonzero(rec.actor_ids[1:] != rec.actor_ids[:-1]) + 1, len(rec.t_s)]
    for a, b in zip(bounds[:-1], bounds[1:]):
        t, xy = rec.t_s[a:b], rec.xy_m[a:b]
        keep = np.r_[True, np.diff(t) > 1e-9]  # a repeated time keeps its first row
        t, xy = t[keep], xy[keep]
        cuts = np.flatnonzero(np.diff(t) > GAP_STEPS * rec.step_s) + 1
        for c, d in zip(np.r_[0, cuts], np.r_[cuts, len(t)]):
            piece = _piece(t[c:d], xy[c:d], dt_s)
            if piece is None:
                continue
            k, g, heading, speed = piece
            out["frame"].append(k), out["xy"].append(g), out["heading"].append(heading)
            out["speed"].append(speed), out["ids"].append(np.full(len(k), rec.actor_ids[a], object))
            out["type"].append(np.full(len(k), rec.actor_type[a], np.int8))
    if not out["frame"]:
        raise RecordError("no track spans two 0.1 s ticks")
    cat = {k: np.concatenate(v) for k, v in out.items()}
    order = np.lexsort((cat["ids"].astype(str), cat["frame"]))
    return Resampled(cat["frame"][order].astype(np.int64), cat["ids"][order], cat["type"][order],
                     cat["xy"][order], cat["heading"][order], cat["speed"][order])


def empty_map(name: str = "") -> HDMap:
    """An HD map with no polygons, centrelines or stop lines (recorded data without a network)."""
    return HDMap({}, Centerlines.from_list([], []), StopLines.empty(), name)


def _versions() -> dict:
    def v(pkg):
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return ""
    return {"package": v("vru-harness"), "numpy": v("numpy"), "pyarrow": v("pyarrow")}


def _track(data: Resampled, writer: ShardWriter, tracker_cfg: TrackerConfig, seed: int) -> int:
    """Run the tracker over every tick of `data` and add them to `writer`; returns the ticks."""
    from sim.tracking.tracker import Tracker

    tracker = Tracker(tracker_cfg, seed=seed)
    ticks = int(data.frame[-1]) + 1
    starts = np.searchsorted(data.frame, np.arange(ticks + 1))
    for f in range(ticks):
        actors = data.states(int(starts[f]), int(starts[f + 1]))
        t_s = (f + 1) * DT_S  # as in simulated shards: frame 0 is the state after one step
        writer.add_tick(f, t_s, actors, tracker.step(t_s, actors), SignalStates.empty())
    return ticks


def write_recorded_shard(data: Resampled, out_dir: Path, scenario: str, *, seed: int,
                         source: dict, tracker: TrackerConfig = TRACKER_DEFAULT,
                         overwrite: bool = False) -> tuple[Path, bool]:
    """Track `data` (perception noise seeded by `seed`) and publish shard
    out_dir/<scenario>_s<seed:03d> (empty map; meta "scenario": `scenario`, "backend":
    "recorded", "source": `source`), under the shard's lock. Returns (shard folder, True when an
    identical shard was already there). Raises RecordError when a shard made from other input or
    settings is in the way and not `overwrite`."""
    out_dir = Path(out_dir)
    name = f"{scenario}_s{int(seed):03d}"
    ticks = int(data.frame[-1]) + 1
    identity = shard_identity(backend="recorded", seed=seed, duration_s=ticks * DT_S, dt_s=DT_S,
                              versions=_versions(), scenario={"source": source},
                              tracker=dataclasses.asdict(tracker))
    final = out_dir / name
    with shard_lock(out_dir, name, who="sim.import_tracks"):
        clean_stale(out_dir, name)
        check = check_shard(final, identity)
        if check.state == "present":
            return final, True
        if check.state in ("different", "unkeyed") and not overwrite:
            raise RecordError(f"{check.detail}; --overwrite replaces it")
        stage = stage_dir(out_dir, name)
        try:
            counts = ShardCounts()
            with ShardWriter.stream(stage, name, on_flush=counts.add) as writer:
                _track(data, writer, tracker, seed)
                writer.flush()
                counts.close()
                writer.finish(empty_map(name), {
                    "scenario": scenario, "seed": int(seed), "backend": "recorded",
                    "duration_s": ticks * DT_S, "ticks": ticks, "dt_s": DT_S,
                    "versions": _versions(), "net": "", "source": source,
                    "counts": {"actors": counts.actors, "rows": writer.rows, "teleports": 0,
                               "collisions": 0},
                    "tracker": dataclasses.asdict(tracker)})
            stamp_shard(stage / name, identity)
            publish(stage / name, final)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    return final, False


def source_info(path: Path, fmt: str, rec: RecordedTracks, metres_per_pixel: float | None) -> dict:
    """The meta.json "source" entry of an imported file (its sha256 enters the shard identity)."""
    return {"format": fmt, "file": Path(path).name, "sha256": file_sha256(path),
            "metres_per_pixel": metres_per_pixel, "rows": int(len(rec.t_s)),
            "dropped": dict(sorted(rec.dropped.items()))}
