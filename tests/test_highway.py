"""highway-env world: frame conversion, map conversion, 0.1 s ticks, episodes, shards, CLI."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys

import numpy as np
import pytest
import shapely

pytest.importorskip("highway_env")

from sim.world.highway import (HIGHWAY_DEFAULT, SUPPORTED_ENV_IDS, HighwayConfig,  # noqa: E402
                         HighwayWorld, check_env_id, check_highway_determinism, lane_id,
                         scenario_name, world_from_highway)
from sim.types import ActorType, DT_S, World, wrap_angle  # noqa: E402

NO_SPAWN = dataclasses.replace(HIGHWAY_DEFAULT, spawn_per_s=0.0)


def _heading_error(a, b) -> np.ndarray:
    return np.abs(wrap_angle(np.asarray(a) - np.asarray(b)))


def test_world_from_highway_flips_y_and_heading():
    xy, heading = world_from_highway(np.array([[3.0, 4.0], [-1.0, -2.0]]),
                                     np.array([math.pi / 2, 0.25]))
    np.testing.assert_allclose(xy, [[3.0, -4.0], [-1.0, 2.0]])
    np.testing.assert_allclose(heading, [-math.pi / 2, -0.25])
    _, back = world_from_highway(np.zeros(2), -math.pi)  # wrapped to (-pi, pi]
    assert float(back) == pytest.approx(math.pi)


def test_env_ids_and_scenario_names():
    assert scenario_name("intersection-v1") == "hwy_intersection-v1"
    assert check_env_id("highway-v0") == "highway-v0"
    with pytest.raises(ValueError, match=r"'parking-v0'.*supported: .*intersection-v1") as e:
        check_env_id("parking-v0")
    assert "\n" not in str(e.value)
    with pytest.raises(ValueError, match="seed"):
        HighwayWorld("highway-v0", seed=-1)


def test_config_rejects_rates_that_do_not_give_0_1_s_ticks():
    assert HighwayConfig(simulation_hz=30).substeps == 3
    for bad in (dict(simulation_hz=15), dict(simulation_hz=0), dict(spawn_per_s=-1.0),
                dict(curve_step_m=0.0)):
        with pytest.raises(ValueError, match="HighwayConfig"):
            HighwayConfig(**bad)


def test_vehicle_driving_down_the_screen_heads_south():
    """Lane o2 -> ir2 of the intersection runs +y in highway-env (down the screen): in our frame
    the vehicle heads -pi/2 and its y decreases by speed * 0.1 s per tick."""
    from highway_env.vehicle.behavior import IDMVehicle

    with HighwayWorld("intersection-v1", seed=0, config=NO_SPAWN) as world:
        road = world.road
        road.vehicles.clear()
        car = IDMVehicle.make_on_lane(road, ("o2", "ir2", 0), longitudinal=20.0, speed=5.0)
        car.target_speed = 5.0
        car.plan_route_to("o0")
        road.vehicles.append(car)
        ticks = [world.step().actors for _ in range(5)]
        line = world.hdmap.centerlines.line(
            list(world.hdmap.centerlines.lane_ids).index(lane_id(("o2", "ir2", 0))))
    assert all(a.num == 1 for a in ticks)
    y = np.array([a.xy_m[0, 1] for a in ticks])
    np.testing.assert_allclose(np.diff(y), -5.0 * DT_S, atol=0.02)
    np.testing.assert_allclose([a.xy_m[0, 0] for a in ticks], -2.0, atol=0.01)
    np.testing.assert_allclose([a.heading_rad[0] for a in ticks], -math.pi / 2, atol=1e-3)
    assert line[0, 1] > line[-1, 1] and np.allclose(line[:, 0], -2.0)  # the map agrees


def test_highway_map_lanes_flipped_and_directed():
    with HighwayWorld("highway-v0", seed=0) as world:
        hdmap = world.hdmap
    hdmap.validate()
    road, cl = hdmap.layer("road"), hdmap.centerlines
    assert road.num == cl.num == 4 and hdmap.stop_lines.num == 0
    assert all(hdmap.layer(n).num == 0 for n in hdmap.polygons if n != "road")
    for i in range(4):
        np.testing.assert_allclose(cl.line(i)[:, 1], -4.0 * i)  # highway-env lane i at y = +4 i
        assert shapely.Polygon(road.polygon(i)).area == pytest.approx(4.0 * 10000.0, rel=1e-6)
    _, heading = cl.segments()
    np.testing.assert_allclose(heading, 0.0, atol=1e-12)
    assert cl.allows_vehicle.all() and not cl.allows_bicycle.any()


def test_intersection_centrelines_follow_vehicle_headings():
    with HighwayWorld("intersection-v1", seed=1) as world:
        for _ in range(30):
            tick = world.step()
        cl = world.hdmap.centerlines
        index = {lid: i for i, lid in enumerate(cl.lane_ids)}
        checked = 0
        for v in world.road.vehicles:
            line = cl.line(index[lane_id(v.lane_index)])
            xy, heading = world_from_highway(v.position, v.heading)
            k = int(np.argmin(np.linalg.norm(line[:-1] - xy, axis=1)))
            d = line[k + 1] - line[k]
            assert _heading_error(math.atan2(d[1], d[0]), heading) < 0.35
            checked += 1
    assert cl.num == 20 and world.hdmap.layer("road").num == 20
    assert checked == tick.actors.num >= 5


@pytest.mark.parametrize("env_id", SUPPORTED_ENV_IDS)
def test_every_env_ticks_0_1_s_of_motion(env_id):
    with HighwayWorld(env_id, seed=0) as world:
        ticks = [world.step() for _ in range(4)]
        assert world.teleports == 0 and not world.is_finished()
        assert isinstance(world, World) and world.frame == 3 and world.t_s == ticks[-1].t_s
    assert [t.frame for t in ticks] == [0, 1, 2, 3]
    np.testing.assert_allclose([t.t_s for t in ticks], [0.1, 0.2, 0.3, 0.4])
    prev, now = ticks[-2].actors, ticks[-1].actors
    for tick in ticks:
        tick.actors.validate()
        assert (tick.actors.actor_type == int(ActorType.VEHICLE)).all()
        assert len(tick.signals.tls_id) == 0
        assert list(tick.actors.actor_ids) == sorted(tick.actors.actor_ids)
    assert now.num > 0 and (now.length_m > 0).all() and (now.width_m > 0).all()
    common, i, j = np.intersect1d(prev.actor_ids.astype(str), now.actor_ids.astype(str),
                                  return_indices=True)
    step_m = now.xy_m[j] - prev.xy_m[i]
    mean_speed = 0.5 * (now.speed_mps[j] + prev.speed_mps[i])
    np.testing.assert_allclose(np.linalg.norm(step_m, axis=1), np.abs(mean_speed) * DT_S,
                               atol=0.05)
    moving = mean_speed > 1.0  # travel direction = mid-tick heading + slip angle (< 0.25 rad)
    travel = np.arctan2(step_m[moving, 1], step_m[moving, 0])
    turn = wrap_angle(now.heading_rad[j] - prev.heading_rad[i])[moving]
    mid_heading = prev.heading_rad[i][moving] + 0.5 * turn
    assert (_heading_error(travel, mid_heading) < 0.25).all()


@pytest.mark.slow
def test_same_seed_same_world_other_seed_other_world():
    check_highway_determinism("intersection-v1", seed=3, ticks=40)
    with HighwayWorld("intersection-v1", seed=4) as world:
        other = [world.step().actors for _ in range(40)][-1]
    with HighwayWorld("intersection-v1", seed=3) as world:
        same = [world.step().actors for _ in range(40)][-1]
    assert other.num != same.num or not np.allclose(other.xy_m, same.xy_m)


def test_empty_world_starts_next_episode_with_fresh_ids():
    with HighwayWorld("roundabout-v0", seed=2) as world:
        first = world.step().actors
        world.road.vehicles.clear()
        second = world.step().actors
        assert world.episode == 1
    assert first.num > 0 and second.num > 0
    assert not set(first.actor_ids) & set(second.actor_ids)
    assert min(second.actor_ids) > max(first.actor_ids)


def test_crashed_and_departed_vehicles_leave_the_world():
    from highway_env.vehicle.behavior import IDMVehicle

    with HighwayWorld("highway-v0", seed=0) as world:
        road = world.road
        road.vehicles.clear()
        lead = IDMVehicle.make_on_lane(road, ("0", "1", 0), longitudinal=100.0, speed=0.0)
        hit = IDMVehicle.make_on_lane(road, ("0", "1", 0), longitudinal=97.0, speed=20.0)
        gone = IDMVehicle.make_on_lane(road, ("0", "1", 1), longitudinal=10004.0, speed=20.0)
        keep = IDMVehicle.make_on_lane(road, ("0", "1", 2), longitudinal=500.0, speed=20.0)
        road.vehicles.extend([lead, hit, gone, keep])
        actors = world.step().actors
        assert world.collisions == 2 and world.road.vehicles == [keep]
    assert actors.num == 1 and actors.xy_m[0, 1] == pytest.approx(-8.0, abs=0.01)


@pytest.mark.slow
def test_highway_shard_opens_and_rasterizes(tmp_path):
    raster = pytest.importorskip("predictor.raster")
    from sim.dataset import Shard
    from sim.generate import ShardJob, generate_shard, job_shard_name

    job = ShardJob("intersection-v1", 0, 12.0, tmp_path, backend="highway-env", progress=False)
    assert job_shard_name(job) == "hwy_intersection-v1_s000"
    summary = generate_shard(job)
    assert summary.ticks == 120 and set(summary.actors) == {"vehicle"}
    shard = Shard.open(tmp_path / summary.name)
    assert shard.meta["backend"] == "highway-env"
    assert shard.meta["scenario"] == "hwy_intersection-v1"
    assert shard.hdmap.centerlines.num == 20 and shard.hdmap.stop_lines.num == 0
    assert len(shard.samples((ActorType.PEDESTRIAN, ActorType.BICYCLE))) == 0
    samples = shard.samples((ActorType.VEHICLE,))
    assert len(samples) > 0
    frame, actor = int(samples["frame"][0]), samples["actor_id"][0]
    context = shard.context(frame)
    assert len(context.signals.tls_id) == 0
    batch = raster.Rasterizer(shard.hdmap, raster.PAPER).render(context.tracks, context.signals,
                                                                [actor])
    batch.validate()
    image = batch.images[0].transpose(1, 2, 0)  # (300, 300, 3)
    assert image.shape == (300, 300, 3)
    assert (image == raster.ROAD_RGB).all(axis=-1).sum() > 1000  # lanes drawn under the target
    assert (image[240:260, 145:156] == raster.TARGET_RGB).all(axis=-1).any()


def test_cli_rejects_bad_env_id(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "sim.generate", "--backend", "highway-env",
                           "--scenario", "nope-v0", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode != 0
    err = proc.stderr.strip()
    assert "Traceback" not in err and len(err.splitlines()) == 1
    assert "nope-v0" in err and "intersection-v1" in err
    assert not any(tmp_path.iterdir())
