"""Per-tick state shared by every target of one render call: the actors' history boxes, which
of them may overlap (filled one by one), the history brightness ramp and the signal state of
each crosswalk and lane stop line."""

from __future__ import annotations

import dataclasses

import numpy as np

from predictor.raster.config import RasterConfig
from predictor.raster.palette import signal_class
from predictor.raster.static_map import StaticMap
from sim.geometry import box_corners
from sim.types import SignalStates, Tracks

__all__ = ["TickScene"]


@dataclasses.dataclass(frozen=True)
class TickScene:
    """Th history ticks (oldest first) x N actors: box corners_m (Th, N, 4, 2), valid (Th, N),
    crowded (Th, N) (box may overlap another box of that tick: filled one by one),
    brightness (Th,) in [0, 1], radius_m (N,) half box diagonal; signals resolved for the
    crosswalks (cw_inactive (P,) bool) and lane stop lines (stop_class (L,) int8)."""

    xy_m: np.ndarray
    corners_m: np.ndarray
    valid: np.ndarray
    crowded: np.ndarray
    brightness: np.ndarray
    radius_m: np.ndarray
    cw_inactive: np.ndarray
    stop_class: np.ndarray

    @classmethod
    def build(cls, tracks: Tracks, signals: SignalStates, config: RasterConfig,
              static: StaticMap) -> "TickScene":
        th = min(tracks.num_ticks, config.history_ticks + 1)
        xy, valid = tracks.xy_m[-th:], tracks.valid[-th:]
        head = tracks.heading_rad[-th:]
        length, width = tracks.length_m, tracks.width_m
        if config.min_box_px > 0:  # drawn at least min_box_px x min_box_px
            least = config.min_box_px * config.resolution_m
            length, width = np.maximum(length, least), np.maximum(width, least)
        half = np.stack([length, width], axis=-1) / 2.0  # (N, 2)
        corners = box_corners(xy, head, length, width)  # (Th, N, 4, 2)
        radius = np.hypot(half[:, 0], half[:, 1])
        crowded = _crowded(xy, valid, radius)
        b = config.history_min_brightness
        bright = b + (1.0 - b) * np.arange(th) / (th - 1) if th > 1 else np.ones(1)
        _, _, cw_tls, cw_link = static.crosswalks
        cw_state = _signal_states(signals, cw_tls, cw_link)
        st_state = _signal_states(signals, static.stop_tls, static.stop_link)
        return cls(xy, corners, valid, crowded, bright, radius,
                   signal_class(cw_state) == 0, signal_class(st_state))

    def near(self, view_corners_m: np.ndarray) -> np.ndarray:
        """(K, Th, N) bool: valid boxes that may touch each of K views given by their world
        corners (K, 4, 2)."""
        centre = view_corners_m.mean(axis=1)  # (K, 2)
        reach = np.sqrt(((view_corners_m - centre[:, None]) ** 2).sum(-1)).max(axis=1)
        d2 = ((self.xy_m[None] - centre[:, None, None]) ** 2).sum(-1)  # (K, Th, N)
        lim = reach[:, None, None] + self.radius_m[None, None]
        return (d2 < lim * lim) & self.valid[None]


def _crowded(xy: np.ndarray, valid: np.ndarray, radius: np.ndarray) -> np.ndarray:
    """(Th, N) bool: the box may overlap another valid box of the same tick. Pairs are culled
    exactly: two boxes can meet at some tick only if their current distance is below the sum of
    their radii plus how far each strayed from its current position over the window."""
    th, n = valid.shape
    crowded = np.zeros((th, n), dtype=bool)
    if n < 2:
        return crowded
    stray = np.where(valid, np.linalg.norm(xy - xy[-1:], axis=-1), 0.0).max(axis=0)  # (N,)
    reach = radius[:, None] + radius[None] + stray[:, None] + stray[None]
    d2 = ((xy[-1, :, None] - xy[-1, None]) ** 2).sum(-1)
    i, j = np.nonzero(np.triu(d2 < reach * reach, 1))
    if len(i) == 0:
        return crowded
    d = np.linalg.norm(xy[:, i] - xy[:, j], axis=-1)  # (Th, P)
    hit = (d < (radius[i] + radius[j])[None]) & valid[:, i] & valid[:, j]
    for k in range(th):
        crowded[k, i[hit[k]]] = True
        crowded[k, j[hit[k]]] = True
    return crowded


def _signal_states(signals: SignalStates, tls_ids: np.ndarray, links: np.ndarray) -> np.ndarray:
    """State char for each (tls_id, link) pair, 'O' (off / unknown) where the signals lack it."""
    if len(tls_ids) == 0:
        return np.zeros(0, dtype="<U1")
    if len(signals.tls_id) == 0:
        return np.full(len(tls_ids), "O", dtype="<U1")
    keys = np.char.add(np.char.add(signals.tls_id.astype(str), "|"),
                       signals.link_index.astype(str))
    want = np.char.add(np.char.add(np.asarray(tls_ids).astype(str), "|"),
                       np.asarray(links).astype(str))
    order = np.argsort(keys)
    pos = np.clip(np.searchsorted(keys[order], want), 0, len(keys) - 1)
    found = keys[order][pos] == want
    return np.where(found, signals.state.astype("<U1")[order][pos], "O")
