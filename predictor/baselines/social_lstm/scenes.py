"""Scenes: the trajectories of one recording (agents of different scenes are never neighbours),
built from rows (frame, agent_id, x, y) or read from text files in the common ETH/UCY format
(`frame agent x y`, whitespace or tab separated, one scene per file)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

__all__ = ["Scene", "as_scenes", "is_scene_list", "is_many", "load_scene_file", "load_scene_folder",
           "last_frames"]


@dataclasses.dataclass(frozen=True)
class Scene:
    """One scene on a regular frame grid.

    frames: (F,) float64 frame numbers, evenly spaced (a missing frame is an all-invalid row);
    agent_ids: (M,) int64 when the ids are integral numbers, else str;
    xy_m: (F, M, 2) float64 positions in metres (0 where invalid); valid: (F, M) bool;
    name: a label (the file stem for scenes read from files).
    """

    frames: np.ndarray
    agent_ids: np.ndarray
    xy_m: np.ndarray
    valid: np.ndarray
    name: str = ""

    def validate(self) -> None:
        """Raise ValueError when shapes or dtypes disagree with the field docs."""
        f, m = len(self.frames), len(self.agent_ids)
        if self.xy_m.shape != (f, m, 2) or self.valid.shape != (f, m):
            raise ValueError(f"Scene {self.name!r}: xy_m {self.xy_m.shape} / valid "
                             f"{self.valid.shape} do not fit {f} frames x {m} agents")
        if self.xy_m.dtype != np.float64 or self.valid.dtype != bool:
            raise ValueError(f"Scene {self.name!r}: need float64 xy_m and bool valid "
                             f"(got {self.xy_m.dtype}, {self.valid.dtype})")
        bad = np.argwhere(self.valid & ~np.isfinite(self.xy_m).all(axis=-1))
        if len(bad):
            f, a = bad[0]
            raise ValueError(f"Scene {self.name!r}: agent {self.agent_ids[a]} at frame "
                             f"{self.frames[f]:g} has a non-finite position {self.xy_m[f, a]}")

    @classmethod
    def from_rows(cls, rows, *, name: str = "") -> "Scene":
        """Rows (R, 4) of (frame, agent_id, x, y). The frame step is the smallest difference
        between frames. Raises ValueError naming the row (0-based) and column for a bad shape, a
        value that is not a finite number (NaN frame, id or coordinate), a frame off the grid
        of the others, or an agent that appears twice in one frame."""
        where = f"trajectories{f' {name!r}' if name else ''}"
        return _scene(np.asarray(rows), name=name, where=where, lines=None)

    def crop(self, start: int, stop: int) -> "Scene":
        """Frames [start, stop) (grid indices, as a slice); agents absent from them are dropped."""
        valid = self.valid[start:stop]
        keep = valid.any(axis=0)
        return Scene(self.frames[start:stop], self.agent_ids[keep], self.xy_m[start:stop][:, keep],
                     valid[:, keep], self.name)

    def split(self, fraction: float) -> tuple["Scene", "Scene"]:
        """(first `fraction` of the frames, the rest): e.g. 0.8 keeps the last 20 % for
        validation. Raises ValueError unless 0 < fraction < 1."""
        if not 0.0 < fraction < 1.0:
            raise ValueError(f"Scene.split: fraction must be in (0, 1), got {fraction}")
        cut = int(round(len(self.frames) * fraction))
        return self.crop(0, cut), self.crop(cut, len(self.frames))


COLUMNS = ("frame", "agent_id", "x", "y")
# A coarser grid that all but this share of the frames follow means the rest are typos, not a
# finer grid (e.g. frames every 10 and one at 65 is refused, not re-gridded at step 5).
_OFF_GRID_SHARE = 0.1


def _at(i: int, lines) -> str:
    return f"row {i}" if lines is None else f"line {lines[i]}"


def _numbers(column: np.ndarray, j: int, where: str, lines) -> np.ndarray:
    """Column j as float64; raises ValueError at the first entry that is not a finite number."""
    try:
        out = column.astype(np.float64)
    except (TypeError, ValueError):
        out = np.array([_float(v) for v in column])
    bad = np.flatnonzero(~np.isfinite(out))
    if len(bad):
        i = int(bad[0])
        shown = repr(column[i]) if isinstance(column[i], str) else f"{out[i]}"
        raise ValueError(f"{where}: {_at(i, lines)}, column {COLUMNS[j]}: {shown} is not a "
                         f"finite number")
    return out


def _float(v) -> float:
    try:
        return float(v)
    except (TypeError, ValueError):
        return float("nan")


def _ids(column: np.ndarray, where: str, lines) -> np.ndarray:
    """Agent ids as ints when the column is numeric and integral, as str when it is not numeric
    at all; NaN / inf ids are refused (ValueError)."""
    try:
        f = column.astype(np.float64)
    except (TypeError, ValueError):
        return column.astype(str)
    _numbers(f, 1, where, lines)
    return f.astype(np.int64) if np.all(f == np.rint(f)) else column.astype(str)


def _grid(frame: np.ndarray, where: str, lines) -> tuple[np.ndarray, float, np.ndarray]:
    """(unique frames, step, (R,) grid index of each row). The step is the smallest gap, unless
    a coarser grid (the most common gap) holds all but a few frames: those are refused."""
    uniq = np.unique(frame)
    if len(uniq) == 1:
        return uniq, 1.0, np.zeros(len(frame), np.int64)
    gaps = np.diff(uniq)
    vals, counts = np.unique(gaps, return_counts=True)
    common = float(vals[counts == counts.max()].max())  # ties: the coarser grid
    res = np.round((uniq - uniq[0]) / common, 6) % 1.0
    r_vals, r_counts = np.unique(res, return_counts=True)
    off = uniq[res != r_vals[np.argmax(r_counts)]]
    step = float(gaps.min())
    pos = (frame - uniq[0]) / step
    fi = np.rint(pos).astype(np.int64)
    bad = np.flatnonzero(np.abs(pos - fi) > 1e-6)
    if len(off) and (len(off) <= _OFF_GRID_SHARE * len(uniq) or len(bad)):
        i = int(np.flatnonzero(frame == off[0])[0])
        raise ValueError(f"{where}: {_at(i, lines)}, column frame: frame {off[0]:g} is off the "
                         f"regular grid of step {common:g} that the other frames follow "
                         f"({len(off)} such frame(s) of {len(uniq)}; fix or drop them)")
    if len(bad):
        i = int(bad[0])
        raise ValueError(f"{where}: {_at(i, lines)}, column frame: frame {frame[i]:g} is not on "
                         f"the regular grid of step {step:g}")
    return uniq, step, fi


def _scene(rows: np.ndarray, *, name: str, where: str, lines) -> Scene:
    """`Scene.from_rows` with errors prefixed by `where`; `lines` (R,) the file line of each
    row (None: rows are named by index)."""
    if rows.ndim != 2 or rows.shape[1] != 4 or rows.shape[0] == 0:
        raise ValueError(f"{where} must be a non-empty (R, 4) array of frame, agent_id, x, y "
                         f"(a scene file: load_scene_file(path), or pass the path); got shape "
                         f"{rows.shape}")
    frame = _numbers(rows[:, 0], 0, where, lines)
    ids, ai = np.unique(_ids(rows[:, 1], where, lines), return_inverse=True)
    xy_m = np.stack([_numbers(rows[:, j], j, where, lines) for j in (2, 3)], axis=1)
    uniq, step, fi = _grid(frame, where, lines)
    key = fi * len(ids) + ai
    order = np.argsort(key, kind="stable")
    dup = np.flatnonzero(np.diff(key[order]) == 0)
    if len(dup):
        i, k = sorted(order[dup[0]:dup[0] + 2])
        raise ValueError(f"{where}: {_at(i, lines)} and {_at(k, lines)}: agent {ids[ai[i]]} "
                         f"appears twice in frame {frame[i]:g}")
    n_frames = int(fi.max()) + 1
    xy = np.zeros((n_frames, len(ids), 2), np.float64)
    valid = np.zeros((n_frames, len(ids)), bool)
    xy[fi, ai] = xy_m
    valid[fi, ai] = True
    return Scene(uniq[0] + step * np.arange(n_frames), ids, xy, valid, name)


def as_scenes(trajectories, *, scene=None) -> list[Scene]:
    """Scenes from what `fit` / `predict` / `evaluate` accept: a Scene, one (R, 4) rows array
    (one scene), a scene file path (`load_scene_file`), a folder path (every *.txt in it,
    `load_scene_folder`), a list of any of these (one scene each, a folder's files each), or
    rows with a scene column `scene` (R,) of labels (one scene per label, sorted by label).

    Raises ValueError for an empty list, a scene column of the wrong length, or bad rows;
    FileNotFoundError for a missing path.
    """
    if isinstance(trajectories, Scene):
        trajectories.validate()
        return [trajectories]
    if isinstance(trajectories, (str, os.PathLike)):
        path = Path(trajectories)
        return load_scene_folder(path) if path.is_dir() else [load_scene_file(path)]
    if isinstance(trajectories, (list, tuple)) and not trajectories:
        raise ValueError("trajectories: an empty list of scenes")
    if is_scene_list(trajectories):
        out = []
        for i, t in enumerate(trajectories):
            out += as_scenes(t) if isinstance(t, (Scene, str, os.PathLike)) else [
                Scene.from_rows(t, name=f"scene{i}")]
        return out
    rows = np.asarray(trajectories)
    if scene is None:
        return [Scene.from_rows(rows)]
    labels = np.asarray(scene)
    if labels.shape != (len(rows),):
        raise ValueError(f"scene column: need one label per row ({len(rows)}), got shape "
                         f"{labels.shape}")
    return [Scene.from_rows(rows[labels == u], name=str(u)) for u in np.unique(labels)]


def is_scene_list(trajectories) -> bool:
    """True for a non-empty list / tuple of Scenes, 2-D arrays and / or paths (one scene each)."""
    return isinstance(trajectories, (list, tuple)) and len(trajectories) > 0 and all(
        isinstance(t, (Scene, str, os.PathLike)) or (isinstance(t, np.ndarray) and t.ndim == 2)
        for t in trajectories)


def is_many(trajectories) -> bool:
    """True when `trajectories` names several scenes: a scene list or a folder path."""
    return is_scene_list(trajectories) or (
        isinstance(trajectories, (str, os.PathLike)) and Path(trajectories).is_dir())


def load_scene_file(path: str | Path) -> Scene:
    """One scene from a text file of `frame agent x y` rows (whitespace or tabs; `#` starts a
    comment), named by the file stem. Raises FileNotFoundError, or ValueError naming the file,
    line and column for a line without 4 numbers and the errors of `Scene.from_rows`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such scene file")
    try:
        text = path.read_text()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: not a 'frame agent x y' text file (not UTF-8 text)") from None
    rows, lines = [], []
    for n, line in enumerate(text.splitlines(), start=1):
        fields = line.split("#", 1)[0].split()
        if not fields:
            continue
        if len(fields) != 4:
            raise ValueError(f"{path}: line {n}: {len(fields)} fields, need 4 (frame agent x y)")
        rows.append([_float(v) if _is_number(v) else _not_a_number(path, n, j, v)
                     for j, v in enumerate(fields)])
        lines.append(n)
    return _scene(np.array(rows, np.float64).reshape(-1, 4), name=path.stem, where=str(path),
                  lines=lines)


def _is_number(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _not_a_number(path: Path, line: int, j: int, text: str):
    raise ValueError(f"{path}: line {line}, column {COLUMNS[j]}: {text!r} is not a number")


def load_scene_folder(folder: str | Path, *, pattern: str = "*.txt") -> list[Scene]:
    """Every file under `folder` matching the glob `pattern` (e.g. "*/test/*.txt"), one scene
    each, sorted by path and named by file stem.

    Raises FileNotFoundError when the folder is missing, ValueError when nothing matches or two
    files share a stem, and the errors of `load_scene_file`.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: no such scene folder")
    paths = sorted(p for p in folder.glob(pattern) if p.is_file())
    if not paths:
        raise ValueError(f"{folder}: no file matches {pattern!r}")
    scenes = [load_scene_file(p) for p in paths]
    names = [s.name for s in scenes]
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise ValueError(f"{folder}: several files named {twice} (scene names must be unique)")
    return scenes


def last_frames(xy: np.ndarray, valid: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """The last n frames of xy (F, M, 2) / valid (F, M), padded with invalid frames at the
    front when F < n."""
    xy, valid = xy[-n:], valid[-n:]
    pad = n - xy.shape[0]
    if pad > 0:
        xy = np.concatenate([np.zeros((pad,) + xy.shape[1:]), xy])
        valid = np.concatenate([np.zeros((pad, valid.shape[1]), bool), valid])
    return xy, valid
