"""Scenes: the trajectories of one recording (agents of different scenes are never neighbours),
built from rows (frame, agent_id, x, y) or read from text files in the common ETH/UCY format
(`frame agent x y`, whitespace or tab separated, one scene per file)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

__all__ = ["Scene", "as_scenes", "is_scene_list", "load_scene_file", "load_scene_folder", "last_frames"]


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

    @classmethod
    def from_rows(cls, rows, *, name: str = "") -> "Scene":
        """Rows (R, 4) of (frame, agent_id, x, y). The frame step is the smallest difference
        between frames. Raises ValueError on a bad shape, off-grid frames or an agent that
        appears twice in one frame."""
        rows = np.asarray(rows)
        where = f"trajectories{f' {name!r}' if name else ''}"
        if rows.ndim != 2 or rows.shape[1] != 4 or rows.shape[0] == 0:
            raise ValueError(f"{where} must be a non-empty (R, 4) array of frame, agent_id, x, "
                             f"y; got shape {rows.shape}")
        frame = rows[:, 0].astype(np.float64)
        uniq = np.unique(frame)
        step = float(np.min(np.diff(uniq))) if len(uniq) > 1 else 1.0
        pos = (frame - uniq[0]) / step
        fi = np.rint(pos).astype(np.int64)
        if np.any(np.abs(pos - fi) > 1e-6):
            raise ValueError(f"{where}: frames are not on a regular grid of step {step:g}")
        ids, ai = np.unique(_ids(rows[:, 1]), return_inverse=True)
        n_frames = int(fi.max()) + 1
        if len(np.unique(fi * len(ids) + ai)) != len(rows):
            raise ValueError(f"{where}: an agent appears twice in one frame")
        xy = np.zeros((n_frames, len(ids), 2), np.float64)
        valid = np.zeros((n_frames, len(ids)), bool)
        xy[fi, ai] = rows[:, 2:4].astype(np.float64)
        valid[fi, ai] = True
        return cls(uniq[0] + step * np.arange(n_frames), ids, xy, valid, name)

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


def _ids(column: np.ndarray) -> np.ndarray:
    """Agent ids as ints when the column is numeric and integral, else as str."""
    try:
        f = column.astype(np.float64)
    except (TypeError, ValueError):
        return column.astype(str)
    return f.astype(np.int64) if np.all(f == np.rint(f)) else column.astype(str)


def as_scenes(trajectories, *, scene=None) -> list[Scene]:
    """Scenes from what `fit` / `predict` accept: a Scene, one (R, 4) rows array (one scene), a
    list of Scenes and / or rows arrays (one scene each), or rows with a scene column `scene`
    (R,) of labels (one scene per label, in sorted label order).

    Raises ValueError for an empty list, a scene column of the wrong length, or bad rows.
    """
    if isinstance(trajectories, Scene):
        return [trajectories]
    if isinstance(trajectories, (list, tuple)) and not trajectories:
        raise ValueError("trajectories: an empty list of scenes")
    if is_scene_list(trajectories):
        return [t if isinstance(t, Scene) else Scene.from_rows(t, name=f"scene{i}")
                for i, t in enumerate(trajectories)]
    rows = np.asarray(trajectories)
    if scene is None:
        return [Scene.from_rows(rows)]
    labels = np.asarray(scene)
    if labels.shape != (len(rows),):
        raise ValueError(f"scene column: need one label per row ({len(rows)}), got shape "
                         f"{labels.shape}")
    return [Scene.from_rows(rows[labels == u], name=str(u)) for u in np.unique(labels)]


def is_scene_list(trajectories) -> bool:
    """True for a non-empty list / tuple of Scenes and / or 2-D arrays (one scene each)."""
    return isinstance(trajectories, (list, tuple)) and len(trajectories) > 0 and all(
        isinstance(t, Scene) or (isinstance(t, np.ndarray) and t.ndim == 2) for t in trajectories)


def load_scene_file(path: str | Path) -> Scene:
    """One scene from a text file of `frame agent x y` rows (whitespace or tabs; `#` starts a
    comment), named by the file stem. Raises FileNotFoundError, or ValueError naming the file
    for non-numeric or non-4-column content and the errors of `Scene.from_rows`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such scene file")
    try:
        rows = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except ValueError as e:
        raise ValueError(f"{path}: not a 'frame agent x y' text file ({e})") from None
    try:
        return Scene.from_rows(rows, name=path.stem)
    except ValueError as e:
        raise ValueError(f"{path}: {e}") from None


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
