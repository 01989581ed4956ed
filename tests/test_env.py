"""The closed-loop env on the real default scenario (SUMO): env_checker, reset determinism and
seeding, the ego route, the observation and info values, collision bookkeeping and the
prediction context (against a shard of the same run)."""

import dataclasses

import numpy as np
import pytest

from sim.dataset import Shard, ShardWriter
from sim.closed_loop.env import QUICK_ENV, EnvConfig, VRUHarnessEnv
from tests.determinism import check_env_determinism
from sim.closed_loop.safety import vru_safety
from sim.geometry import to_world_frame
from sim.types import HISTORY, ActorStates, ActorType, Tracks

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


@pytest.fixture(scope="module")
def env():
    e = VRUHarnessEnv(QUICK_ENV)
    yield e
    e.close()


def test_check_env_passes(env):
    from gymnasium.utils.env_checker import check_env

    check_env(env, skip_render_check=True)


def test_reset_seed_is_deterministic(env):
    check_env_determinism(env, seed=3, steps=30)


def test_route_passes_signalised_crossings(env):
    r = env.route
    assert r.signalised_junctions >= 2 and r.crossing_s_m.size >= 2
    assert r.length_m > 200 and np.all(np.diff(r.s_m) > 0)
    from sim.closed_loop.ego import pick_ego_route

    assert pick_ego_route(env.net_file).edges == r.edges  # deterministic


def test_step_moves_ego_and_exposes_context(env):
    obs, info = env.reset(seed=1)
    assert env.observation_space.contains(obs)
    s0, seen = env.ego.s_m, 0
    for _ in range(30):
        s_before = env.ego.s_m
        obs, reward, term, trunc, info = env.step(np.array([2.0], np.float32))
        assert reward == pytest.approx((env.ego.s_m - s_before) / 10.0)  # no VRU hit
        seen += _check_obs(env, obs)
    assert env.ego.s_m - s0 > 3.0 and env.ego.speed_mps == pytest.approx(6.0, abs=0.3)
    ctx = env.prediction_context()
    ctx.validate()
    assert ctx.tracks.num_ticks == HISTORY + 1 and ctx.tracks.valid_now.all()
    assert ActorType.EGO in set(ctx.tracks.actor_type.tolist())
    assert np.allclose(np.diff(ctx.tracks.t_s), 0.1) and ctx.tracks.t_now_s == env.t_s
    _check_info(env, info)
    while not seen and not (term or trunc):  # drive on until an actor is in observation range
        obs, reward, term, trunc, info = env.step(np.array([0.5], np.float32))
        seen += _check_obs(env, obs)
    assert seen > 0


def _check_info(env, info):
    """Every info value against what it says it is, recomputed from the env's ground truth."""
    assert (info["t_s"], info["frame"]) == (env.t_s, env.frame)
    assert info["ego_s_m"] == env.ego.s_m and info["ego_speed_mps"] == env.ego.speed_mps
    assert info["ego_accel_mps2"] == pytest.approx(2.0, abs=0.3)  # accelerating, below the limit
    assert info["route_length_m"] == env.route.length_m
    assert info["vru_collisions"] == [] and info["other_collisions"] == []
    vru = env.tick.actors.select(env.tick.actors.is_vru)
    assert vru.num > 0
    gap, ttc = vru_safety(env.ego, vru)
    assert info["min_vru_gap_m"] == gap.min() and info["min_vru_ttc_s"] == ttc.min()
    far = np.linalg.norm(vru.xy_m - env.ego.xy_m, axis=1) - env.ego.length_m / 2 - vru.width_m
    assert np.all(gap >= far - 1e-9)  # a gap is never shorter than centre distance - radii
    conflict = (gap <= env.config.conflict_dist_m) | (ttc < env.config.conflict_ttc_s)
    assert info["conflict_ids"] == list(vru.actor_ids[conflict])


def _check_obs(env, obs) -> int:
    """Ego features and the K nearest tracked actors, mapped back to the world frame; returns
    the number of actors in the observation."""
    ego, cfg = env.ego, env.config
    assert obs["ego"][0] == np.float32(ego.speed_mps)
    assert obs["ego"][2] == np.float32(env.route.length_m - ego.s_m)
    assert obs["ego"][3] == np.float32(env.route.speed_limit_at(ego.s_m))
    trk = env.tracked
    others = np.flatnonzero(trk.trk_valid & (trk.actor_type != ActorType.EGO))
    dist = np.linalg.norm(trk.xy_m[others] - ego.xy_m, axis=1)
    n = int(min(cfg.k_nearest, (dist <= cfg.obs_radius_m).sum()))
    assert obs["mask"].tolist() == [1] * n + [0] * (cfg.k_nearest - n)
    rows = others[np.argsort(dist, kind="stable")[:n]]
    feats = obs["actors"][:n].astype(np.float64)
    back = to_world_frame(feats[None, :, 0:2], ego.xy_m[None], [ego.heading_rad])[0]
    assert np.allclose(back, trk.xy_m[rows], atol=1e-3)  # float32 features
    speed = np.linalg.norm(trk.vel_mps[rows], axis=1)
    assert np.allclose(np.linalg.norm(feats[:, 2:4], axis=1), speed, atol=1e-4)
    assert feats[:, 5].tolist() == trk.actor_type[rows].tolist()
    assert np.allclose(feats[:, 6:8], np.stack([trk.length_m[rows], trk.width_m[rows]], 1))
    assert np.all(np.abs(feats[:, 4]) <= np.pi)
    assert not obs["actors"][n:].any()
    return n


def test_context_is_the_context_of_a_shard_of_the_same_run(env, tmp_path):
    """Record the env's ticks with the shard writer, read the shard back: Shard.context(frame)
    and env.prediction_context() at that frame agree field by field (shard float32 columns
    exactly as the env's float64 values rounded to float32)."""
    env.reset(seed=2)
    writer, contexts = ShardWriter(), {}
    first = env.frame + 1
    for k in range(40):
        env.step(np.array([1.0 if k < 25 else -2.0], np.float32))
        writer.add_tick(env.frame, env.t_s, env.tick.actors, env.tracked, env.tick.signals)
        if env.frame - first >= HISTORY:  # the whole window is in the shard
            contexts[env.frame] = env.prediction_context()
    shard = Shard.open(writer.write(tmp_path, "env_s002", env.hdmap, {"scenario": "urban_grid",
                                                                      "seed": 2}))
    f32 = {"length_m", "width_m", "vel_mps", "acc_mps2", "heading_rad", "heading_rate_rps"}
    assert len(contexts) == 30
    assert any((~c.tracks.valid).any() for c in contexts.values())  # tracking gaps are compared
    for frame, want in contexts.items():
        got = shard.context(frame)
        got.validate()
        assert got.signals.as_dict() == want.signals.as_dict()
        assert want.tracks.num_actors >= 5
        for f in dataclasses.fields(Tracks):
            a, b = getattr(got.tracks, f.name), getattr(want.tracks, f.name)
            assert a.dtype == b.dtype and a.shape == b.shape, (frame, f.name)
            if f.name == "t_s":
                assert np.allclose(a, b, rtol=0, atol=1e-9), frame
            elif f.name in f32:
                assert np.array_equal(a, b.astype(np.float32).astype(np.float64)), (frame, f.name)
            else:
                assert np.array_equal(a, b), (frame, f.name)


def test_reset_without_seed_continues_the_rng_stream(env):
    env.reset(seed=5)
    assert env.sim_seed == 5
    env.reset()
    drawn = env.sim_seed
    assert drawn != 5
    env.reset(seed=5)
    env.reset()
    assert env.sim_seed == drawn  # the stream seeded by 5, continued
    env.reset()
    assert env.sim_seed not in (5, drawn)


def test_vru_safety_gap_and_ttc():
    from sim.closed_loop.env import EgoState

    ego = EgoState(np.zeros(2), 0.0, 10.0, 0.0, 0.0, 5.0, 1.8)
    # pedestrian 20 m ahead standing in the path: gap 20 - 2.5 - 0.3, ttc ~ (20 - 1.6 - 0.9 - 0.3)/10
    ids = np.array(["p", "q"], object)
    actors = ActorStates(ids, np.array([0, 0], np.int8), np.array([[20.0, 0.0], [0.0, 5.0]]),
                         np.zeros(2), np.zeros(2), np.full(2, 0.5), np.full(2, 0.6))
    gap, ttc = vru_safety(ego, actors)
    assert gap[0] == pytest.approx(17.2) and gap[1] == pytest.approx(5.0 - 0.9 - 0.3)
    assert ttc[0] == pytest.approx((20.0 - 1.6 - 0.9 - 0.3) / 10.0, abs=1e-6)
    assert np.isinf(ttc[1])



def test_ttc_conflicts_need_a_moving_ego_and_a_collision_course():
    from sim.closed_loop.env import EgoState
    from sim.closed_loop.safety import conflict_masks

    # p: 5 m ahead in the path; q: beside the path 1.2 m from the box, walking along it;
    # r: a bicycle 2 m behind the rear, riding at 4 m/s (the right hook's rider): no TTC
    # conflict behind an ego at 6 m/s (it pulls away), one behind an ego at 2 m/s
    ids = np.array(["p", "q", "r"], object)
    actors = ActorStates(ids, np.array([0, 0, 1], np.int8),
                         np.array([[7.5, 0.0], [0.0, 2.4], [-4.5, -0.5]]), np.zeros(3),
                         np.array([0.0, 1.0, 4.0]), np.array([0.5, 0.5, 1.8]),
                         np.array([0.6, 0.6, 0.65]))
    kw = dict(dist_m=1.5, ttc_bound_s=1.0, moving_mps=0.1)
    moving = EgoState(np.zeros(2), 0.0, 6.0, 0.0, 0.0, 5.0, 1.8)
    gap, ttc = vru_safety(moving, actors)
    proximity, ttc_conflict = conflict_masks(gap, ttc, moving.speed_mps, **kw)
    assert list(proximity) == [True, True, False] and list(ttc_conflict) == [True, False, False]
    slow = EgoState(np.zeros(2), 0.0, 2.0, 0.0, 0.0, 5.0, 1.8)  # turning slowly: the rider
    gap, ttc = vru_safety(slow, actors)  # closes in from behind at 2 m/s
    assert list(conflict_masks(gap, ttc, slow.speed_mps, **kw)[1]) == [False, False, True]
    standing = EgoState(np.zeros(2), 0.0, 0.0, 0.0, 0.0, 5.0, 1.8)
    gap, ttc = vru_safety(standing, actors)
    proximity, ttc_conflict = conflict_masks(gap, ttc, standing.speed_mps, **kw)
    assert ttc[2] < 1.0 and proximity[2]  # the rider closes in on the standing ego
    assert not ttc_conflict.any()  # but a standing ego has no TTC conflict


def test_config_validation():
    from sim.closed_loop.env import MAX_K_NEAREST

    with pytest.raises(ValueError, match="accel_min_mps2 < 0"):
        EnvConfig(accel_min_mps2=1.0)
    with pytest.raises(ValueError, match="moving_mps must be >= 0"):
        EnvConfig(moving_mps=-0.1)
    for k in (10**9, 0, True, 2.5):  # 10**9 used to be a 29.8 GiB MemoryError at reset
        with pytest.raises(ValueError, match=f"k_nearest must be in 1..{MAX_K_NEAREST}"):
            EnvConfig(k_nearest=k)
    assert EnvConfig(k_nearest=MAX_K_NEAREST).k_nearest == 1024


def test_reset_refuses_a_seed_outside_sumos_range_before_sumo(env):
    env.reset(seed=4)
    frame = env.frame
    for bad, needle in ((2**70, r"0\.\.2147483647 \(SUMO's seed range\), got 1180591620717411303424"),
                        (-1, "SUMO's seed range"), (2**31, "got 2147483648"),
                        (1.5, "must be an integer"), (True, "must be an integer")):
        with pytest.raises(ValueError, match=needle):
            env.reset(seed=bad)
    assert env.frame == frame  # refused before SUMO: the episode goes on
    env.step(np.array([0.0], np.float32))
    assert env.frame == frame + 1


def test_step_refuses_bad_actions_and_keeps_the_episode(env):
    env.reset(seed=1)
    frame = env.frame
    for bad, needle in (([np.nan], "finite"), (np.array([np.inf], np.float32), "finite"),
                        (np.zeros(2, np.float32), "shape"), (np.zeros((1, 1)), "shape"),
                        ("fast", "real number"), (np.array([1 + 2j]), "not complex128"),
                        (1 + 2j, "not complex128"), (True, "not bool"),
                        (np.array([True]), "not bool"), ([None], "not object")):
        with pytest.raises(ValueError, match=needle):
            env.step(bad)
    assert env.frame == frame  # nothing advanced
    env.step(np.array([1.0], np.float32))
    env.step(0.5)  # a scalar is one acceleration
    assert env.frame == frame + 2


def test_step_after_the_episode_ended_raises_until_reset(env):
    env.reset(seed=2)
    done = False
    while not done:
        _, _, term, trunc, _ = env.step(np.array([2.0], np.float32))
        done = term or trunc
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(np.array([0.0], np.float32))
    env.reset(seed=2)
    env.step(np.array([0.0], np.float32))


def test_step_before_reset_and_after_close_raise(env):
    env.close_world()  # libsumo: one simulation per process (the next reset of `env` restarts)
    e = VRUHarnessEnv(dataclasses.replace(QUICK_ENV, episode_s=2.0))
    with pytest.raises(RuntimeError, match="before reset"):
        e.step(np.array([0.0], np.float32))
    e.reset(seed=0)
    e.close()
    e.close()  # idempotent
    with pytest.raises(RuntimeError, match="after close"):
        e.step(np.array([0.0], np.float32))
    with pytest.raises(RuntimeError, match="closed"):
        e.reset(seed=0)


def _route_offsets_red_runners_s10() -> tuple[list, int]:
    from predictor.baselines.cv import ConstantVelocityPredictor
    from sim.closed_loop.planner import PredictivePlanner

    env = VRUHarnessEnv(EnvConfig(scenario="red_runners", episode_s=35.0, warmup_s=20.0))
    try:
        env.reset(seed=10)
        planner = PredictivePlanner(ConstantVelocityPredictor())
        offsets, waited, done = [], 0, False
        while not done:
            _, _, term, trunc, info = env.step(planner.act(env))
            done = term or trunc
            if env.ego is not None:
                offsets.append(abs(env.ego.route_offset_m))
                waited += env.ego.speed_mps < 0.1
    finally:
        env.close()
    return offsets, waited


def test_ego_keeps_its_route_lane_while_waiting_at_a_red_light(monkeypatch):
    """red_runners seed 10: with SUMO's default lane-change mode (1621) and the sublane model,
    the ego waiting at the red light drifted 1.8 m onto the next lane and then drove the
    junction off the route the planner checks its corridor on, into a pedestrian. With
    EGO_LANE_CHANGE_MODE it stays on its lane; EgoState.route_offset_m measures the drift."""
    import sim.closed_loop.env as env_module

    offsets, waited = _route_offsets_red_runners_s10()
    assert waited > 100  # the ego did wait at the light (>10 s) in this window
    assert max(offsets) < 0.3, max(offsets)
    monkeypatch.setattr(env_module, "EGO_LANE_CHANGE_MODE", 1621)  # SUMO's default
    offsets, _ = _route_offsets_red_runners_s10()
    assert max(offsets) > 1.5, max(offsets)
