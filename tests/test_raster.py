"""Tests of predictor.raster: geometry, lane hue, signals, golden images, degenerate input.

Fixtures are built in code: a signalised four-way junction at the origin (one lane each way,
sidewalks, corner walking areas, four signalised crosswalks, a bike lane) and a few actors.
Regenerate the golden images with UPDATE_GOLDEN=1 pytest tests/test_raster.py.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import os
import pathlib
import subprocess
import sys

import cv2
import numpy as np
import pytest

from predictor import raster as R
from sim.hdmap import HDMap, Centerlines, PolygonLayer, StopLines
from sim.types import ActorType, SignalStates, Tracks

ROOT = pathlib.Path(__file__).resolve().parents[1]
EXPECT = ROOT / "tests" / "expect"
TLS = "J"


def _rect(x0, y0, x1, y1):
    return [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]


def junction_map() -> HDMap:
    """Four-way junction [-6, 6]^2, arms to +-60 m, lanes 3.5 m, sidewalks 2.5 m."""
    road = [_rect(-60, -3.5, -6, 3.5), _rect(6, -3.5, 60, 3.5),
            _rect(-3.5, -60, 3.5, -6), _rect(-3.5, 6, 3.5, 60)]
    side = [_rect(-60, -6, -6, -3.5), _rect(-60, 3.5, -6, 6), _rect(6, -6, 60, -3.5),
            _rect(6, 3.5, 60, 6), _rect(-6, -60, -3.5, -6), _rect(3.5, -60, 6, -6),
            _rect(-6, 6, -3.5, 60), _rect(3.5, 6, 6, 60)]
    walk = [_rect(sx * 3.5, sy * 3.5, sx * 6, sy * 6) for sx in (-1, 1) for sy in (-1, 1)]
    cross = [_rect(-10, -3.5, -7, 3.5), _rect(7, -3.5, 10, 3.5),
             _rect(-3.5, -10, 3.5, -7), _rect(-3.5, 7, 3.5, 10)]
    arc = [(-6 + 4.25 * math.sin(a), -6 + 4.25 * math.cos(a)) for a in np.linspace(0, 1.5, 8)]
    lines = [[(-60, -1.75), (-6, -1.75)], [(-6, -1.75), (6, -1.75)], [(6, -1.75), (60, -1.75)],
             [(60, 1.75), (-60, 1.75)], [(1.75, -60), (1.75, 60)], [(-1.75, 60), (-1.75, -60)],
             [(-6, -1.75), *arc[1:]]]
    stops = StopLines.from_list(
        [[(-6, -3.5), (-6, 0)], [(6, 0), (6, 3.5)], [(0, -6), (3.5, -6)], [(-3.5, 6), (0, 6)],
         [(-7, -3.5), (-7, 3.5)], [(7, -3.5), (7, 3.5)], [(-3.5, -7), (3.5, -7)],
         [(-3.5, 7), (3.5, 7)]],
        [TLS] * 8, range(8), ["lane"] * 4 + ["crosswalk"] * 4,
        ["e_0", "w_0", "n_0", "s_0", "c_w", "c_e", "c_s", "c_n"])
    polygons = {
        "road": PolygonLayer.from_list([f"r{i}" for i in range(4)], road),
        "junction": PolygonLayer.from_list(["J"], [_rect(-6, -6, 6, 6)]),
        "walkingarea": PolygonLayer.from_list([f"w{i}" for i in range(4)], walk),
        "sidewalk": PolygonLayer.from_list([f"s{i}" for i in range(8)], side),
        "crosswalk": PolygonLayer.from_list(["c_w", "c_e", "c_s", "c_n"], cross,
                                            [TLS] * 4, [4, 5, 6, 7]),
        "bike_lane": PolygonLayer.from_list(["b0"], [_rect(-60, -3.5, -10, -2.3)]),
    }
    centre = Centerlines.from_list([f"l{i}" for i in range(len(lines))], lines)
    return HDMap(polygons, centre, stops, name="junction")


def empty_map() -> HDMap:
    return HDMap({}, Centerlines.from_list([], []), StopLines.empty(), name="empty")


SIZES = {ActorType.PEDESTRIAN: (0.5, 0.5), ActorType.BICYCLE: (1.8, 0.6),
         ActorType.VEHICLE: (4.5, 1.8)}


def make_tracks(actors, ticks: int = 11) -> Tracks:
    """actors: list of (id, ActorType, xy_now (2,), heading_rad, speed_mps); constant velocity
    back in time, 0.1 s apart, all valid."""
    n = len(actors)
    t = np.arange(ticks) * 0.1
    xy = np.zeros((ticks, n, 2))
    head = np.zeros((ticks, n))
    vel = np.zeros((ticks, n, 2))
    for j, (_, _, p, h, v) in enumerate(actors):
        d = np.array([math.cos(h), math.sin(h)]) * v
        xy[:, j] = np.asarray(p, float) + (t - t[-1])[:, None] * d
        head[:, j], vel[:, j] = h, d
    kinds = np.array([a[1] for a in actors], np.int8)
    size = np.array([SIZES[ActorType(k)] for k in kinds]).reshape(n, 2)
    return Tracks(np.array([a[0] for a in actors], dtype=object), kinds, size[:, 0], size[:, 1],
                  t, np.ones((ticks, n), bool), xy, vel, np.zeros_like(vel), head,
                  np.zeros_like(head))


def scene_actors():
    return [("p0", ActorType.PEDESTRIAN, (-14.0, -4.75), 0.0, 1.3),
            ("p1", ActorType.PEDESTRIAN, (-8.5, -1.0), math.pi / 2, 1.2),
            ("b0", ActorType.BICYCLE, (-20.0, -2.9), 0.0, 4.0),
            ("v0", ActorType.VEHICLE, (-25.0, -1.75), 0.0, 8.0),
            ("v1", ActorType.VEHICLE, (2.0, 30.0), -math.pi / 2, 6.0),
            ("far", ActorType.PEDESTRIAN, (500.0, 500.0), 0.0, 1.0)]


def signals(lane="GrGr", walk="rGrG") -> SignalStates:
    state = np.array(list(lane + walk), dtype="<U1")
    return SignalStates(np.array([TLS] * 8, dtype=object), np.arange(8, dtype=np.int32), state)


def _pixels(img_chw, rgb) -> np.ndarray:
    """(K, 2) (row, col) of pixels equal to rgb."""
    return np.argwhere((img_chw.transpose(1, 2, 0) == np.array(rgb, np.uint8)).all(-1))


# ------------------------------------------------------------------------------- geometry ----

def test_target_sits_at_150_50_and_matrix_maps_it_there():
    tr = make_tracks([("t", ActorType.VEHICLE, (10.0, 20.0), 0.3, 0.0)])
    b = R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"])
    assert b.images.shape == (1, 3, 300, 300) and b.images.dtype == np.uint8
    np.testing.assert_allclose(R.world_to_raster(np.array([10.0, 20.0]), b.raster_from_world[0]),
                               [150.0, 249.0], atol=1e-9)
    red = _pixels(b.images[0], R.TARGET_RGB)
    np.testing.assert_allclose(red.mean(0), [249.0, 150.0], atol=0.6)
    # a 4.5 m x 1.8 m box heading up: ~22 px tall, ~9 px wide
    assert 20 <= np.ptp(red[:, 0]) + 1 <= 24 and 8 <= np.ptp(red[:, 1]) + 1 <= 10


def test_box_at_known_world_offset_lands_on_expected_pixels():
    h = 0.3
    fwd, left = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
    other = np.array([10.0, 20.0]) + 5.0 * fwd + 2.0 * left
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (10.0, 20.0), h, 0.0),
                      ("o", ActorType.VEHICLE, tuple(other), h, 0.0)])
    b = R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"])
    white = _pixels(b.images[0], R.OTHER_RGB)
    np.testing.assert_allclose(white.mean(0), [249 - 25, 150 - 10], atol=0.6)
    np.testing.assert_allclose(R.world_to_raster(other, b.raster_from_world[0]), [140, 224],
                               atol=1e-9)


def test_actor_moving_along_heading_moves_up():
    h = -2.0
    d = np.array([math.cos(h), math.sin(h)])
    rows = []
    for ahead_m in (3.0, 5.0):
        tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), h, 0.0),
                          ("o", ActorType.PEDESTRIAN, tuple(ahead_m * d), h, 0.0)])
        rows.append(_pixels(R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"]).images[0],
                            R.OTHER_RGB)[:, 0].mean())
    assert rows[1] == pytest.approx(rows[0] - 10.0, abs=0.6)


def test_no_rotation_puts_north_up_and_target_in_centre():
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (3.0, 4.0), 2.5, 0.0),
                      ("o", ActorType.PEDESTRIAN, (3.0, 9.0), 0.0, 0.0)])
    b = R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"], R.NO_ROTATION)
    np.testing.assert_allclose(_pixels(b.images[0], R.TARGET_RGB).mean(0), [149, 150], atol=0.6)
    np.testing.assert_allclose(_pixels(b.images[0], R.OTHER_RGB).mean(0), [124, 150], atol=0.6)


def test_world_to_raster_batched_matches_single():
    m = R.raster_from_world(np.array([[1.0, 2.0], [-5.0, 3.0]]), np.array([0.1, -2.0]), R.PAPER)
    pts = np.random.default_rng(0).normal(size=(2, 7, 2)) * 10
    out = R.world_to_raster(pts, m)
    for i in range(2):
        np.testing.assert_allclose(out[i], R.world_to_raster(pts[i], m[i]))
    with pytest.raises(ValueError):
        R.world_to_raster(pts[:1], m)


def test_history_fades_towards_the_past():
    # o, 4 m ahead, runs north (to the raster's left) at 6 m/s: boxes 0.6 m apart never overlap
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), 0.0, 0.0),
                      ("o", ActorType.PEDESTRIAN, (4.0, 0.0), math.pi / 2, 6.0)])
    img = R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"]).images[0]
    row = 249 - 20
    levels = [int(img[0, row, 150 + 3 * k]) for k in range(11)]  # now, 0.1 s ago, ...
    want = [round(255 * (1.0 - 0.07 * k)) for k in range(11)]
    assert levels == want


# ------------------------------------------------------------------------------- lane hue ----

def _two_lane_map():
    lines = [[(-50, 3.0), (50, 3.0)], [(50, -3.0), (-50, -3.0)]]
    return HDMap({}, Centerlines.from_list(["fwd", "back"], lines), StopLines.empty())


def test_lane_hue_parallel_red_opposite_cyan():
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), 0.0, 0.0)])
    img = R.rasterize(_two_lane_map(), tr, SignalStates.empty(), ["t"]).images[0]
    # parallel lane 3 m to the left -> col 135, opposite 3 m right -> col 165; heading up
    assert tuple(img[:, 100, 135]) == (255, 0, 0)
    assert tuple(img[:, 100, 165]) == (0, 255, 255)
    # a target heading north sees the eastbound lane 3 m ahead pointing to the raster's right
    # (relative -90 deg = hue 270, violet)
    tr2 = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), math.pi / 2, 0.0)])
    img2 = R.rasterize(_two_lane_map(), tr2, SignalStates.empty(), ["t"]).images[0]
    assert tuple(img2[:, 249 - 15, 100]) == tuple(R.hue_rgb(270.0))  # 3 m ahead, violet
    assert tuple(R.hue_rgb(np.array([0.0, 90.0, 180.0, 270.0]))[1]) == (128, 255, 0)


def test_lane_hue_is_rotation_invariant_and_constant_without_heading():
    imgs = []
    for h in (0.0, 1.2):
        rot = np.array([[math.cos(h), -math.sin(h)], [math.sin(h), math.cos(h)]])
        lines = [np.array(line) @ rot.T for line in [[(-50, 3.0), (50, 3.0)],
                                                       [(50, -3.0), (-50, -3.0)]]]
        hd = HDMap({}, Centerlines.from_list(["a", "b"], lines), StopLines.empty())
        tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), h, 0.0)])
        imgs.append(R.rasterize(hd, tr, SignalStates.empty(), ["t"]).images[0])
    lane_px = lambda im: {tuple(v) for v in im.reshape(3, -1).T if tuple(v) != (0, 0, 0)}
    assert {(255, 0, 0), (0, 255, 255)} <= lane_px(imgs[1])
    assert lane_px(imgs[1]) <= lane_px(imgs[0]) | {(255, 0, 0), (0, 255, 255)}
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), 0.0, 0.0)])
    const = R.rasterize(_two_lane_map(), tr, SignalStates.empty(), ["t"], R.NO_LANE_HEADING)
    assert tuple(const.images[0][:, 100, 135]) == tuple(const.images[0][:, 100, 165]) \
        == R.LANE_CONST_RGB


# -------------------------------------------------------------------------- traffic lights ----

def _junction_target(config=R.PAPER, lane="GrGr", walk="rGrG"):
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, -20.0), math.pi / 2, 0.0)])
    return R.rasterize(junction_map(), tr, signals(lane, walk), ["t"], config)


def test_changing_one_link_changes_exactly_that_marker():
    a = _junction_target(lane="GrGr").images[0]
    b = _junction_target(lane="rrGr").images[0]  # link 0: eastbound stop line at (-6, -1.75)
    m = _junction_target().raster_from_world[0]
    col, row = R.world_to_raster(np.array([-6.0, -1.75]), m)
    diff = np.argwhere((a != b).any(axis=0))
    assert len(diff) > 0
    assert np.hypot(diff[:, 0] - row, diff[:, 1] - col).max() <= 1.0 / 0.2 + 1
    assert tuple(a[:, int(round(row)), int(round(col))]) == R.TL_RGB["green"]
    assert tuple(b[:, int(round(row)), int(round(col))]) == R.TL_RGB["red"]


def test_off_and_yellow_signal_characters():
    m = _junction_target().raster_from_world[0]
    col, row = np.round(R.world_to_raster(np.array([-6.0, -1.75]), m)).astype(int)
    for ch, want in (("y", R.TL_RGB["yellow"]), ("u", R.TL_RGB["yellow"]),
                     ("s", R.TL_RGB["red"])):
        assert tuple(_junction_target(lane=ch + "rGr").images[0][:, row, col]) == want
    off = _junction_target(lane="OrGr").images[0][:, row, col]
    assert tuple(off) not in R.TL_RGB.values()
    np.testing.assert_array_equal(R.signal_class(np.array(list("rsyYuogGO"))),
                                  [0, 0, 1, 1, 1, 1, 2, 2, -1])


def test_inactive_crosswalk_is_green():
    m = _junction_target().raster_from_world[0]
    col, row = np.round(R.world_to_raster(np.array([0.0, -8.5]), m)).astype(int)  # c_s, link 6
    red = _junction_target(walk="rGrG").images[0][:, row, col]
    green = _junction_target(walk="rGGG").images[0][:, row, col]
    assert tuple(red) == R.CROSSWALK_INACTIVE_RGB and tuple(green) == R.CROSSWALK_RGB
    off = _junction_target(config=R.NO_TRAFFIC_LIGHTS, walk="rGrG").images[0][:, row, col]
    assert tuple(off) == R.CROSSWALK_RGB


# ----------------------------------------------------------------------------- golden -------

def _golden_png(batch, config) -> np.ndarray:
    """RGB (n, k*n, 3) for RGB presets, grey (n, C*n) channel strip for learned colours."""
    img = batch.images[0]
    if config.learned_colors:
        return np.concatenate(list(img), axis=1)
    return cv2.cvtColor(np.ascontiguousarray(img.transpose(1, 2, 0)), cv2.COLOR_RGB2BGR)


@pytest.mark.parametrize("name", list(R.RASTER_PRESETS))
def test_golden_images(name):
    config = R.get_preset(name)
    tr = make_tracks(scene_actors())
    batch = R.Rasterizer(junction_map(), config).render(tr, signals(), ["p0"])
    got = _golden_png(batch, config)
    path = EXPECT / f"raster_{name.lower()}.png"
    if os.environ.get("UPDATE_GOLDEN") == "1":
        EXPECT.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(path), got)
    want = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    assert want is not None, f"missing {path}; run with UPDATE_GOLDEN=1"
    assert want.shape == got.shape
    differ = (np.abs(want.astype(int) - got.astype(int)) > 8)
    assert differ.reshape(differ.shape[0], differ.shape[1], -1).any(-1).mean() < 0.002


def test_fast_renderer_agrees_with_reference():
    spec = importlib.util.spec_from_file_location("bench_raster", ROOT / "benchmarks/raster.py")
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    tr = make_tracks(scene_actors())
    hd, ids = junction_map(), ["p0", "p1", "b0", "v1"]
    fast = R.rasterize(hd, tr, signals(), ids).images
    ref = bench.reference_render(hd, tr, signals(), ids, R.PAPER)
    assert fast.shape == ref.shape
    agree = (fast == ref).all(axis=1).mean()
    assert agree > 0.97, agree


# -------------------------------------------------------------------- degenerate input ------

def test_no_map_around_target_zero_others_and_edges():
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (900.0, 900.0), 0.0, 0.0)])
    img = R.rasterize(junction_map(), tr, signals(), ["t"]).images[0]
    assert img[1:].max() == 0 and set(np.unique(img[0]).tolist()) == {0, 255}  # only the target
    # an actor straddling the raster's left edge is clipped, not dropped
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), 0.0, 0.0),
                      ("o", ActorType.VEHICLE, (0.0, 30.0), 0.0, 0.0)])
    img = R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"]).images[0]
    white = _pixels(img, R.OTHER_RGB)
    assert white[:, 1].min() == 0 and len(white) > 0


def test_heading_plus_and_minus_pi_give_identical_rasters():
    imgs = []
    for h in (math.pi, -math.pi):
        tr = make_tracks([("t", ActorType.VEHICLE, (-20.0, 1.75), h, 5.0),
                          ("p", ActorType.PEDESTRIAN, (-25.0, 4.5), 0.0, 1.0)])
        imgs.append(R.rasterize(junction_map(), tr, signals(), ["t"]).images[0])
    np.testing.assert_array_equal(imgs[0], imgs[1])


def test_batch_equals_single_and_bad_targets_raise():
    tr = make_tracks(scene_actors())
    rz = R.Rasterizer(junction_map(), R.PAPER)
    both = rz.render(tr, signals(), ["p0", "b0"])
    both.validate()
    np.testing.assert_array_equal(both.images[1], rz.render(tr, signals(), ["b0"]).images[0])
    assert list(both.actor_ids) == ["p0", "b0"]
    assert rz.render(tr, signals(), []).images.shape == (0, 3, 300, 300)
    with pytest.raises(KeyError):
        rz.render(tr, signals(), ["nobody"])
    bad = dataclasses.replace(tr, valid=tr.valid.copy())
    bad.valid[-1, 0] = False
    with pytest.raises(ValueError, match="p0"):
        rz.render(bad, signals(), ["p0"])


def test_short_track_window_and_invalid_history():
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), 0.0, 1.0)], ticks=1)
    assert R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"]).images.any()
    tr = make_tracks([("t", ActorType.PEDESTRIAN, (0.0, 0.0), 0.0, 0.0),
                      ("o", ActorType.PEDESTRIAN, (5.0, 0.0), 0.0, 0.0)])
    tr.valid[:, 1] = False
    assert not _pixels(R.rasterize(empty_map(), tr, SignalStates.empty(), ["t"]).images[0],
                       R.OTHER_RGB).size


# --------------------------------------------------------------------- config & channels ----

def test_presets_registry_scaled_and_validation():
    assert R.get_preset("paper") is R.PAPER and set(R.RASTER_PRESETS) >= {
        "PAPER", "RES_0_1", "RES_0_3", "NO_ROTATION", "NO_LANE_HEADING", "NO_TRAFFIC_LIGHTS",
        "LEARNED_COLORS"}
    with pytest.raises(KeyError, match="PAPER"):
        R.get_preset("nope")
    small = R.scaled(R.PAPER, 128)
    assert small.field_of_view_m == pytest.approx(60.0) and small.target_px == (64, 21)
    assert R.NO_ROTATION.target_px == (150, 150) and R.RES_0_1.field_of_view_m == 30.0
    with pytest.raises(ValueError, match="target_px"):
        dataclasses.replace(R.PAPER, target_px=(300, 10))
    with pytest.raises(ValueError, match="resolution_m"):
        dataclasses.replace(R.PAPER, resolution_m=0.0)
    assert R.num_channels(R.PAPER) == 3
    assert R.num_channels(R.LEARNED_COLORS) == len(R.channel_names(R.LEARNED_COLORS)) == 16


def test_learned_colors_are_binary_layer_channels():
    tr = make_tracks(scene_actors())
    b = R.Rasterizer(junction_map(), R.LEARNED_COLORS).render(tr, signals(), ["p0"])
    names = R.channel_names(R.LEARNED_COLORS)
    img = b.images[0]
    for c, name in enumerate(names):
        vals = set(np.unique(img[c]).tolist())
        assert vals <= {0, 255} or name in ("actors", "target"), name
    t = names.index("target")
    assert img[t, 249, 150] == 255 and img[t].sum() > 0
    assert img[names.index("road")].any() and img[names.index("lane_fwd")].any()
    rgb = R.colorize(b.images, R.LEARNED_COLORS)
    assert rgb.shape == (1, 300, 300, 3) and tuple(rgb[0, 249, 150]) == R.TARGET_RGB
    small = dataclasses.replace(R.LEARNED_COLORS, lane_heading=False, traffic_lights=False)
    assert R.channel_names(small)[5:7] == ("bike_lane", "lane") and R.num_channels(small) == 9


# ------------------------------------------------------------------------------------ CLI ----

def test_cli_bad_input_is_one_line_error(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "predictor.raster", "--data", str(tmp_path),
                           "--shard", "missing", "--frame", "0", "--png",
                           str(tmp_path / "o.png")], capture_output=True, text=True, cwd=ROOT)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    help_ = subprocess.run([sys.executable, "-m", "predictor.raster", "--help"],
                           capture_output=True, text=True, cwd=ROOT)
    assert help_.returncode == 0 and "--sheet" in help_.stdout


def _write_toy_shard(tmp_path) -> pathlib.Path:
    """A shard on the junction map: two pedestrians walking for 80 frames, signals fixed."""
    pa = pytest.importorskip("pyarrow")
    from sim.dataset import TRACK_COLUMNS, write_shard

    rows = {k: [] for k in TRACK_COLUMNS}
    for actor, y0, h in (("ped_a", -4.75, 0.0), ("ped_b", 4.75, math.pi)):
        for f in range(80):
            x = -20.0 + 1.3 * 0.1 * f if h == 0.0 else 20.0 - 1.3 * 0.1 * f
            vx = 1.3 * math.cos(h)
            vals = dict(frame=f, t=f * 0.1, actor_id=actor, actor_type="pedestrian", length=0.5,
                        width=0.5, gt_x=x, gt_y=y0, gt_heading=h, gt_speed=1.3, det_valid=True,
                        det_x=x, det_y=y0, det_heading=h, trk_valid=True, trk_x=x, trk_y=y0,
                        trk_vx=vx, trk_vy=0.0, trk_ax=0.0, trk_ay=0.0, trk_heading=h,
                        trk_heading_rate=0.0)
            for k in TRACK_COLUMNS:
                rows[k].append(vals[k])
    sig = signals()
    n = 80 * len(sig.state)
    sig_table = pa.table({"frame": np.repeat(np.arange(80), len(sig.state)),
                          "tls_id": list(sig.tls_id) * 80,
                          "link_index": np.tile(sig.link_index, 80).astype(np.int32),
                          "state": list(sig.state) * 80})
    assert sig_table.num_rows == n
    write_shard(tmp_path, "toy_s000", junction_map(), pa.table(rows), sig_table,
                {"scenario": "toy", "seed": 0})
    return tmp_path


def test_cli_frame_and_sheet_on_a_shard(tmp_path, capsys):
    from predictor.raster.__main__ import main

    data = _write_toy_shard(tmp_path / "data")
    out = tmp_path / "f.png"
    assert main(["--data", str(data), "--shard", "toy_s000", "--frame", "15", "--png",
                 str(out)]) == 0
    img = cv2.imread(str(out))[:, :, ::-1]  # two VRUs tiled side by side, RGB
    assert img.shape == (300, 600, 3)
    green = (img[:, :300] == (0, 255, 0)).all(-1)
    rows = np.nonzero(green)[0]
    assert len(rows) and rows.min() < 150  # ground truth runs ahead, up the raster
    assert main(["--data", str(data), "--frame", "15", "--actor", "ped_a", "--config",
                 "no_rotation", "--size", "128", "--png", str(out)]) == 0
    assert cv2.imread(str(out)).shape == (128, 128, 3)
    sheet = tmp_path / "s.png"
    assert main(["--data", str(data), "--sheet", "--samples", "2", "--png", str(sheet)]) == 0
    assert cv2.imread(str(sheet)).shape == (600, 300 * len(R.RASTER_PRESETS), 3)
    assert main(["--data", str(data), "--frame", "15", "--actor", "nobody", "--png",
                 str(out)]) == 2
    assert main(["--data", str(data), "--frame", "15", "--config", "BOGUS", "--png",
                 str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and "nobody" in err[0] and "BOGUS" in err[1]


@pytest.mark.slow  # imports torch through the predictor registry
def test_cli_draws_a_predictor_in_blue(tmp_path):
    from predictor.raster.__main__ import PRED_RGB, main

    data = _write_toy_shard(tmp_path / "data")
    out = tmp_path / "p.png"
    assert main(["--data", str(data), "--frame", "15", "--actor", "ped_a", "--png", str(out),
                 "--predictor", "cv"]) == 0
    img = cv2.imread(str(out))[:, :, ::-1]
    blue = np.argwhere((img == PRED_RGB).all(-1))
    # constant velocity straight ahead: blue runs up column 150 for 6 s x 1.3 m/s = 39 px
    assert len(blue) > 20 and abs(np.median(blue[:, 1]) - 150) <= 1
    assert abs(blue[:, 0].min() - (249 - 39)) <= 2
    assert main(["--data", str(data), "--frame", "15", "--predictor", "nope", "--png",
                 str(out)]) == 2
