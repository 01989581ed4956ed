"""Frame transforms and box geometry: the one place where the harness rotates vectors between the
world frame and actor frames, and turns centroid + heading + size into box outlines.

Frames (docs/architecture.md): world = SUMO network coordinates in metres, x east, y north;
an actor frame has its origin at the actor's centroid, x forward along its heading (radians CCW
from +x), y to its left. Every function is vectorised and keeps float64.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "BOX_CORNERS",
    "BOX_STRIP",
    "rotate_to_actor",
    "rotate_to_world",
    "to_actor_frame",
    "to_world_frame",
    "box_points",
    "box_corners",
    "project_to_segments",
]

# Unit templates in the actor frame, scaled by (length/2, width/2): (P, 2) (forward, left).
BOX_CORNERS = np.array([[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]])  # (4, 2) rectangle
# centre -> nose -> outline, so a drawn box shows its heading: (7, 2)
BOX_STRIP = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [-1.0, 1.0], [-1.0, -1.0],
                      [1.0, -1.0], [1.0, 0.0]])


def _per_actor(heading_rad, ndim: int) -> np.ndarray:
    """(K,) headings reshaped to (K, 1, ..., 1) to broadcast against (K, ..., 2)[..., 0]."""
    return np.asarray(heading_rad, dtype=np.float64).reshape((-1,) + (1,) * (ndim - 2))


def rotate_to_actor(vec_world: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """Rotate world-frame vectors (velocities, accelerations, offsets) into actor frames.

    vec_world: (K, ..., 2); heading_rad: (K,) actor heading (rad CCW from +x).
    Returns (K, ..., 2) float64: component along the heading (x) and to its left (y).
    """
    v = np.asarray(vec_world, dtype=np.float64)
    h = _per_actor(heading_rad, v.ndim)
    c, s = np.cos(h), np.sin(h)
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x + s * y, -s * x + c * y], axis=-1)


def rotate_to_world(vec_actor: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """Inverse of `rotate_to_actor`: (K, ..., 2) actor-frame vectors -> (K, ..., 2) world."""
    v = np.asarray(vec_actor, dtype=np.float64)
    h = _per_actor(heading_rad, v.ndim)
    c, s = np.cos(h), np.sin(h)
    x, y = v[..., 0], v[..., 1]
    return np.stack([c * x - s * y, s * x + c * y], axis=-1)


def _check_k(name: str, xy: np.ndarray, origin_xy, heading_rad) -> None:
    if xy.shape[0] != len(origin_xy) or len(origin_xy) != len(heading_rad):
        raise ValueError(f"{name}: {xy.shape[0]} point sets, {len(origin_xy)} origins, "
                         f"{len(heading_rad)} headings")


def _expand(origin_xy, ndim: int) -> np.ndarray:
    o = np.asarray(origin_xy, dtype=np.float64)
    return o.reshape((o.shape[0],) + (1,) * (ndim - 2) + (2,))


def to_actor_frame(xy_world: np.ndarray, origin_xy: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """World-frame points -> actor frames (vectorised over K actors).

    xy_world: (K, ..., 2) metres; origin_xy: (K, 2) actor centroid; heading_rad: (K,).
    Returns (K, ..., 2) float64 metres, x forward, y left. Raises ValueError on a K mismatch.
    """
    xy = np.asarray(xy_world, dtype=np.float64)
    _check_k("to_actor_frame", xy, origin_xy, heading_rad)
    return rotate_to_actor(xy - _expand(origin_xy, xy.ndim), heading_rad)


def to_world_frame(xy_actor: np.ndarray, origin_xy: np.ndarray, heading_rad: np.ndarray) -> np.ndarray:
    """Inverse of `to_actor_frame`: (K, ..., 2) actor-frame metres -> (K, ..., 2) float64 world.
    Raises ValueError on a K mismatch."""
    xy = np.asarray(xy_actor, dtype=np.float64)
    _check_k("to_world_frame", xy, origin_xy, heading_rad)
    return rotate_to_world(xy, heading_rad) + _expand(origin_xy, xy.ndim)


def box_points(xy_m, heading_rad, length_m, width_m, template: np.ndarray) -> np.ndarray:
    """World points of boxes from a unit `template` (P, 2) in the actor frame.

    xy_m: (..., 2) centroids; heading_rad: (...); length_m, width_m: broadcastable to the
    trailing dimensions of heading_rad (e.g. (N,) against (T, N)). Returns (..., P, 2) float64.
    """
    xy = np.asarray(xy_m, dtype=np.float64)
    half = np.stack([np.asarray(length_m, np.float64), np.asarray(width_m, np.float64)], -1) / 2.0
    local = template * half[..., None, :]  # (..., P, 2) actor frame
    head = np.asarray(heading_rad, dtype=np.float64)
    c, s = np.cos(head)[..., None], np.sin(head)[..., None]  # (..., 1)
    rotated = np.stack([c * local[..., 0] - s * local[..., 1],
                        s * local[..., 0] + c * local[..., 1]], axis=-1)
    return xy[..., None, :] + rotated


def box_corners(xy_m, heading_rad, length_m, width_m) -> np.ndarray:
    """(..., 4, 2) world corners of each bounding box (front-left, front-right, rear-right,
    rear-left); shapes as in `box_points`."""
    return box_points(xy_m, heading_rad, length_m, width_m, BOX_CORNERS)


def project_to_segments(a: np.ndarray, b: np.ndarray, xy_m: np.ndarray, *,
                        extend_last: bool = False):
    """Nearest points of points xy_m (N, 2) on the segments a[g] -> b[g] (G, 2), metres.

    Returns (g (N,) index of the nearest segment, along_m (N,) distance from a[g] to the foot
    point, dist_m (N,) distance to it, left (N,) cross product of the segment direction and the
    point: > 0 left of the segment). The foot point is clamped to its segment; with extend_last
    the last segment continues past b[-1] (along_m may exceed its length there).
    Segments shorter than 1e-9 m count as 1e-9 m long.
    """
    d = b - a
    seg_len = np.maximum(np.linalg.norm(d, axis=1), 1e-9)  # (G,)
    u = d / seg_len[:, None]
    rel = xy_m[:, None, :] - a[None]  # (N, G, 2)
    raw = np.einsum("ngk,gk->ng", rel, u)
    along = np.clip(raw, 0.0, seg_len[None])
    if extend_last:
        along[:, -1] = np.maximum(raw[:, -1], 0.0)
    foot = a[None] + along[..., None] * u[None]
    dist = np.linalg.norm(xy_m[:, None, :] - foot, axis=-1)  # (N, G)
    g = np.argmin(dist, axis=1)
    n = np.arange(len(xy_m))
    left = u[g, 0] * rel[n, g, 1] - u[g, 1] * rel[n, g, 0]
    return g, along[n, g], dist[n, g], left
