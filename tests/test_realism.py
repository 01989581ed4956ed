"""metrics.realism and its features (metrics.scoring.realism_features): the divergence of a
reference against itself is 0, hand-computable tracks give their exact figures, the command reads
shards (a synthetic one and the real generator's tiny dataset) and fails with one line."""

import json
import subprocess
import sys

import numpy as np
import pytest

from metrics import realism
from metrics.scoring import realism_features as rf
from sim.dataset.recorded import Resampled, write_recorded_shard
from sim.types import ActorType


def test_reference_against_itself_is_zero_and_the_real_sources_differ_by_about_0_11():
    ref = rf.load_reference()
    for key, src in ref["sources"].items():
        for name in rf.FEATURES:
            d = src["features"][name]["density"]
            assert rf.js_divergence(d, d) == 0.0, (key, name)
    a = ref["sources"]["pedestrian/eth_ucy"]["features"]
    b = ref["sources"]["pedestrian/stanford_drone"]["features"]
    mean = np.mean([rf.js_divergence(a[f]["density"], b[f]["density"]) for f in rf.FEATURES])
    assert abs(mean - 0.11) < 0.01  # the README's "about 0.11"
    assert set(ref["provenance"]["sources"]) == set(ref["sources"])  # licences travel with it


def test_js_divergence_by_hand():
    assert rf.js_divergence([1, 0], [0, 1]) == pytest.approx(1.0)
    # M = (0.75, 0.25): 0.5 * (0.5 log2(0.5/0.75) + 0.5 log2(0.5/0.25)) + 0.5 * log2(1/0.75)
    want = 0.5 * (0.5 * np.log2(2 / 3) + 0.5) + 0.5 * np.log2(4 / 3)
    assert rf.js_divergence([0.5, 0.5], [2, 0]) == pytest.approx(want, abs=1e-12)
    with pytest.raises(ValueError):
        rf.js_divergence([0, 0], [1, 0])


def test_histogram_clips_into_the_outer_bins():
    h = rf.histogram(np.array([-5.0, 0.5, 1.5, 99.0]), [0.0, 1.0, 2.0])
    assert h.tolist() == [0.5, 0.5]


def _straight(ticks=400, speed_per_tick=(0.125, 0.0)):
    return np.arange(ticks)[:, None] * np.asarray(speed_per_tick)[None, :]  # (T, 2) m


def test_straight_constant_speed_track_is_exact():
    tracks = rf.cut_tracks(np.arange(400), _straight())  # 1.25 m/s along x
    assert tracks.num == 1 and len(tracks.coarse[0]) == 100 and tracks.steps == 99
    f = rf.step_features(tracks.coarse)
    assert np.all(f.speed == 1.25) and np.all(f.accel == 0.0) and np.all(f.yaw_rate == 0.0)
    assert rf.motion_shares(f) == {"zero_heading_share": 1.0, "near_constant_share": 1.0,
                                   "big_turn_track_share": 0.0}
    cv = rf.cv_scores(tracks.coarse)
    assert (cv.n, cv.ade_m, cv.fde_m, cv.nade) == (100 - 19, 0.0, 0.0, 0.0)


def test_gaps_cut_tracks_and_short_pieces_are_dropped():
    frame = np.r_[np.arange(0, 100), np.arange(150, 200)]  # 100 ticks, a gap, 50 ticks
    tracks = rf.cut_tracks(frame, _straight(150))
    assert tracks.num == 1 and len(tracks.coarse[0]) == 25 and len(tracks.fine[0]) == 100


def test_a_right_angle_corner_is_one_big_turn():
    leg = np.arange(0, 41)[:, None] * np.array([0.4, 0.0])  # 1 m/s east for 16 s
    corner = np.r_[leg, leg[-1] + np.arange(1, 41)[:, None] * np.array([0.0, 0.4])]  # then north
    f = rf.step_features([corner])
    assert f.max_turn_per_track.tolist() == [pytest.approx(90.0)]
    assert rf.motion_shares(f)["big_turn_track_share"] == 1.0
    assert np.count_nonzero(f.yaw_rate) == 1 and f.yaw_rate.max() == pytest.approx(np.pi / 2 / 0.4)


def test_start_and_stop_times():
    still = np.zeros((30, 2))
    walk = np.arange(1, 101)[:, None] * np.array([0.12, 0.0])  # 1.2 m/s at once
    instant = np.r_[still, walk, np.repeat(walk[-1:], 30, 0)]
    starts, stops = rf.start_stop_times([instant])
    assert starts.tolist() == [pytest.approx(0.1)] and stops.tolist() == [pytest.approx(0.1)]
    # 0.5 m/s^2 from rest: x_k = 0.0025 k^2, so the 0.1 s speeds are 0.025 (2k + 1): the last
    # one below 0.2 m/s is k = 3, the first at 80 % of the 1.5 m/s cruise (1.2) is k = 24.
    k = np.arange(0, 31)
    ramp = 0.0025 * k ** 2.0
    x = np.r_[np.zeros(20), ramp, ramp[-1] + 0.15 * np.arange(1, 200)]
    starts, _ = rf.start_stop_times([np.stack([x, np.zeros_like(x)], -1)])
    assert starts.tolist() == [pytest.approx(2.1)]


def _write(out, name, rows):
    """One recorded-style shard from {actor id: (type, (T, 2) positions at 10 Hz)}."""
    frame, ids, types, xy = [], [], [], []
    for aid, (t, p) in rows.items():
        frame.append(np.arange(len(p))), ids.append(np.full(len(p), aid, object))
        types.append(np.full(len(p), int(t), np.int8)), xy.append(p)
    frame, ids, types, xy = (np.concatenate(v) for v in (frame, ids, types, xy))
    order = np.lexsort((ids.astype(str), frame))
    n = len(frame)
    data = Resampled(frame[order], ids[order], types[order], xy[order], np.zeros(n), np.ones(n))
    return write_recorded_shard(data, out, name, seed=0, source={"test": name})[0]


@pytest.mark.slow
def test_command_on_a_synthetic_shard_gives_the_exact_figures(tmp_path, capsys):
    data = tmp_path / "data"
    _write(data, "straight", {"p": (ActorType.PEDESTRIAN, _straight()),
                                   "b": (ActorType.BICYCLE, _straight(400, (0.3, 0.3)))})
    assert realism.main(["--data", str(data), "--out", str(tmp_path / "r"), "--no-progress"]) == 0
    assert "| pedestrian | straight | eth_ucy | 1 |" in capsys.readouterr().out
    rows = {r["actor_type"]: r for r in json.loads((tmp_path / "r/results.json").read_text())["rows"]}
    ped, bike = rows["pedestrian"], rows["bicycle"]
    assert (ped["tracks"], ped["steps"], ped["speed_mps"]["median"]) == (1, 99, 1.25)
    for r in (ped, bike):
        assert (r["zero_heading_share"], r["near_constant_share"], r["big_turn_track_share"]) == \
            (1.0, 1.0, 0.0)
    assert ped["cv"]["nade"] == 0.0 and bike["cv"]["nade"] < 1e-12  # 0.3 m is not exact in binary
    speed = ped["sources"]["pedestrian/eth_ucy"]["histogram"]["speed"]
    assert speed[12] == 1.0 and sum(speed) == 1.0  # every step in the 1.2-1.3 m/s bin
    assert set(bike["sources"]) == {"bicycle/stanford_drone"}
    assert (tmp_path / "r/realism.png").stat().st_size > 10_000
    assert "stanford_drone" in (tmp_path / "r/results.md").read_text()


def test_bad_input_is_one_line(tmp_path):
    r = subprocess.run([sys.executable, "-m", "metrics.realism", "--data", str(tmp_path / "nope")],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "nope" in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    (tmp_path / "empty").mkdir()
    assert realism.main(["--data", str(tmp_path / "empty")]) == 2


@pytest.mark.sumo
@pytest.mark.slow
def test_command_on_the_tiny_dataset(tiny_dataset, tmp_path):
    out = tmp_path / "realism"
    r = subprocess.run([sys.executable, "-m", "metrics.realism", "--data", str(tiny_dataset),
                        "--out", str(out), "--no-progress"], capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr
    rows = json.loads((out / "results.json").read_text())["rows"]
    assert {(x["actor_type"], x["data"]) for x in rows} == {("pedestrian", "urban_grid"),
                                                             ("bicycle", "urban_grid")}
    for x in rows:
        assert x["tracks"] > 0 and x["shards"] == 2
        for s in x["sources"].values():
            assert all(0.0 < v < 1.0 for v in s["divergence"].values())
    assert "| pedestrian | urban_grid | eth_ucy |" in r.stdout


def test_turn_places_counts_each_big_turn_by_the_first_map_layer_that_holds_it():
    from sim.hdmap import Centerlines, HDMap, PolygonLayer, StopLines

    def square(x0, y0, x1, y1):
        return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=float)

    layers = {"walkingarea": PolygonLayer.from_list(["w"], [square(15, -1, 17, 1)]),
              "sidewalk": PolygonLayer.from_list(["s"], [square(-2, -2, 40, 2)])}
    hdmap = HDMap(layers, Centerlines.from_list([], [], [], []), StopLines.empty())
    leg = np.arange(0, 41)[:, None] * np.array([0.4, 0.0])  # 1 m/s east to (16, 0)
    corner = np.r_[leg, leg[-1] + np.arange(1, 41)[:, None] * np.array([0.0, 0.4])]  # then north
    far = corner + np.array([100.0, 0.0])  # the same turn off the map
    tracks = rf.TrackSet((corner, far, rf.cut_tracks(np.arange(200), _straight(200)).coarse[0]),
                         ())
    assert rf.big_turn_points(corner).tolist() == [[16.0, 0.0]]
    got = realism.turn_places(realism.place_areas(hdmap), tracks)
    # the corner is on both the walkingarea and the sidewalk: the walkingarea comes first
    assert got["walkingarea"] == 1 and got["sidewalk"] == 0 and got["elsewhere"] == 1
    assert sum(got.values()) == 2 and list(got) == [*realism.PLACES, "elsewhere"]
