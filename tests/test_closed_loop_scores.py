"""metrics.scoring.closed_loop on hand-built tracks: a straight 200 m route along +x, an ego at
constant speed, pedestrians crossing it at known times (no SUMO)."""

import numpy as np
import pytest

from metrics.scoring.closed_loop import (CollisionEvent, EgoTrack, VruRows, hard_brake_count,
                                        score_run, time_to_reach)
from sim.closed_loop.ego import EgoRoute

DT = 0.1


def straight_route(length_m=200.0) -> EgoRoute:
    x = np.linspace(0.0, length_m, 21)
    xy = np.stack([x, np.zeros_like(x)], 1)
    e = np.zeros(0)
    return EgoRoute(("a",), ("a_0",), xy, x.copy(), np.full(20, 10.0), e, np.zeros(0, object),
                    np.zeros(0, np.int32), e)


def ego_track(speed=10.0, seconds=10.0, accel=None, s0=0.0) -> EgoTrack:
    n = int(round(seconds / DT)) + 1
    t = np.arange(n) * DT
    v = np.full(n, speed)
    a = np.zeros(n) if accel is None else np.asarray(accel, float)
    s = s0 + speed * t
    return EgoTrack(t, s, v, a, np.full(n, 10.0), np.stack([s, np.zeros(n)], 1))


def crossing_ped(ego: EgoTrack, x_m: float, t_start_s: float, t_end_s: float, pid="p") -> VruRows:
    """A pedestrian walking from y = -3 to y = +3 at x_m between t_start and t_end."""
    ticks = np.flatnonzero((ego.t_s >= t_start_s - 1e-9) & (ego.t_s <= t_end_s + 1e-9))
    y = np.linspace(-3.0, 3.0, ticks.size)
    return VruRows(ticks.astype(np.int64), np.array([pid] * ticks.size, dtype=object),
                   np.stack([np.full(ticks.size, x_m), y], 1), np.full(ticks.size, 0.5))


def cat(*rows: VruRows) -> VruRows:
    return VruRows(*(np.concatenate([getattr(r, f) for r in rows])
                     for f in ("tick", "actor_id", "xy_m", "width_m")))


def test_time_to_reach_from_rest_and_at_top_speed():
    assert time_to_reach(16.0, 0.0, 2.0, 10.0) == pytest.approx(4.0)  # 16 = 0.5 * 2 * 4^2
    assert time_to_reach(50.0, 10.0, 2.0, 10.0) == pytest.approx(5.0)
    # 25 m to reach 10 m/s from rest, then 25 m more at 10 m/s: 5 s + 2.5 s
    assert time_to_reach(50.0, 0.0, 2.0, 10.0) == pytest.approx(7.5)
    assert time_to_reach(-3.0, 5.0, 2.0, 10.0) == 0.0


def test_encounter_needs_the_ego_within_5_s_and_pet_is_the_gap():
    route, ego = straight_route(), ego_track()  # front at 2.5 + 10 t
    near = crossing_ped(ego, 50.0, 1.0, 2.0, "near")  # the front reaches x=50 at t=4.75 s
    far = crossing_ped(ego, 100.0, 0.0, 1.0, "far")  # ego ~9.5 s away while it crosses
    beyond = crossing_ped(ego, 150.0, 0.0, 1.0, "beyond")  # > window_m = 100 m ahead
    m = score_run(ego, VruRows.validate(cat(near, far, beyond)), [], route, completed=False,
                  episode_s=10.0, route_length_m=200.0)
    assert m["vru_in_corridor"] == 2 and m["vru_encounters"] == 1
    # corridor: |y| <= 0.9 + 0.5 + 0.25 = 1.65 of 3 m each side -> near is inside t in
    # [1.0 + 1/3 * 1.35/3 ..]; PET = ego front at 50 (4.75 s) - the last tick it was inside
    inside_t = 1.0 + np.arange(11)[np.abs(np.linspace(-3, 3, 11)) <= 1.65] * DT
    assert m["min_pet_s"] == pytest.approx(4.8 - inside_t.max(), abs=1e-9)  # first tick >= 4.75
    assert m["pet_points"] == 2  # near and far (the front reaches x = 100 at 9.75 s)
    # TTC at the conflict point: smallest (distance from the front) / speed while inside
    d = 50.0 - (2.5 + 10 * inside_t)
    assert m["min_ttc_conflict_s"] == pytest.approx(d.min() / 10.0)
    assert m["ttc_within_bound"] == 1.0


def test_a_ped_crossing_right_in_front_breaks_the_ttc_bound_and_ego_first_pet():
    route, ego = straight_route(), ego_track()
    late = crossing_ped(ego, 30.0, 2.5, 3.5, "late")  # front at 30 at 2.75 s, rear left at 3.25 s
    m = score_run(ego, late, [], route, completed=False, episode_s=10.0, route_length_m=200.0)
    assert m["ttc_within_bound"] == 0.0 and m["min_ttc_conflict_s"] < 1.0
    assert m["min_pet_s"] == 0.0  # the intervals overlap
    after = crossing_ped(ego, 30.0, 4.0, 5.0, "after")  # crosses after the rear (3.25 s) left
    m = score_run(ego, after, [], route, completed=False, episode_s=10.0, route_length_m=200.0)
    first_in = 4.0 + np.flatnonzero(np.abs(np.linspace(-3, 3, 11)) <= 1.65)[0] * DT
    assert m["min_pet_s"] == pytest.approx(first_in - 3.3, abs=1e-9)  # rear >= 30 first at 3.3 s
    assert m["vru_encounters"] == 0  # the ego was past it: never ahead of the front


def test_at_fault_rules():
    route, ego = straight_route(), ego_track()
    events = [CollisionEvent(3, "ped_stopped_ego", True, 0.0, 2.0),
              CollisionEvent(4, "ped_hit", True, 5.0, 2.0),
              CollisionEvent(5, "car_rear_ended_us", False, 5.0, -6.0),
              CollisionEvent(6, "car_we_hit", False, 5.0, 4.0)]
    m = score_run(ego, VruRows.empty(), events, route, completed=False, episode_s=10.0,
                  route_length_m=200.0)
    assert m["at_fault_vru_collisions"] == 1 and m["at_fault_vehicle_collisions"] == 1
    assert m["no_at_fault_collision"] == 0.0 and m["pdm_score"] == 0.0
    m = score_run(ego, VruRows.empty(), events[:1] + events[2:3], route, completed=False,
                  episode_s=10.0, route_length_m=200.0)
    assert m["no_at_fault_collision"] == 1.0 and m["pdm_score"] > 0


def test_vru_hits_beside_or_behind_a_moving_ego_are_not_its_fault():
    """nuPlan's collision types on a 5 x 1.8 m ego (zones 0.5 m): a rider riding into the ego's
    side at lon +0.7, lat +1.7 (right_hook seed 14, measured) is lateral; one at the front
    corner (lon +2.3) a front hit; one from behind a rear hit; a standing pedestrian clipped by
    the side a stopped-track hit. Front and stopped-track hits are at fault, a lateral one only
    with the ego inside a junction."""
    from metrics.scoring.closed_loop import at_fault, collision_kind

    side = CollisionEvent(3, "bike_side", True, 0.2, 0.7, 1.7, 4.0)
    corner = CollisionEvent(4, "ped_corner", True, 3.0, 2.3, -1.1, 1.2)
    behind = CollisionEvent(5, "bike_behind", True, 2.0, -2.4, 0.3, 5.0)
    under = CollisionEvent(6, "ped_under", True, 2.0, 0.5, 0.4, 1.0)  # inside the width: front
    stood = CollisionEvent(7, "ped_stood", True, 0.05, 2.6, 0.0, 1.0)
    still = CollisionEvent(8, "ped_still", True, 2.0, 0.3, 1.2, 0.0)  # it stood, the ego did not
    events = (side, corner, behind, under, stood, still)
    kinds = [collision_kind(c, 5.0, 1.8) for c in events]
    assert kinds == ["lateral", "front", "rear", "front", "stopped_ego", "stopped_track"]
    assert [at_fault(c, k) for c, k in zip(events, kinds)] == [False, True, False, True, False, True]
    turning = CollisionEvent(3, "bike_side", True, 0.2, 0.7, 1.7, 4.0, ego_in_junction=True)
    assert at_fault(turning, collision_kind(turning, 5.0, 1.8))
    route, ego = straight_route(), ego_track()
    m = score_run(ego, VruRows.empty(), [side, corner, behind, stood], route, completed=False,
                  episode_s=10.0, route_length_m=200.0)
    assert m["at_fault_vru_collisions"] == 1 and m["vru_collisions_ego_moving"] == 3
    assert m["vru_collisions_lateral"] == 1 and m["vru_collisions_rear"] == 1


def test_a_contact_is_classified_on_its_first_tick():
    # lateral at tick 3, then the ego creeps on into the rider (front at tick 4): one contact
    # that began lateral, not at fault; a new contact at tick 10 that begins front is
    route, ego = straight_route(), ego_track()
    side = CollisionEvent(3, "bike", True, 0.2, 0.7, 1.7, 4.0)
    on = CollisionEvent(4, "bike", True, 1.0, 2.4, 0.9, 4.0)
    m = score_run(ego, VruRows.empty(), [on, side], route, completed=False, episode_s=10.0,
                  route_length_m=200.0)
    assert m["at_fault_vru_collisions"] == 0 and m["vru_collisions_lateral"] == 1
    again = CollisionEvent(10, "bike", True, 3.0, 2.6, 0.0, 4.0)
    m = score_run(ego, VruRows.empty(), [side, on, again], route, completed=False,
                  episode_s=10.0, route_length_m=200.0)
    assert m["at_fault_vru_collisions"] == 1 and m["vru_collisions_lateral"] == 0


def test_progress_travel_time_and_the_pdm_formula():
    route, ego = straight_route(), ego_track(seconds=10.0)  # 100 m of 200 m: timed out
    m = score_run(ego, VruRows.empty(), [], route, completed=False, episode_s=10.0,
                  route_length_m=200.0)
    assert m["progress"] == pytest.approx(0.5) and m["timed_out"] == 1
    assert m["travel_time_s"] == 10.0 and m["comfort"] == 1.0 and m["dac"] == 1.0
    assert m["pdm_score"] == pytest.approx((5 * 1 + 5 * 0.5 + 2 * 1) / 12)
    m = score_run(ego, VruRows.empty(), [], route, completed=True, episode_s=30.0,
                  route_length_m=100.0)
    assert (m["progress"], m["timed_out"], m["travel_time_s"]) == (1.0, 0, pytest.approx(10.0))
    assert m["pdm_score"] == pytest.approx(1.0)


def test_comfort_jerk_and_hard_brakes():
    route = straight_route()
    a = np.zeros(101)
    a[20:30] = -6.0  # one hard-braking episode
    a[60:65] = -5.0  # another
    a[80:] = 1.0  # gentle
    ego = ego_track(accel=a)
    m = score_run(ego, VruRows.empty(), [], route, completed=False, episode_s=10.0,
                  route_length_m=200.0)
    assert m["hard_brakes"] == 2 == hard_brake_count(a)
    assert m["max_abs_jerk_mps3"] == pytest.approx(6.0 / 0.5)  # a step spread over 0.5 s
    assert 0.5 < m["comfort"] < 1.0
    smooth = ego_track(accel=np.full(101, 1.0))
    m2 = score_run(smooth, VruRows.empty(), [], route, completed=False, episode_s=10.0,
                   route_length_m=200.0)
    assert m2["comfort"] == 1.0 and m2["hard_brakes"] == 0


def test_leaving_the_route_zeroes_the_drivable_area_multiplier():
    route, ego = straight_route(), ego_track()
    xy = ego.xy_m.copy()
    xy[50:, 1] = 6.0
    off = EgoTrack(ego.t_s, ego.s_m, ego.speed_mps, ego.accel_mps2, ego.speed_limit_mps, xy)
    m = score_run(off, VruRows.empty(), [], route, completed=False, episode_s=10.0,
                  route_length_m=200.0)
    assert m["dac"] == 0.0 and m["pdm_score"] == 0.0
    assert m["ego_route_offset_max_m"] == pytest.approx(6.0)
    xy[50:, 1] = -3.2  # a lane to the right: still within the drivable area
    beside = EgoTrack(ego.t_s, ego.s_m, ego.speed_mps, ego.accel_mps2, ego.speed_limit_mps, xy)
    m = score_run(beside, VruRows.empty(), [], route, completed=False, episode_s=10.0,
                  route_length_m=200.0)
    assert m["dac"] == 1.0 and m["ego_route_offset_max_m"] == pytest.approx(3.2)


def test_shapes_are_validated():
    ego = ego_track()
    bad = EgoTrack(ego.t_s, ego.s_m[:-1], ego.speed_mps, ego.accel_mps2, ego.speed_limit_mps,
                   ego.xy_m)
    with pytest.raises(ValueError, match="EgoTrack.s_m"):
        score_run(bad, VruRows.empty(), [], straight_route(), completed=False, episode_s=1.0,
                  route_length_m=1.0)



def test_the_envs_collision_event_places_the_other_in_the_egos_frame_after_the_tick():
    """No SUMO: a stub tick with the ego facing +y at (10, 0) after the tick and a rider at
    (8.3, 0.7): 0.7 m ahead, 1.7 m to the left; the ego on a junction's internal lane."""
    import types

    from sim.closed_loop.env import EGO_ID, EgoState, VRUHarnessEnv
    from sim.types import ActorStates, ActorType

    env = object.__new__(VRUHarnessEnv)
    env.tick = types.SimpleNamespace(actors=ActorStates(
        np.array([EGO_ID, "bike_0"], object),
        np.array([ActorType.EGO, ActorType.BICYCLE], np.int8),
        np.array([[10.0, 0.0], [8.3, 0.7]]), np.array([np.pi / 2, 0.0]), np.array([0.2, 4.0]),
        np.array([5.0, 1.8]), np.array([1.8, 0.6])))
    vehicle = types.SimpleNamespace(getIDList=lambda: [EGO_ID], getLaneID=lambda v: ":J3_0_0")
    env.world = types.SimpleNamespace(traci=types.SimpleNamespace(vehicle=vehicle))
    prev = EgoState(np.array([10.0, -0.02]), np.pi / 2, 0.2, 0.0, 40.0, 5.0, 1.8)
    e = env._collision_event("bike_0", True, prev)
    assert e["other_lon_m"] == pytest.approx(0.7) and e["other_lat_m"] == pytest.approx(1.7)
    assert e["other_speed_mps"] == 4.0 and e["ego_in_junction"] and e["ego_speed_mps"] == 0.2
