"""Rerun logging (sim.rerun) and the replay command (metrics.replay).

Recordings are written to tmp files, then read back with `rerun rrd verify` and rerun's chunk
reader (`sim.rerun.read_recording`), checking entity paths, static-ness, the one timeline and
logged values. Most tests build the map and actors in code; the end-to-end test generates a
20 s SUMO shard.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim.rerun as rp
from sim.rerun.recorder import ClosedLoopRecorder
from tests.map_fixtures import tiny_map
from sim.types import HISTORY, HORIZON, ActorStates, ActorType, Tracks

RERUN = str(Path(sys.executable).parent / "rerun")
CV_RGB = (1, 2, 3)


# ----------------------------------------------------------------------------- fixtures in code

def actors() -> ActorStates:
    return ActorStates(
        actor_ids=np.array(["ped/0", "bike_1", "veh 2"], dtype=object),
        actor_type=np.array([ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE], np.int8),
        xy_m=np.array([[50.0, 5.0], [20.0, -2.0], [70.0, 2.0]]),
        heading_rad=np.array([-np.pi / 2, 0.0, np.pi]), speed_mps=np.array([1.2, 4.0, 8.0]),
        length_m=np.array([0.5, 1.8, 4.5]), width_m=np.array([0.5, 0.6, 1.8]))


def tracks(t_now_s: float = 1.1) -> Tracks:
    """Two VRUs walking east at 1 m/s over HISTORY+1 ticks; the second one appears late."""
    t = HISTORY + 1
    ts = t_now_s - 0.1 * np.arange(t)[::-1]
    xy = np.zeros((t, 2, 2))
    xy[:, 0, 0] = 40.0 + np.arange(t) * 0.1
    xy[:, 1] = [20.0, -2.0]
    valid = np.ones((t, 2), bool)
    valid[:6, 1] = False
    vel = np.zeros((t, 2, 2))
    vel[:, 0, 0] = 1.0
    return Tracks(np.array(["ped/0", "bike_1"], dtype=object),
                  np.array([ActorType.PEDESTRIAN, ActorType.BICYCLE], np.int8),
                  np.array([0.5, 1.8]), np.array([0.5, 0.6]), ts, valid, xy, vel,
                  np.zeros((t, 2, 2)), np.zeros((t, 2)), np.zeros((t, 2)))


def verify(path: Path) -> None:
    res = subprocess.run([RERUN, "rrd", "verify", str(path)], capture_output=True, text=True,
                         timeout=60)
    assert res.returncode == 0, res.stderr[-2000:]


def column(batches, name: str) -> list:
    return [v for b in batches if name in b.schema.names for v in b.column(name).to_pylist()]


def sim_times_s(batches) -> list[float]:
    return [t.total_seconds() for t in column(batches, rp.TIMELINE)]


# ----------------------------------------------------------------------------- geometry

def test_box_outlines_nose_points_along_heading():
    strip = rp.box_outlines(np.array([[10.0, 5.0]]), np.array([np.pi / 2]), np.array([4.0]),
                            np.array([2.0]))[0]  # (7, 2)
    np.testing.assert_allclose(strip[0], [10, 5], atol=1e-12)  # centroid
    np.testing.assert_allclose(strip[1], [10, 7], atol=1e-12)  # nose: 2 m north
    corners = {tuple(np.round(p, 9)) for p in strip[2:6]}
    assert corners == {(9.0, 7.0), (9.0, 3.0), (11.0, 3.0), (11.0, 7.0)}
    np.testing.assert_allclose(strip[-1], strip[1])  # the outline closes at the nose


def test_predictor_colours_are_stable_and_distinct():
    from metrics.scoring.palette import EXTRA_RGB, PREDICTOR_RGB, predictor_rgb

    builtins = [predictor_rgb(n) for n in ("cv", "ukf", "fmnet", "social_lstm", "oracle")]
    assert len(set(builtins)) == 5 and predictor_rgb("fmnet=runs/x") == PREDICTOR_RGB["fmnet"]
    assert predictor_rgb("my_model") == predictor_rgb("my_model") in EXTRA_RGB
    assert not hasattr(rp, "predictor_rgb")  # sim takes colours from its caller


# ----------------------------------------------------------------------------- round trip

@pytest.fixture(scope="module")
def recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rrd") / "tiny.rrd"
    hdmap = tiny_map()
    rec = rp.new_recording("test_replay", path=path,
                           blueprint=rp.default_blueprint(["ped/0"], bounds_m=hdmap.bounds_m))
    rp.log_map(rec, hdmap, arrow_every_m=10.0)
    pred = np.stack([np.linspace([41.0, 0.0], [47.0, 0.0], HORIZON),
                     np.linspace([20.0, -2.0], [44.0, -2.0], HORIZON)])  # (2, 60, 2)
    future_valid = np.ones((2, HORIZON), bool)
    future_valid[1, 1:] = False  # one valid step only: not drawn
    for k, t_s in enumerate((1.1, 1.2)):
        rp.log_actors(rec, t_s, actors())
        rp.log_tracks(rec, t_s, tracks(t_s))
        rp.log_predictions(rec, t_s, "cv", ["ped/0", "bike_1"], pred + k, rgb=CV_RGB)
        rp.log_future(rec, t_s, ["ped/0", "bike_1"], pred, future_valid)
        rp.log_ego(rec, t_s, (10.0, -2.0), 0.0, 5.0 + k)
        rp.log_rasters(rec, t_s, ["ped/0"], np.full((1, 3, 16, 12), 7 * (k + 1), np.uint8))
        rp.log_scalar(rec, t_s, "ade_m/cv", 0.5 + k)
        rp.log_scalar(rec, t_s, "metrics/fde_m/cv", float("nan"))  # skipped
    rec.flush()
    rec.disconnect()
    return path


def test_recording_verifies_with_rerun_cli(recording):
    verify(recording)


def test_recording_has_the_documented_entities(recording):
    ents = rp.read_recording(recording)
    want = {"/world", "/world/map/road", "/world/map/sidewalk", "/world/map/crosswalk",
            "/world/map/centerlines", "/world/map/centerlines/arrows", "/world/map/stop_lines",
            "/world/actors/gt", "/world/actors/tracked", "/world/actors/tracked/history",
            "/world/actors/tracked/velocity", "/world/predictions/cv", "/world/future",
            "/world/ego", "/metrics/ego/planned_speed_mps", "/metrics/ade_m/cv",
            "/" + rp.raster_path("ped/0")}
    assert want <= set(ents), sorted(want - set(ents))
    assert "/metrics/fde_m/cv" not in ents  # NaN is not logged


def test_map_is_static_and_time_is_one_timeline(recording):
    ents = rp.read_recording(recording)
    for path, batches in ents.items():
        names = {n for b in batches for n in b.schema.names}
        assert "log_time" not in names and "log_tick" not in names, path
        if path.startswith("/world/map"):
            assert rp.TIMELINE not in names, f"{path} should be static"
    assert sim_times_s(ents["/world/actors/gt"]) == pytest.approx([1.1, 1.2])


def test_logged_values_read_back(recording):
    ents = rp.read_recording(recording)
    strips = column(ents["/world/actors/gt"], "LineStrips2D:strips")[0]
    a = actors()
    want = rp.box_outlines(a.xy_m, a.heading_rad, a.length_m, a.width_m)
    np.testing.assert_allclose(np.array(strips, dtype=float), want, atol=1e-4)
    labels = column(ents["/world/actors/gt"], "LineStrips2D:labels")[0]
    assert labels == ["ped/0", "bike_1", "veh 2"]
    tracked = column(ents["/world/actors/tracked"], "LineStrips2D:labels")
    assert tracked[0] == ["ped/0", "bike_1"]
    assert [len(s) for s in column(ents["/world/actors/tracked/history"],
                                   "LineStrips2D:strips")[0]] == [HISTORY + 1, 5]
    assert column(ents["/metrics/ade_m/cv"], "Scalars:scalars") == [[0.5], [1.5]]
    assert column(ents["/metrics/ego/planned_speed_mps"], "Scalars:scalars") == [[5.0], [6.0]]
    cv = column(ents["/world/predictions/cv"], "LineStrips2D:strips")
    np.testing.assert_allclose(np.array(cv[1][0], float)[0], [42.0, 1.0], atol=1e-5)
    rgba = column(ents["/world/predictions/cv"], "LineStrips2D:colors")[0]
    assert {c >> 8 for c in rgba} == {0x010203}  # the caller's colour, packed RGBA
    future = column(ents["/world/future"], "LineStrips2D:labels")
    assert future[0] == ["ped/0"]  # bike_1 had a single valid step


def test_raster_is_hwc_rgb(recording):
    ents = rp.read_recording(recording)
    batches = ents["/" + rp.raster_path("ped/0")]
    buffers = column(batches, "Image:buffer")
    assert len(buffers) == 2 and len(buffers[1][0]) == 16 * 12 * 3
    assert set(buffers[1][0]) == {14}
    fmt = column(batches, "Image:format")[0][0]
    assert (fmt["width"], fmt["height"]) == (12, 16)


def test_blueprint_is_stored(recording):
    import rerun as rr

    assert rr.chunk.RrdReader(str(recording)).blueprints()


@pytest.mark.parametrize("call", [
    lambda rec: rp.log_predictions(rec, 0.0, "cv", ["a"], np.zeros((2, HORIZON, 2)), rgb=CV_RGB),
    lambda rec: rp.log_future(rec, 0.0, ["a"], np.zeros((1, HORIZON, 2)), np.ones((1, 5), bool)),
    lambda rec: rp.log_rasters(rec, 0.0, ["a"], np.zeros((1, 3, 8, 8), np.float32)),
    lambda rec: rp.log_rasters(rec, 0.0, ["a"], np.zeros((1, 8, 8, 3), np.uint8)),
])
def test_bad_shapes_raise(tmp_path, call):
    rec = rp.new_recording("bad", path=tmp_path / "bad.rrd")
    with pytest.raises(ValueError):
        call(rec)


def test_new_recording_needs_existing_folder(tmp_path):
    with pytest.raises(FileNotFoundError):
        rp.new_recording("x", path=tmp_path / "missing" / "x.rrd")


def test_closed_loop_recorder_clears_departed_rasters(tmp_path):
    path = tmp_path / "loop.rrd"
    img = np.zeros((2, 3, 8, 8), np.uint8)
    with ClosedLoopRecorder(path, tiny_map()) as rec:
        rec.log_route(np.array([[0.0, -2.0], [100.0, -2.0]]))
        rec.on_tick(0.1, actors(), tracks(0.1), ego_xy_m=(5.0, -2.0), ego_heading_rad=0.0,
                    planned_speed_mps=3.0, predictions={"fmnet": (["ped/0"], np.zeros((1, 60, 2)))},
                    prediction_rgb={"fmnet": (0, 230, 120)},
                    rasters=(["ped/0", "bike_1"], img), scalars={"ego/accel_mps2": -1.0})
        rec.on_tick(0.2, actors(), None, rasters=(["ped/0"], img[:1]))
    verify(path)
    ents = rp.read_recording(path)
    assert {"/world/ego", "/world/ego/route", "/world/predictions/fmnet", "/world/map/road",
            "/metrics/ego/accel_mps2"} <= set(ents)
    bike = ents["/" + rp.raster_path("bike_1")]
    cleared = [t for b in bike if "Clear:is_recursive" in b.schema.names
               for t in b.column(rp.TIMELINE).to_pylist()]
    assert [t.total_seconds() for t in cleared] == pytest.approx([0.2])
    import rerun as rr

    assert len(rr.chunk.RrdReader(str(path)).blueprints()) == 2  # initial + final with raster ids


# ----------------------------------------------------------------------------- CLI input errors

def run_main(argv, capsys) -> tuple[int, str]:
    from metrics.replay import main

    code = main([str(a) for a in argv])
    return code, capsys.readouterr().err


def test_cli_bad_predictor_spec(tmp_path, capsys):
    rrd = tmp_path / "x.rrd"
    code, err = run_main(["--data", tmp_path, "--shard", "s", "--rrd", rrd, "--predictors",
                          "cv", "nosuch"], capsys)
    assert code == 2 and "nosuch" in err and len(err.strip().splitlines()) == 1
    assert not rrd.exists()


def test_cli_unknown_shard(tmp_path, capsys):
    rrd = tmp_path / "x.rrd"
    code, err = run_main(["--data", tmp_path, "--shard", "urban_grid_s009", "--rrd", rrd,
                          "--no-progress"], capsys)
    assert code == 2 and "urban_grid_s009" in err and len(err.strip().splitlines()) == 1
    assert not rrd.exists()


def test_cli_bad_preset_and_folder(tmp_path, capsys):
    code, err = run_main(["--data", tmp_path, "--shard", "s", "--rrd", tmp_path / "x.rrd",
                          "--raster-preset", "huge"], capsys)
    assert code == 2 and "huge" in err
    code, err = run_main(["--data", tmp_path, "--shard", "s", "--rrd", tmp_path / "no" / "x.rrd"],
                         capsys)
    assert code == 2 and "--rrd" in err


# ----------------------------------------------------------------------------- end to end (SUMO)

@pytest.fixture(scope="module")
def shard_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("data")
    subprocess.run([sys.executable, "-m", "sim.generate", "--scenario", "urban_grid", "--seeds",
                    "0", "--duration", "20", "--out", str(out), "--no-progress"], check=True,
                   capture_output=True, timeout=300)
    return out


@pytest.mark.sumo
@pytest.mark.slow
def test_replay_of_a_generated_shard(shard_dir, tmp_path):
    rrd = tmp_path / "replay.rrd"
    res = subprocess.run([sys.executable, "-m", "metrics.replay", "--data", str(shard_dir),
                          "--shard", "urban_grid_s000", "--predictors", "cv", "ukf", "oracle",
                          "--rrd", str(rrd), "--start-frame", "20", "--frames", "61", "--every",
                          "10", "--radius", "0", "--no-progress"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    verify(rrd)
    ents = rp.read_recording(rrd)
    for want in ("/world/map/road", "/world/map/crosswalk", "/world/map/centerlines",
                 "/world/actors/gt", "/world/actors/tracked", "/world/predictions/cv",
                 "/world/predictions/ukf", "/world/predictions/oracle", "/world/future",
                 "/metrics/ade_m/cv", "/metrics/latency_ms/ukf"):
        assert want in ents, want
    assert any(p.startswith("/rasters/") for p in ents)
    assert len(sim_times_s(ents["/world/actors/gt"])) == 61
    assert len(sim_times_s(ents["/world/predictions/cv"])) == 7  # frames 20, 30, ..., 80
    oracle = [v[0] for v in column(ents["/metrics/ade_m/oracle"], "Scalars:scalars")]
    cv = [v[0] for v in column(ents["/metrics/ade_m/cv"], "Scalars:scalars")]
    assert oracle and max(oracle) < 1e-6 and min(cv) > 0.0
    # the boxes of a tick are exactly the actors in the shard at that frame
    import pyarrow.parquet as pq

    t = pq.read_table(shard_dir / "urban_grid_s000" / "tracks.parquet", columns=["frame"])
    n_at_20 = int((t.column("frame").to_numpy() == 20).sum())
    assert len(column(ents["/world/actors/gt"], "LineStrips2D:labels")[0]) == n_at_20
    assert json.dumps(str(rrd))[1:-1] in res.stdout
    printed = {ln.split()[0]: ln.split() for ln in res.stdout.splitlines() if " ADE " in ln}
    assert set(printed) == {"cv", "ukf", "oracle"}  # the summary: ADE, FDE and n per predictor
    assert printed["oracle"][1:3] == ["ADE", "0.00"] and printed["oracle"][4:6] == ["FDE", "0.00"]
    n_cv = int(printed["cv"][-1].strip("(n=)"))
    assert n_cv > 0 and printed["ukf"][-1] == printed["cv"][-1]  # the same samples
    assert min(cv) <= float(printed["cv"][2]) + 0.005 and float(printed["cv"][2]) <= max(cv) + 0.005


def test_replay_score_counts_only_complete_futures():
    from metrics.replay import _score

    gt = np.zeros((3, HORIZON, 2))
    pred = gt.copy()
    pred[0, :, 0] = 1.0                              # 1 m off all along
    pred[1, :, 1] = np.linspace(0.0, 2.0, HORIZON)   # 0 -> 2 m
    pred[2] = 100.0                                  # incomplete future: not counted
    valid = np.ones((3, HORIZON), bool)
    valid[2, -1] = False
    ade_m, fde_m, n = _score(pred, gt, valid)
    assert n == 2
    assert ade_m == pytest.approx((1.0 + 1.0) / 2) and fde_m == pytest.approx((1.0 + 2.0) / 2)
    assert _score(pred[2:], gt[2:], valid[2:])[2] == 0
    assert np.isnan(_score(pred[2:], gt[2:], valid[2:])[0])


# ----------------------------------------------------------------------------- multimodal

def test_modes_drawn_with_opacity_by_probability_and_spread_bands(tmp_path):
    from sim.types import MultiModal

    t = (np.arange(HORIZON) + 1.0) * 0.1
    goes = np.stack([np.zeros(HORIZON), 1.4 * t], 1)  # (60, 2): north at 1.4 m/s
    waits = np.zeros((HORIZON, 2))
    xy = np.stack([np.stack([goes, waits])] * 2) + np.array([[[[0.0, 0.0]]], [[[10.0, 0.0]]]])
    spread = np.broadcast_to(0.1 + 0.2 * t, (2, 2, HORIZON)).copy()
    modes = MultiModal(xy, np.array([[0.8, 0.2], [0.4, 0.6]]), spread, "laplace")
    path = tmp_path / "modes.rrd"
    rec = rp.new_recording("test_modes", path=path)
    rp.log_modes(rec, 1.0, "mtp", ["a", "b"], modes, rgb=CV_RGB, start_xy_m=xy[:, 0, 0])
    rp.log_modes(rec, 1.5, "mtp", ["a", "b"], MultiModal(xy, modes.prob), rgb=CV_RGB)
    rec.flush()
    rec.disconnect()
    verify(path)
    ents = rp.read_recording(path)
    strips = column(ents["/world/predictions/mtp"], "LineStrips2D:strips")
    assert len(strips[0]) == 4 and len(strips[0][0]) == HORIZON + 1  # K * M, start prepended
    rgba = column(ents["/world/predictions/mtp"], "LineStrips2D:colors")[0]
    alpha = [c & 0xFF for c in rgba]
    assert alpha == list(rp.mode_alpha([0.8, 0.2, 0.4, 0.6]))
    assert alpha[0] > alpha[3] > alpha[2] > alpha[1]  # opacity follows probability
    assert {c >> 8 for c in rgba} == {0x010203}
    labels = column(ents["/world/predictions/mtp"], "LineStrips2D:labels")[0]
    assert labels[1] == "a #1 p=0.20"
    band = np.array(column(ents["/world/predictions/mtp/spread"], "LineStrips2D:strips")[0][0],
                    float)  # mode 0 of "a" walks north: the band spans x = +-spread
    assert band.shape == (2 * HORIZON + 1, 2)
    np.testing.assert_allclose(band[0], [-spread[0, 0, 0], goes[0, 1]], atol=1e-5)
    np.testing.assert_allclose(band[HORIZON], [spread[0, 0, -1], goes[-1, 1]], atol=1e-5)
    assert sorted(sim_times_s(ents["/world/predictions/mtp/spread"])) == pytest.approx([1.0, 1.5])


def test_spread_bands_rejects_bad_shapes():
    with pytest.raises(ValueError, match="spread_bands"):
        rp.spread_bands(np.zeros((2, HORIZON, 2)), np.zeros((2, 5)))
