"""Shard writing and reading on tables built in code (no SUMO)."""

import numpy as np
import pyarrow as pa
import pytest

from sim.dataset import (SIGNAL_SCHEMA, TRACK_COLUMNS, TRACK_SCHEMA, Shard, ShardError, ShardWriter,
                         list_shards, map_from_table, map_to_table, write_shard)
from sim.hdmap import Centerlines, HDMap, PolygonLayer, StopLines
from sim.tracking.track_window import TrackRows, tracks_window
from sim.types import ActorStates, ActorType, SignalStates


def _map():
    road = PolygonLayer.from_list(["r0"], [[[0, -2], [50, -2], [50, 2], [0, 2]]])
    cw = PolygonLayer.from_list(["c0"], [[[20, -2], [24, -2], [24, 2], [20, 2]]], ["J"], [3])
    cl = Centerlines.from_list(["l0"], [[[0, 0], [25, 0], [50, 0]]], [True], [False])
    sl = StopLines.from_list([[[50, -2], [50, 2]]], ["J"], [1], ["lane"], ["l0"])
    return HDMap({"road": road, "crosswalk": cw}, cl, sl, name="toy")


def _tracks(n_frames=100):
    """Actor a: frames 0..99, tracked from frame 2; b: frames 0..49; c: frames 0..99 with a
    tracking gap at 60..62."""
    rows = {k: [] for k in TRACK_COLUMNS}
    for actor, typ, frames in (("a", "pedestrian", range(100)), ("b", "bicycle", range(50)),
                               ("c", "vehicle", range(100))):
        for f in frames:
            trk = not ((actor == "a" and f < 2) or (actor == "c" and 60 <= f <= 62))
            vals = dict(frame=f, t=(f + 1) * 0.1, actor_id=actor, actor_type=typ, length=1.0,
                        width=0.5, gt_x=f * 0.1, gt_y=ord(actor), gt_heading=0.0, gt_speed=1.0,
                        det_valid=trk, det_x=f * 0.1, det_y=ord(actor), det_heading=0.0,
                        trk_valid=trk, trk_x=f * 0.1 + 0.01, trk_y=ord(actor), trk_vx=1.0,
                        trk_vy=0.0, trk_ax=0.0, trk_ay=0.0, trk_heading=0.0, trk_heading_rate=0.0)
            for k in TRACK_COLUMNS:
                rows[k].append(vals[k])
    tracks = pa.table(rows)
    signals = pa.table({"frame": np.repeat(np.arange(n_frames), 2),
                        "tls_id": ["J"] * (2 * n_frames), "link_index": np.tile([1, 3], n_frames).astype(np.int32),
                        "state": ["r", "G"] * n_frames})
    return tracks, signals


@pytest.fixture
def shard(tmp_path):
    tracks, signals = _tracks()
    write_shard(tmp_path, "toy_s000", _map(), tracks, signals, {"scenario": "toy", "seed": 0})
    return Shard.open(tmp_path / "toy_s000")


def test_map_round_trip():
    m = _map()
    back = map_from_table(map_to_table(m))
    assert back.name == "toy"
    assert np.allclose(back.layer("road").vertices_m, m.layer("road").vertices_m)
    assert back.layer("crosswalk").tls_id[0] == "J" and back.layer("crosswalk").link_index[0] == 3
    assert np.allclose(back.centerlines.line(0), m.centerlines.line(0))
    assert back.stop_lines.link_index[0] == 1 and back.stop_lines.kind[0] == "lane"


def test_samples_need_history_and_future(shard):
    s = shard.samples(actor_types=(ActorType.PEDESTRIAN,))
    # a: tracked from frame 2, so first sample at 12; future needs frame+60 <= 99 -> last 39
    assert s["frame"].min() == 12 and s["frame"].max() == 39 and len(s) == 28
    b = shard.samples(actor_types=(ActorType.BICYCLE,))
    assert len(b) == 0  # only 50 frames: 11 history + 60 future do not fit
    c = shard.samples(actor_types=(ActorType.VEHICLE,))
    # c: gap at 60..62 breaks history: frames 10..39 valid (future gt exists through the gap)
    assert set(c["frame"]) == set(range(10, 40))


def test_samples_stride(shard):
    s = shard.samples(actor_types=(ActorType.PEDESTRIAN,), stride=5)
    assert s["frame"].tolist() == [15, 20, 25, 30, 35]


def test_context_window(shard):
    ctx = shard.context(30)
    tr = ctx.tracks
    tr.validate()
    assert list(tr.actor_ids) == ["a", "b", "c"]
    assert tr.num_ticks == 11 and tr.valid.all()
    assert np.allclose(tr.xy_m[-1, 0], [3.01, ord("a")])
    assert np.allclose(tr.t_s[-1], 3.1)
    assert tr.actor_type.tolist() == [ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE]
    assert ctx.signals.as_dict() == {("J", 1): "r", ("J", 3): "G"}
    # at frame 5 actor a has only 4 tracked ticks: the mask says so
    early = shard.context(5).tracks
    col = list(early.actor_ids).index("a")
    assert early.valid[:, col].sum() == 4
    # at frame 61 actor c is not tracked: not in the context
    assert "c" not in list(shard.context(61).tracks.actor_ids)


def test_future(shard):
    xy, valid = shard.future(40, ["a", "b", "zz"])
    assert valid[0, :59].all() and not valid[0, 59]  # a ends at frame 99
    assert valid[1].sum() == 9  # b ends at frame 49
    assert not valid[2].any()
    assert np.allclose(xy[0, 0], [4.1, ord("a")])


def test_write_is_atomic_and_refuses_overwrite(tmp_path):
    tracks, signals = _tracks()
    write_shard(tmp_path, "x", _map(), tracks, signals, {})
    with pytest.raises(FileExistsError):
        write_shard(tmp_path, "x", _map(), tracks, signals, {})

    bad = {"unserialisable": object()}
    with pytest.raises(TypeError):
        write_shard(tmp_path, "y", _map(), tracks, signals, bad)
    assert [p.name for p in list_shards(tmp_path)] == ["x"]
    assert not any(p.name.startswith(".tmp") for p in tmp_path.iterdir())


def test_missing_column_is_named(tmp_path):
    tracks, signals = _tracks()
    write_shard(tmp_path, "x", _map(), tracks.drop_columns(["trk_vx"]), signals, {})
    with pytest.raises(ShardError, match="trk_vx"):
        Shard.open(tmp_path / "x")


def test_same_input_same_bytes(tmp_path):
    tracks, signals = _tracks()
    for name in ("p", "q"):
        write_shard(tmp_path, name, _map(), tracks, signals, {"seed": 1})
    for f in ("map.parquet", "tracks.parquet", "signals.parquet", "meta.json"):
        assert (tmp_path / "p" / f).read_bytes() == (tmp_path / "q" / f).read_bytes()


def _tick_states(frame: int) -> ActorStates:
    """A pedestrian walking east the whole run and a bicycle that leaves at frame 20."""
    ids = ["bike", "ped"] if frame < 20 else ["ped"]
    n, t = len(ids), (frame + 1) * 0.1
    xy = np.array([[2.0 + 4.0 * t, 1.0], [1.3 * t, -3.0]])[-n:]
    return ActorStates(np.array(ids, object), np.array([1, 0][-n:], np.int8), xy,
                       np.array([0.1, 0.0][-n:]), np.array([4.0, 1.3][-n:]),
                       np.array([1.8, 0.5][-n:]), np.array([0.6, 0.5][-n:]))


def test_writer_follows_the_schema_and_reads_back(tmp_path):
    from sim.tracking.tracker import Tracker

    tracker, writer, frames = Tracker(seed=0), ShardWriter(), []
    sig = SignalStates(np.array(["J"], object), np.array([3], np.int32), np.array(["G"], "<U1"))
    for frame in range(30):
        states = _tick_states(frame)
        frames.append(tracker.step((frame + 1) * 0.1, states))
        writer.add_tick(frame, (frame + 1) * 0.1, states, frames[-1], sig)
    tracks, signals = writer.tables()
    assert tracks.schema == TRACK_SCHEMA and signals.schema == SIGNAL_SCHEMA
    assert tracks.num_rows == 20 * 2 + 10 and signals.num_rows == 30
    empty = ShardWriter().tables()
    assert empty[0].schema == TRACK_SCHEMA and empty[0].num_rows == 0
    assert empty[1].schema == SIGNAL_SCHEMA
    shard = Shard.open(writer.write(tmp_path, "w_s000", _map(), {"scenario": "toy", "seed": 0}))
    gt, want = shard.ground_truth(12), _tick_states(12)
    gt.validate()
    assert gt.actor_ids.tolist() == ["bike", "ped"] and np.array_equal(gt.xy_m, want.xy_m)
    assert np.array_equal(gt.speed_mps, want.speed_mps.astype(np.float32))
    ctx = shard.context(25).tracks
    ref = tracks_window(shard.time_of(np.arange(15, 26)), TrackRows.from_frames(frames[15:26]))
    assert ctx.actor_ids.tolist() == ["ped"] and np.array_equal(ctx.valid, ref.valid)
    assert np.array_equal(ctx.xy_m, ref.xy_m)  # positions are stored as float64
    assert np.array_equal(ctx.vel_mps, ref.vel_mps.astype(np.float32).astype(np.float64))
    assert shard.signals_at(29).as_dict() == {("J", 3): "G"}
