"""The degraded oracle (predictor/baselines/degraded_oracle.py) on synthetic contexts and truths."""

import dataclasses

import numpy as np
import pytest

from predictor.baselines.degraded_oracle import (Degradation, DegradedOracle,
                                                 make_degraded_oracle, parse_degradation)
from predictor.predictors import PredictorSpecError, make_predictors
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.types import DT_S, HORIZON, ActorType, PredictionContext, SignalStates, Tracks

T = 11
T_H = (np.arange(HORIZON) + 1) * DT_S  # (H,) s


def context(xy_now, t_now_s: float = 1.0, ids=None) -> PredictionContext:
    """K still actors at xy_now (K, 2), the current tick at t_now_s."""
    xy_now = np.asarray(xy_now, float)
    k = len(xy_now)
    ids = [f"a{i}" for i in range(k)] if ids is None else ids
    tracks = Tracks(
        actor_ids=np.array(ids, dtype=object), actor_type=np.full(k, ActorType.PEDESTRIAN, np.int8),
        length_m=np.full(k, 0.5), width_m=np.full(k, 0.5),
        t_s=t_now_s + (np.arange(T) - T + 1) * DT_S, valid=np.ones((T, k), bool),
        xy_m=np.repeat(xy_now[None], T, 0), vel_mps=np.zeros((T, k, 2)),
        acc_mps2=np.zeros((T, k, 2)), heading_rad=np.zeros((T, k)),
        heading_rate_rps=np.zeros((T, k)))
    tracks.validate()
    return PredictionContext(HDMap({}, Centerlines.from_list([], []), StopLines.empty()), tracks,
                             SignalStates.empty())


@dataclasses.dataclass(frozen=True)
class Walk:
    """Truth: actor i walks at velocity vel[i] (m/s) from xy0[i] at t = 0; known to the oracle."""

    xy0: np.ndarray
    vel: np.ndarray

    def at(self, t_s) -> np.ndarray:  # (K, len(t), 2)
        return self.xy0[:, None] + self.vel[:, None] * np.asarray(t_s)[None, :, None]

    def future_xy(self, ctx, ids):
        t_now = float(ctx.tracks.t_s[-1])
        k = [int(a[1:]) for a in ids]
        return self.at(t_now + T_H)[k], np.ones((len(ids), HORIZON), bool)


WALK = Walk(np.array([[0.0, 0.0], [10.0, 5.0], [-4.0, 2.0]]),
            np.array([[1.0, 0.0], [0.0, 1.5], [-0.5, 0.5]]))


def walk_context(t_now_s: float) -> PredictionContext:
    return context(WALK.at([t_now_s])[:, 0], t_now_s)


def bound(**degradation) -> DegradedOracle:
    return DegradedOracle(Degradation(**degradation), seed=3).with_truth(WALK)


def test_undegraded_is_the_oracle():
    ctx = walk_context(2.0)
    out = bound().predict(ctx, ["a2", "a0"])
    np.testing.assert_array_equal(out, WALK.at(2.0 + T_H)[[2, 0]])


def test_noise_grows_with_the_horizon_and_repeats_with_the_seed():
    k_mps, ctx, ids = 0.5, walk_context(2.0), ["a0", "a1", "a2"]
    truth = WALK.at(2.0 + T_H)
    p = bound(noise_k_mps=k_mps)
    err = np.concatenate([p.predict(ctx, ids) - truth for _ in range(400)])  # (1200, H, 2)
    sd = err.std(axis=0).mean(axis=-1)  # (H,) per axis
    np.testing.assert_allclose(sd / T_H, k_mps, rtol=0.06)  # sigma(t) = k t
    ratio = err / T_H[None, :, None]  # a velocity error: the same for every step of a path
    np.testing.assert_allclose(ratio, np.repeat(ratio[:, :1], HORIZON, 1), atol=1e-9)
    a, b = bound(noise_k_mps=k_mps), bound(noise_k_mps=k_mps)
    assert a.predict(ctx, ids).tobytes() == b.predict(ctx, ids).tobytes()
    other = DegradedOracle(Degradation(noise_k_mps=k_mps), seed=4).with_truth(WALK)
    assert not np.array_equal(a.predict(ctx, ids), other.predict(ctx, ids))


def test_heading_error_rotates_the_displacement_counter_clockwise():
    ctx = walk_context(1.0)
    out = bound(heading_deg=90.0).predict(ctx, ["a0", "a1"])
    now = WALK.at([1.0])[:2, 0]
    rel = WALK.vel[:2, None] * T_H[None, :, None]  # the true displacement
    want = now[:, None] + np.stack([-rel[..., 1], rel[..., 0]], -1)  # (x, y) -> (-y, x)
    np.testing.assert_allclose(out, want, atol=1e-12)
    d15 = bound(heading_deg=15.0).predict(ctx, ["a0"])[0, -1] - now[0]
    assert np.degrees(np.arctan2(d15[1], d15[0])) == pytest.approx(15.0)
    assert np.linalg.norm(d15) == pytest.approx(np.linalg.norm(rel[0, -1]))


def test_latency_returns_the_answer_of_latency_s_ago_as_if_made_now():
    p, ids = bound(latency_s=0.3), ["a0", "a1"]
    outs = [p.predict(walk_context(1.0 + i * DT_S), ids) for i in range(6)]
    np.testing.assert_allclose(outs[5], WALK.at(1.2 + T_H)[:2])  # made at 1.2 s, read at 1.5 s
    np.testing.assert_allclose(outs[2], WALK.at(1.0 + T_H)[:2])  # too early: the oldest answer
    assert p.stale_short == 2 * 3  # calls 0-2 for both actors
    err = outs[5] - WALK.at(1.5 + T_H)[:2]
    np.testing.assert_allclose(err, np.repeat(-0.3 * WALK.vel[:2, None], HORIZON, 1), atol=1e-12)
    slow = bound(latency_s=1.0)  # called at 2 Hz: the latest answer at or before t - 1 s
    got = [slow.predict(walk_context(1.0 + i * 0.5), ids) for i in range(5)]
    np.testing.assert_allclose(got[4], WALK.at(2.0 + T_H)[:2])  # t = 3.0 s: the answer of 2.0 s
    np.testing.assert_allclose(got[3], WALK.at(1.5 + T_H)[:2])


def test_dropped_actors_stand_still_and_the_choice_is_fixed_per_actor():
    ids = [f"a{i}" for i in range(3)]
    many = [f"p{i}" for i in range(2000)]
    ctx_many = context(np.zeros((2000, 2)), 1.0, many)

    class Still:
        def future_xy(self, ctx, ids):
            return np.ones((len(ids), HORIZON, 2)), np.ones((len(ids), HORIZON), bool)

    p = DegradedOracle(Degradation(drop_frac=0.3), seed=1).with_truth(Still())
    out = p.predict(ctx_many, many)
    dropped = (out == 0).all(axis=(1, 2))
    assert 0.26 < dropped.mean() < 0.34
    assert set(np.array(many)[dropped]) == p.dropped
    again = DegradedOracle(Degradation(drop_frac=0.3), seed=1).with_truth(Still())
    assert again.predict(ctx_many, many[::-1]).tobytes() == out[::-1].tobytes()  # per actor
    none = bound(drop_frac=0.0).predict(walk_context(1.0), ids)
    np.testing.assert_array_equal(none, WALK.at(1.0 + T_H))
    every = bound(drop_frac=1.0).predict(walk_context(1.0), ids)
    np.testing.assert_array_equal(every, np.repeat(WALK.at([1.0]), HORIZON, 1))


def test_spec_through_the_factory_table_binds_the_truth():
    (p,) = make_predictors(["n@degraded_oracle=noise:0.5,heading:15,seed:7"], truth=WALK).values()
    assert p.is_bound and p.seed == 7
    assert p.degradation == Degradation(noise_k_mps=0.5, heading_deg=15.0)
    with pytest.raises(RuntimeError, match="not bound"):
        make_degraded_oracle("drop:0.1").predict(walk_context(1.0), ["a0"])


@pytest.mark.parametrize("arg, match", [
    ("noise", "KIND:VALUE"), ("speed:1", "KIND:VALUE"), ("noise:x", "not a number"),
    ("noise:1,noise:2", "twice"), ("drop:1.5", r"\[0, 1\]"), ("latency:-1", ">= 0"),
    ("seed:1.5", "integer"), ("noise:nan", "finite"), ("noise_tau:2", "needs noise_k_mps")])
def test_bad_args_are_one_line_errors(arg, match):
    with pytest.raises(PredictorSpecError, match=match) as e:
        parse_degradation(arg)
    assert "\n" not in str(e.value) and arg in str(e.value)


def test_no_arg_is_refused():
    with pytest.raises(PredictorSpecError, match="needs an ARG"):
        make_predictors(["degraded_oracle"])


def test_persistent_noise_keeps_each_actors_error_and_its_size():
    k_mps, tau_s, ids = 0.5, 2.0, ["a0", "a1", "a2"]
    p = bound(noise_k_mps=k_mps, noise_tau_s=tau_s)
    errs = []
    for i in range(3000):  # calls every 0.1 s
        t = 1.0 + i * DT_S
        errs.append((p.predict(walk_context(t), ids) - WALK.at(t + T_H))[:, -1] / T_H[-1])
    e = np.array(errs)  # (calls, K, 2) velocity errors
    np.testing.assert_allclose(e.std(axis=0).mean(), k_mps, rtol=0.15)  # stationary sd k
    lag = int(round(tau_s / DT_S))  # correlation exp(-1) one tau apart, ~1 a tick apart
    x = e - e.mean(axis=0)
    corr = lambda h: float((x[h:] * x[:-h]).mean() / (x * x).mean())
    assert corr(1) > 0.9 and abs(corr(lag) - np.exp(-1.0)) < 0.12
    fresh = bound(noise_k_mps=k_mps)  # tau 0: a new draw every call, from the seeded stream
    ctx = walk_context(2.0)
    rng = np.random.default_rng(3)  # bound()'s seed: the first call's draws, by hand
    for _ in range(2):
        want = WALK.at(2.0 + T_H)[:3] + rng.normal(0.0, k_mps, size=(3, 1, 2)) * T_H[None, :, None]
        np.testing.assert_allclose(fresh.predict(ctx, ids), want, rtol=0, atol=1e-12)
    assert parse_degradation("noise:0.5,noise_tau:2")[0] == Degradation(0.5, noise_tau_s=2.0)
