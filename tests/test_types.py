"""sim.types: validate() checks shapes and dtypes on every type; derived properties; the
World protocol; sim.tracking.track_window builds Tracks windows from tracked rows."""

import dataclasses
import re

import numpy as np
import pytest

from sim.geometry import box_corners
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.tracking.track_window import TrackRows, tracks_window
from sim.types import (HORIZON, ActorStates, Prediction, PredictionContext,
                       SignalStates, Tracks, World)


def _states(n=3) -> ActorStates:
    return ActorStates(np.array([f"a{i}" for i in range(n)], object),
                       np.array([0, 1, 2][:n], np.int8), np.arange(2.0 * n).reshape(n, 2),
                       np.linspace(-1, 1, n), np.ones(n), np.full(n, 4.0), np.full(n, 2.0))


def _tracks(t=4, n=2) -> Tracks:
    return Tracks(np.array([f"a{i}" for i in range(n)], object), np.zeros(n, np.int8),
                  np.full(n, 0.5), np.full(n, 0.5), np.arange(t) * 0.1, np.ones((t, n), bool),
                  np.arange(t * n * 2.0).reshape(t, n, 2), np.zeros((t, n, 2)),
                  np.zeros((t, n, 2)), np.full((t, n), 0.3), np.zeros((t, n)))


def _signals() -> SignalStates:
    return SignalStates(np.array(["J", "J"], object), np.array([0, 1], np.int32),
                        np.array(["r", "G"], "<U1"))


def _with(obj, **fields):
    return dataclasses.replace(obj, **fields)


def test_valid_objects_pass():
    _states().validate()
    _tracks().validate()
    _signals().validate()
    ActorStates.empty().validate()
    SignalStates.empty().validate()
    Prediction.empty(1.0).validate()
    hdmap = HDMap({}, Centerlines.from_list([], []), StopLines.empty())
    PredictionContext(hdmap, _tracks(), _signals()).validate()


@pytest.mark.parametrize("obj, field, value, needle", [
    (_states(), "actor_type", np.array([0, 1, 2]), "dtype int64, expected int8"),
    (_states(), "xy_m", np.zeros((3, 2), np.float32), "ActorStates.xy_m: dtype float32"),
    (_states(), "speed_mps", np.ones(2), "ActorStates.speed_mps: shape (2,)"),
    (_states(), "actor_ids", ["a", "b", "c"], "expected a NumPy array"),
    (_tracks(), "valid", np.ones((4, 2), np.int8), "Tracks.valid: dtype int8, expected bool"),
    (_tracks(), "t_s", np.arange(4, dtype=np.float32), "Tracks.t_s: dtype float32"),
    (_tracks(), "xy_m", np.zeros((4, 3, 2)), "Tracks.xy_m: shape (4, 3, 2)"),
    (_tracks(), "actor_ids", np.array(["a0", "a1"]), "Tracks.actor_ids: dtype <U2, expected object"),
    (_signals(), "link_index", np.array([0, 1]), "SignalStates.link_index: dtype int64"),
    (_signals(), "state", np.array(["r", "G"], object), "SignalStates.state: dtype object"),
])
def test_validate_names_the_bad_field(obj, field, value, needle):
    with pytest.raises(ValueError, match=re.escape(needle)):
        _with(obj, **{field: value}).validate()


def test_prediction_validate_checks_dtypes_and_finiteness():
    ok = Prediction(1.0, np.array(["p"], object), np.array([0], np.int8), np.array([0.6]),
                    np.zeros((1, HORIZON, 2)))
    ok.validate()
    with pytest.raises(ValueError, match="Prediction.xy_m: dtype float32"):
        _with(ok, xy_m=np.zeros((1, HORIZON, 2), np.float32)).validate()
    with pytest.raises(ValueError, match="Prediction.t_s"):
        _with(ok, t_s=np.int64(1)).validate()
    with pytest.raises(ValueError, match="non-finite"):
        _with(ok, xy_m=np.full((1, HORIZON, 2), np.nan)).validate()


def test_context_validate_reaches_its_parts():
    hdmap = HDMap({}, Centerlines.from_list([], []), StopLines.empty())
    bad = _with(_signals(), state=np.array([1, 2]))
    with pytest.raises(ValueError, match="SignalStates.state"):
        PredictionContext(hdmap, _tracks(), bad).validate()
    with pytest.raises(ValueError, match="Tracks.heading_rad"):
        PredictionContext(hdmap, _with(_tracks(), heading_rad=np.zeros((4, 2), np.float32)),
                          _signals()).validate()


def test_derived_properties():
    tr = _tracks()
    assert np.array_equal(tr.xy_now_m, tr.xy_m[-1]) and np.array_equal(tr.valid_now, tr.valid[-1])
    assert np.array_equal(tr.vel_now_mps, tr.vel_mps[-1])
    assert np.array_equal(tr.heading_now_rad, tr.heading_rad[-1])
    assert tr.t_now_s == pytest.approx(0.3)
    corners = tr.box_corners
    assert corners.shape == (4, 2, 4, 2)
    assert np.array_equal(corners, box_corners(tr.xy_m, tr.heading_rad, tr.length_m, tr.width_m))
    s = _states()
    c = s.box_corners  # (N, 4, 2): a 4 x 2 box centred on each actor
    assert c.shape == (3, 4, 2)
    assert np.allclose(c.mean(axis=1), s.xy_m)
    assert np.allclose(np.linalg.norm(c[:, 0] - c[:, 1], axis=1), 2.0)  # front edge = width
    assert np.allclose(np.linalg.norm(c[:, 1] - c[:, 2], axis=1), 4.0)  # side = length
    assert _signals().num == 2


def test_world_protocol_is_structural():
    class NotAWorld:
        frame = 0

        def step(self):
            return None

    assert not isinstance(NotAWorld(), World)


# ----------------------------------------------------------------------------- track window

def _rows(entries) -> TrackRows:
    """entries: (tick, id, type, valid, x) with y = 10 * tick, vel = (x, 1), heading = x."""
    tick, ids, typ, valid, x = (np.array(v) for v in zip(*entries))
    x = x.astype(np.float64)
    r = len(tick)
    return TrackRows(tick.astype(np.int64), ids.astype(object), typ.astype(np.int8),
                     np.full(r, 2.0, np.float32), np.full(r, 1.0, np.float32), valid.astype(bool),
                     np.stack([x, 10.0 * tick], 1), np.stack([x, np.ones(r)], 1).astype(np.float32),
                     np.zeros((r, 2)), x.astype(np.float32), np.zeros(r))


def test_window_keeps_actors_tracked_now_and_masks_the_rest():
    rows = _rows([
        (0, "a", 0, True, 1.0), (0, "b", 1, True, 2.0), (0, "c", 2, True, 3.0),
        (1, "a", 0, True, 1.5), (1, "c", 2, True, 3.5), (1, "e", 0, False, 9.0),
        (2, "e", 0, True, 5.0), (2, "b", 1, True, 2.5), (2, "a", 0, True, 1.75),
        (2, "c", 2, False, 4.0), (2, "d", 2, False, 6.0),
    ])
    tr = tracks_window(np.array([0.1, 0.2, 0.3]), rows)
    tr.validate()
    assert tr.actor_ids.tolist() == ["e", "b", "a"]  # row order at the last tick; c, d not valid
    assert tr.actor_type.tolist() == [0, 1, 0]
    assert tr.valid.tolist() == [[False, True, True], [False, False, True], [True, True, True]]
    assert tr.xy_m[:, 2, 0].tolist() == [1.0, 1.5, 1.75] and tr.xy_m[:, 2, 1].tolist() == [0, 10, 20]
    assert tr.xy_m[1, 0].tolist() == [0.0, 0.0]  # e's untracked row at tick 1 is not copied
    assert tr.xy_m[1, 1].tolist() == [0.0, 0.0]  # b missing at tick 1
    assert tr.heading_rad.dtype == np.float64 and tr.heading_rad[2].tolist() == [5.0, 2.5, 1.75]
    assert tr.vel_mps[0, 1].tolist() == [2.0, 1.0] and tr.length_m.dtype == np.float64


def test_window_of_frames_and_edge_cases():
    @dataclasses.dataclass
    class Frame:  # the TrackedFrame fields the window reads
        actor_ids: np.ndarray
        actor_type: np.ndarray
        length_m: np.ndarray
        width_m: np.ndarray
        trk_valid: np.ndarray
        xy_m: np.ndarray
        vel_mps: np.ndarray
        acc_mps2: np.ndarray
        heading_rad: np.ndarray
        heading_rate_rps: np.ndarray

    def frame(ids, valid, x):
        n = len(ids)
        return Frame(np.array(ids, object), np.zeros(n, np.int8), np.ones(n), np.ones(n),
                     np.array(valid), np.stack([np.array(x, float), np.zeros(n)], 1),
                     np.zeros((n, 2)), np.zeros((n, 2)), np.zeros(n), np.zeros(n))

    rows = TrackRows.from_frames([frame(["p", "q"], [True, True], [1, 2]),
                                  frame([], [], []), frame(["q"], [True], [3])])
    assert rows.tick.tolist() == [0, 0, 2]
    tr = tracks_window(np.array([0.1, 0.2, 0.3]), rows)
    assert tr.actor_ids.tolist() == ["q"] and tr.valid[:, 0].tolist() == [True, False, True]
    assert tr.xy_m[:, 0, 0].tolist() == [2.0, 0.0, 3.0]
    empty = tracks_window(np.zeros(0), TrackRows.from_frames([]))
    empty.validate()
    assert empty.num_actors == 0 and empty.num_ticks == 0
    with pytest.raises(ValueError, match="outside 0..1"):
        tracks_window(np.array([0.1, 0.2]), rows)
