"""World <-> raster pixel transforms and the fixed-point pixel arithmetic of the drawing.

`raster_from_world` matrices are homogeneous (3, 3) float64 maps from world metres (x east,
y north) to pixel (col, row), row measured from the top of the image, with integer values at
pixel centres (OpenCV's drawing convention). Drawing uses cv2's sub-pixel `shift`: a fixed-point
pixel is round(pixel * 2**SHIFT).
"""

from __future__ import annotations

import math

import numpy as np

from predictor.raster.config import RasterConfig

__all__ = ["raster_from_world", "world_to_raster", "SHIFT", "FIXED_ONE", "apply_fixed"]

SHIFT = 4  # cv2 sub-pixel bits: fixed-point pixel = round(pixel * 16)
FIXED_ONE = float(1 << SHIFT)  # one pixel in fixed-point units


def raster_from_world(xy_m: np.ndarray, heading_rad: np.ndarray,
                      config: RasterConfig) -> np.ndarray:
    """(N, 3, 3) float64 homogeneous world-metres -> pixel (col, row from top) transforms for
    targets at `xy_m` (N, 2) with `heading_rad` (N,); heading maps to "up" when config.rotate,
    else north is up."""
    xy = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
    ref = np.asarray(heading_rad, dtype=np.float64).reshape(-1)
    if not config.rotate:
        ref = np.full(len(xy), math.pi / 2)
    s, c = np.sin(ref) / config.resolution_m, np.cos(ref) / config.resolution_m
    col0 = float(config.target_px[0])
    row0 = float(config.size_px - 1 - config.target_px[1])
    m = np.zeros((len(xy), 3, 3))
    m[:, 0, 0], m[:, 0, 1] = s, -c
    m[:, 1, 0], m[:, 1, 1] = -c, -s
    m[:, 0, 2] = col0 - (s * xy[:, 0] - c * xy[:, 1])
    m[:, 1, 2] = row0 + (c * xy[:, 0] + s * xy[:, 1])
    m[:, 2, 2] = 1.0
    return m


def world_to_raster(points: np.ndarray, raster_from_world: np.ndarray) -> np.ndarray:
    """Map world points (metres) to pixel (col, row from top), float64.

    points (..., 2) with one (3, 3) matrix, or (N, ..., 2) with (N, 3, 3) matrices (one per
    raster). Raises ValueError on mismatched shapes."""
    p = np.asarray(points, dtype=np.float64)
    m = np.asarray(raster_from_world, dtype=np.float64)
    if p.shape[-1] != 2 or m.shape[-2:] != (3, 3) or m.ndim not in (2, 3):
        raise ValueError(f"world_to_raster: points {p.shape} / matrices {m.shape} invalid")
    if m.ndim == 2:
        return p @ m[:2, :2].T + m[:2, 2]
    if p.ndim < 2 or p.shape[0] != m.shape[0]:
        raise ValueError(f"world_to_raster: {m.shape[0]} matrices but points {p.shape}")
    flat = p.reshape(p.shape[0], -1, 2)
    out = np.einsum("nij,nkj->nki", m[:, :2, :2], flat) + m[:, None, :2, 2]
    return out.reshape(p.shape)



def apply_fixed(points_m: np.ndarray, fixed_from_world: np.ndarray) -> np.ndarray:
    """World points (..., 2) -> int32 fixed-point pixels via a (2, 3) fixed-point affine."""
    return np.rint(points_m @ fixed_from_world[:, :2].T + fixed_from_world[:, 2]).astype(np.int32)
