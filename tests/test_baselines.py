"""Constant velocity, UKF rollout, oracle and the predictor registry."""

import numpy as np
import pytest

from predictor import predictors as registry
from predictor.baselines import (ConstantVelocityPredictor, OraclePredictor,
                                 UKFRolloutPredictor)
from predictor.baselines.oracle import ShardFuture, bind_truth
from predictor.baselines.ukf_rollout import NO_DECAY, PURE_MODEL, UKFRolloutConfig
from predictor.predictors import (PredictorSpecError, list_predictors, make_predictor,
                                register_predictor)
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.types import HORIZON, ActorType, PredictionContext, SignalStates, Tracks

T = 11


def make_context(xy_now, heading, speed, accel=None, yaw_rate=None, valid_now=None):
    """A context of K actors whose only informative tick is the current one (index -1)."""
    xy_now = np.asarray(xy_now, float)
    k = len(xy_now)
    heading = np.asarray(heading, float)
    speed = np.asarray(speed, float)
    accel = np.zeros(k) if accel is None else np.asarray(accel, float)
    yaw_rate = np.zeros(k) if yaw_rate is None else np.asarray(yaw_rate, float)
    fwd = np.stack([np.cos(heading), np.sin(heading)], 1)
    left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
    valid = np.ones((T, k), bool)
    if valid_now is not None:
        valid[-1] = valid_now

    def tile(a):
        return np.repeat(np.asarray(a, float)[None], T, axis=0)

    tracks = Tracks(
        actor_ids=np.array([f"a{i}" for i in range(k)], dtype=object),
        actor_type=np.full(k, ActorType.PEDESTRIAN, np.int8),
        length_m=np.full(k, 0.5), width_m=np.full(k, 0.5), t_s=np.arange(T) * 0.1,
        valid=valid, xy_m=tile(xy_now), vel_mps=tile(speed[:, None] * fwd),
        acc_mps2=tile(accel[:, None] * fwd + (speed * yaw_rate)[:, None] * left),
        heading_rad=tile(heading), heading_rate_rps=tile(yaw_rate))
    tracks.validate()
    hdmap = HDMap({}, Centerlines.from_list([], []), StopLines.empty())
    return PredictionContext(hdmap, tracks, SignalStates.empty())


def test_cv_exact_on_straight_constant_speed():
    ctx = make_context([[1.0, 2.0], [-3.0, 0.5]], heading=[0.3, -2.0], speed=[1.5, 4.0])
    p = ConstantVelocityPredictor()
    out = p.predict(ctx, ["a1", "a0"])
    assert out.shape == (2, HORIZON, 2) and out.dtype == np.float64
    t = (np.arange(HORIZON) + 1) * 0.1
    want0 = np.array([1.0, 2.0]) + 1.5 * t[:, None] * [np.cos(0.3), np.sin(0.3)]
    want1 = np.array([-3.0, 0.5]) + 4.0 * t[:, None] * [np.cos(-2.0), np.sin(-2.0)]
    np.testing.assert_allclose(out[1], want0, atol=1e-12)
    np.testing.assert_allclose(out[0], want1, atol=1e-12)
    assert p.last_latency_s >= 0.0


def test_predictors_reject_untracked_and_unknown_ids():
    ctx = make_context([[0, 0], [1, 1]], [0, 0], [1, 1], valid_now=[True, False])
    for p in (ConstantVelocityPredictor(), UKFRolloutPredictor()):
        with pytest.raises(ValueError, match="a1"):
            p.predict(ctx, ["a0", "a1"])
        with pytest.raises(KeyError):
            p.predict(ctx, ["nope"])


@pytest.mark.parametrize("heading, speed, yaw_rate, config", [
    (0.4, 1.3, 0.25, NO_DECAY),  # 1.5 rad over 6 s, within every limit: rolled exactly
    (-2.9, 6.0, -0.4, PURE_MODEL)])
def test_ukf_rollout_exact_on_constant_turn(heading, speed, yaw_rate, config):
    x0 = np.array([5.0, -7.0])
    ctx = make_context([x0], [heading], [speed], yaw_rate=[yaw_rate])
    pred = UKFRolloutPredictor(config)
    out = pred.predict(ctx, ["a0"])[0]
    t = (np.arange(HORIZON) + 1) * 0.1
    h = heading + yaw_rate * t
    r = speed / yaw_rate
    want = np.stack([x0[0] + r * (np.sin(h) - np.sin(heading)),
                     x0[1] - r * (np.cos(h) - np.cos(heading))], axis=1)
    np.testing.assert_allclose(out, want, atol=1e-6)


def test_ukf_rollout_constant_accel_straight_and_stop_at_zero_speed():
    ctx = make_context([[0.0, 0.0], [0.0, 0.0]], [0.0, 0.0], [1.0, 1.0], accel=[0.2, -0.5])
    t = (np.arange(HORIZON) + 1) * 0.1
    pure = UKFRolloutPredictor(PURE_MODEL).predict(ctx, ["a0", "a1"])
    np.testing.assert_allclose(pure[0, :, 0], 1.0 * t + 0.1 * t ** 2, atol=1e-9)
    np.testing.assert_allclose(pure[1, :, 0], 1.0 * t - 0.25 * t ** 2, atol=1e-9)  # reverses
    stop = UKFRolloutPredictor(NO_DECAY).predict(ctx, ["a0", "a1"])
    np.testing.assert_allclose(stop[0], pure[0])  # reaches 2.2 m/s < the pedestrian top speed
    np.testing.assert_allclose(stop[1, :20, 0], pure[1, :20, 0], atol=1e-9)  # before v = 0 at 2 s
    np.testing.assert_allclose(stop[1, 20:, 0], 1.0, atol=1e-9)  # stopped where v reached 0
    np.testing.assert_allclose(stop[:, :, 1], 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        UKFRolloutConfig(horizon=0)


def test_ukf_rollout_physical_limits_per_type():
    """Accel clipped to the type's bound, speed capped at its top speed, the turn ends at 90 deg,
    and the tracker's model (not constant velocity) is what runs in between."""
    from predictor.baselines.ukf_rollout import LIMITS

    ped = LIMITS[ActorType.PEDESTRIAN]
    t = (np.arange(HORIZON) + 1) * 0.1
    # accel 5 m/s^2 from 1 m/s: clipped to 1.5 m/s^2, capped at 2.5 m/s after 1 s
    ctx = make_context([[0.0, 0.0]], [0.0], [1.0], accel=[5.0])
    out = UKFRolloutPredictor(NO_DECAY).predict(ctx, ["a0"])[0]
    speed = np.diff(np.concatenate([[0.0], out[:, 0]])) / 0.1
    np.testing.assert_allclose(speed[:10], 1.0 + ped.max_accel_mps2 * (t[:10] - 0.05), atol=1e-9)
    assert np.all(speed[10] <= ped.max_speed_mps + ped.max_accel_mps2 * 0.1 + 1e-9)
    np.testing.assert_allclose(speed[11:], ped.max_speed_mps, atol=1e-9)  # capped in step 10
    # yaw rate 0.5 rad/s: turns until the heading is 90 deg off, then goes straight (no circle)
    ctx = make_context([[0.0, 0.0]], [0.0], [1.0], yaw_rate=[0.5])
    out = UKFRolloutPredictor(NO_DECAY).predict(ctx, ["a0"])[0]
    pure = UKFRolloutPredictor(PURE_MODEL).predict(ctx, ["a0"])[0]
    turn_end = int(np.ceil((np.pi / 2) / 0.5 / 0.1)) - 1  # first step at >= 90 deg
    np.testing.assert_allclose(out[: turn_end + 1], pure[: turn_end + 1], atol=1e-9)
    step = np.diff(out[turn_end:], axis=0)
    np.testing.assert_allclose(step / np.linalg.norm(step, axis=1)[:, None],
                               np.tile([[np.cos(0.5 * t[turn_end]), np.sin(0.5 * t[turn_end])]],
                                       (len(step), 1)), atol=1e-9)
    assert np.abs(pure[-1, 0]) < 1.5 and out[-1, 1] > 4.0  # the pure model curls back, ours not


def test_ukf_rollout_decay_zero_is_constant_velocity_and_inf_is_the_plain_model():
    from predictor.baselines.ukf_rollout import TypeDecay

    ctx = make_context([[1.0, 2.0]], [0.7], [1.2], accel=[0.4], yaw_rate=[0.3])
    t = (np.arange(HORIZON) + 1) * 0.1
    zero = UKFRolloutPredictor(UKFRolloutConfig(decay=TypeDecay(0.0, 0.0))).predict(ctx, ["a0"])
    want = np.array([1.0, 2.0]) + 1.2 * t[:, None] * np.array([np.cos(0.7), np.sin(0.7)])
    np.testing.assert_allclose(zero[0], want, atol=1e-9)
    inf = UKFRolloutPredictor(UKFRolloutConfig(decay=TypeDecay(np.inf, np.inf)))
    np.testing.assert_array_equal(inf.predict(ctx, ["a0"]),
                                  UKFRolloutPredictor(NO_DECAY).predict(ctx, ["a0"]))


def test_ukf_rollout_decay_fades_the_acceleration_step_by_step():
    """Straight line: step h uses a0 exp(-(h+1) dt / tau), integrated as the CTRA model does
    (x += v dt + a dt^2 / 2, v += a dt)."""
    from predictor.baselines.ukf_rollout import TypeDecay

    ctx = make_context([[0.0, 0.0]], [0.0], [1.0], accel=[0.8])
    out = UKFRolloutPredictor(UKFRolloutConfig(decay=TypeDecay(1.5, np.inf))).predict(ctx, ["a0"])
    x, v, want = 0.0, 1.0, []
    for h in range(HORIZON):
        a = 0.8 * np.exp(-(h + 1) * 0.1 / 1.5)
        x, v = x + v * 0.1 + 0.5 * a * 0.01, v + a * 0.1
        want.append(x)
    np.testing.assert_allclose(out[0, :, 0], want, atol=1e-9)
    np.testing.assert_allclose(out[0, :, 1], 0.0, atol=1e-12)
    with pytest.raises(ValueError):
        TypeDecay(-1.0, 0.0)
    with pytest.raises(ValueError):
        TypeDecay(float("nan"), 0.0)


def test_ukf_decay_in_code_is_the_committed_fit():
    """ukf_rollout.DECAY equals docs/results/ukf_fit.json, the fit on validation shards."""
    import json
    from pathlib import Path

    from predictor.baselines.ukf_rollout import DECAY

    fit = json.loads((Path(__file__).parent.parent / "docs/results/ukf_fit.json").read_text())
    for t in (ActorType.PEDESTRIAN, ActorType.BICYCLE):
        best = fit["fit"][t.name.lower()]["best"]
        assert (DECAY[t].accel_tau_s, DECAY[t].yaw_rate_tau_s) == tuple(
            float(best[k]) for k in ("accel_tau_s", "yaw_rate_tau_s"))


class DictFuture:
    """A FutureSource over {id: ((H, 2) xy, (H,) valid)}."""

    def __init__(self, truth):
        self.truth = truth
        self.calls = 0

    def future_xy(self, context, actor_ids):
        self.calls += 1
        return (np.stack([self.truth[a][0] for a in actor_ids]).reshape(-1, HORIZON, 2),
                np.stack([self.truth[a][1] for a in actor_ids]).reshape(-1, HORIZON))


def test_oracle_returns_the_truth_it_is_bound_to():
    ctx = make_context([[0, 0], [1, 1]], [0, 0], [1, 1])
    ok = np.ones(HORIZON, bool)
    truth = {"a0": (np.full((HORIZON, 2), 3.0), ok),
             "a1": (np.arange(HORIZON * 2.0).reshape(HORIZON, 2), ok)}
    unbound = make_predictor("oracle")
    with pytest.raises(RuntimeError, match="with_truth"):
        unbound.predict(ctx, ["a0"])
    bound = unbound.with_truth(DictFuture(truth))
    assert not unbound.is_bound and bound.is_bound
    np.testing.assert_array_equal(bound.predict(ctx, ["a1", "a0"]),
                                  np.stack([truth["a1"][0], truth["a0"][0]]))
    assert bound.fill_fraction == 0.0 and unbound.fill_fraction == 0.0
    with pytest.raises(TypeError, match="future_xy"):
        unbound.with_truth(lambda c, ids: None)


def test_oracle_holds_the_last_position_and_counts_the_fill():
    ctx = make_context([[5.0, 6.0], [1.0, 1.0]], [0, 0], [1, 1])
    xy = np.arange(HORIZON * 2.0).reshape(HORIZON, 2)
    gap = np.ones(HORIZON, bool)
    gap[10:20] = False   # 10 steps missing in the middle
    gap[50:] = False     # and the last 10 (the actor left)
    none = np.zeros(HORIZON, bool)
    oracle = OraclePredictor().with_truth(DictFuture({"a0": (xy, gap), "a1": (xy, none)}))
    out = oracle.predict(ctx, ["a0", "a1"])
    np.testing.assert_array_equal(out[0, :10], xy[:10])
    np.testing.assert_array_equal(out[0, 10:20], np.repeat(xy[9:10], 10, axis=0))
    np.testing.assert_array_equal(out[0, 20:50], xy[20:50])
    np.testing.assert_array_equal(out[0, 50:], np.repeat(xy[49:50], 10, axis=0))
    np.testing.assert_array_equal(out[1], np.full((HORIZON, 2), 1.0))  # held at the track now
    assert oracle.fill_fraction == pytest.approx((20 + HORIZON) / (2 * HORIZON))
    oracle.predict(ctx, ["a0"])
    assert oracle.fill_fraction == pytest.approx((20 + HORIZON + 20) / (3 * HORIZON))
    assert oracle.with_truth(DictFuture({})).fill_fraction == 0.0  # a new binding starts afresh


def test_oracle_rejects_bad_ids_and_bad_sources():
    ctx = make_context([[0, 0], [1, 1]], [0, 0], [1, 1], valid_now=[True, False])
    ok = (np.zeros((HORIZON, 2)), np.ones(HORIZON, bool))
    oracle = OraclePredictor().with_truth(DictFuture({"a0": ok, "a1": ok}))
    with pytest.raises(ValueError, match="a1"):
        oracle.predict(ctx, ["a0", "a1"])
    with pytest.raises(KeyError):
        oracle.predict(ctx, ["nope"])

    class Short:
        def future_xy(self, context, ids):
            return np.zeros((len(ids), 5, 2)), np.ones((len(ids), 5), bool)

    with pytest.raises(ValueError, match="shape"):
        OraclePredictor().with_truth(Short()).predict(ctx, ["a0"])


def test_bind_truth_binds_only_oracles_and_shard_future_reads_the_frame():
    seen = []

    class FakeShard:
        def future(self, frame, ids):
            seen.append((frame, list(ids)))
            return np.full((len(ids), HORIZON, 2), float(frame)), np.ones((len(ids), HORIZON), bool)

    cv = ConstantVelocityPredictor()
    bound = bind_truth({"cv": cv, "oracle": make_predictor("oracle")}, ShardFuture(FakeShard(), 7))
    assert bound["cv"] is cv and bound["oracle"].is_bound
    ctx = make_context([[0, 0]], [0], [1])
    np.testing.assert_array_equal(bound["oracle"].predict(ctx, ["a0"]),
                                  np.full((1, HORIZON, 2), 7.0))
    assert seen == [(7, ["a0"])]


def test_registry_builtins_and_errors(tmp_path):
    names = list_predictors()
    for name in ("cv", "ukf", "oracle", "social_lstm"):
        assert name in names
    assert make_predictor("cv").name == "cv"
    ukf = make_predictor(" ukf ")  # the spec is stripped
    assert type(ukf) is UKFRolloutPredictor and ukf.name == "ukf"
    with pytest.raises(PredictorSpecError, match=r"unknown predictor 'nope' \(valid: .*cv.*ukf"):
        make_predictor("nope")
    with pytest.raises(PredictorSpecError, match="needs a path"):
        make_predictor("social_lstm")
    with pytest.raises(PredictorSpecError, match="does not exist"):
        make_predictor(f"social_lstm={tmp_path / 'missing'}")
    with pytest.raises(PredictorSpecError, match="takes no path"):
        make_predictor(f"cv={tmp_path}")
    with pytest.raises(PredictorSpecError, match="empty PATH"):
        make_predictor("social_lstm=")
    with pytest.raises(PredictorSpecError, match="no Social-LSTM checkpoint"):
        make_predictor(f"social_lstm={tmp_path}")  # exists, but holds no model.pt
    assert "\n" not in str(PredictorSpecError("x"))


def test_register_predictor_rejects_duplicates(monkeypatch):
    monkeypatch.setattr(registry, "_REGISTERED", dict(registry._REGISTERED))
    register_predictor("_test_dummy")(lambda arg: ConstantVelocityPredictor())
    assert "_test_dummy" in list_predictors()
    with pytest.raises(ValueError, match="already registered"):
        register_predictor("_test_dummy")(lambda arg: ConstantVelocityPredictor())
    with pytest.raises(ValueError, match="already registered"):
        register_predictor("cv")(lambda arg: ConstantVelocityPredictor())
    with pytest.raises(ValueError):
        register_predictor("a=b")
