"""sim.geometry: frame transforms and box outlines (the one implementation every module uses)."""

import numpy as np
import pytest

from sim.geometry import (
    BOX_STRIP,
    box_corners,
    box_points,
    project_to_segments,
    to_actor_frame,
    to_world_frame,
)


def test_frames_round_trip_and_orientation():
    rng = np.random.default_rng(0)
    xy = rng.normal(size=(5, 60, 2)) * 10
    origin, heading = rng.normal(size=(5, 2)), rng.uniform(-np.pi, np.pi, 5)
    local = to_actor_frame(xy, origin, heading)
    np.testing.assert_allclose(to_world_frame(local, origin, heading), xy, atol=1e-9)
    # A point 1 m ahead along the heading is (1, 0); 1 m to the left is (0, 1).
    ahead = origin + np.stack([np.cos(heading), np.sin(heading)], 1)
    left = origin + np.stack([-np.sin(heading), np.cos(heading)], 1)
    np.testing.assert_allclose(to_actor_frame(ahead, origin, heading), [[1, 0]] * 5, atol=1e-12)
    np.testing.assert_allclose(to_actor_frame(left, origin, heading), [[0, 1]] * 5, atol=1e-12)
    with pytest.raises(ValueError, match="origins"):
        to_actor_frame(xy, origin[:3], heading)


def test_box_corners_of_a_car_heading_north():
    # 4 m x 2 m box at (10, 5) heading north (+y): front-left corner is at (9, 7).
    c = box_corners(np.array([[10.0, 5.0]]), np.array([np.pi / 2]), np.array([4.0]), np.array([2.0]))
    np.testing.assert_allclose(c[0], [[9, 7], [11, 7], [11, 3], [9, 3]], atol=1e-12)


def test_box_corners_broadcast_over_time_and_back_to_actor_frame():
    rng = np.random.default_rng(1)
    xy, head = rng.normal(size=(3, 4, 2)), rng.uniform(-np.pi, np.pi, (3, 4))  # (T, N)
    length, width = rng.uniform(1, 5, 4), rng.uniform(0.5, 2, 4)  # (N,)
    c = box_corners(xy, head, length, width)  # (T, N, 4, 2)
    assert c.shape == (3, 4, 4, 2)
    local = to_actor_frame(c[1], xy[1], head[1])  # (N, 4, 2)
    np.testing.assert_allclose(np.abs(local[..., 0]), np.broadcast_to(length[:, None] / 2, (4, 4)))
    np.testing.assert_allclose(np.abs(local[..., 1]), np.broadcast_to(width[:, None] / 2, (4, 4)))


def test_box_strip_starts_at_centroid_then_nose():
    p = box_points(np.array([[1.0, 2.0]]), np.array([0.0]), np.array([2.0]), np.array([1.0]), BOX_STRIP)
    np.testing.assert_allclose(p[0, 0], [1, 2])
    np.testing.assert_allclose(p[0, 1], [2, 2])


def test_project_to_segments_against_dense_sampling():
    """The foot point is the nearest of densely sampled points of the polyline; the sign of
    `left` says which side; extend_last continues the last segment past its end."""
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 5.0], [4.0, 9.0]])
    a, b = line[:-1], line[1:]
    rng = np.random.default_rng(4)
    pts = rng.uniform(-3, 13, size=(200, 2))
    g, along, dist, left = project_to_segments(a, b, pts)
    u = np.linspace(0, 1, 4001)[:, None, None]
    dense = (a[None] + u * (b - a)[None]).reshape(-1, 2)  # (4001 * 3, 2)
    brute = np.linalg.norm(pts[:, None] - dense[None], axis=-1).min(axis=1)
    np.testing.assert_allclose(dist, brute, atol=5e-3)
    foot = a[g] + along[:, None] * (b[g] - a[g]) / np.linalg.norm(b[g] - a[g], axis=1)[:, None]
    np.testing.assert_allclose(np.linalg.norm(pts - foot, axis=1), dist, atol=1e-12)
    d = b[g] - a[g]
    cross = d[:, 0] * (pts - a[g])[:, 1] - d[:, 1] * (pts - a[g])[:, 0]
    assert np.all(np.sign(left) == np.sign(cross))
    beyond = (b[-1] + 0.5 * (b[-1] - a[-1]))[None]  # past the end of the last segment, on its line
    _, along_c, dist_c, _ = project_to_segments(a, b, beyond)
    g_e, along_e, dist_e, _ = project_to_segments(a, b, beyond, extend_last=True)
    assert g_e[0] == 2 and dist_e[0] < 1e-9 and along_e[0] > np.hypot(6, 4)
    assert dist_c[0] > 2.0
