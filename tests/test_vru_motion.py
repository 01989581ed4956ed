"""sim.world.vru_motion: the layer's kinematics on synthetic plans (no SUMO), its `[vru_motion]`
table, the optional bicycle vType fields of `[demand]`, and one real-SUMO run with the layer on."""

import dataclasses
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from sim.scenario.demand import write_vtypes
from sim.scenario.spec import DemandSpec, ScenarioError, load_scenario, load_scenario_file
from sim.scenario.motion import VRU_MOTION_OFF, VruMotionSpec
from sim.types import ActorType
from sim.world.vru_motion import HALF_STEP_S, VruMotion, check_vru_motion_determinism

ON = VruMotionSpec(enabled=True)
QUIET = dataclasses.replace(ON, ped_speed_dev=0.0, ped_speed_noise=0.0, ped_heading_noise_rad=0.0)


def _walk(layer, actor, plan_speed, ticks, lateral_hop_m=0.0):
    """Feed one walker a plan of `plan_speed` m/s east for `ticks` ticks (one lateral hop of
    `lateral_hop_m` in the first); return the positions (ticks, 2)."""
    out = []
    for k in range(ticks):
        a = layer.actors[actor]
        plan = a.pos_m + np.array([plan_speed * HALF_STEP_S, lateral_hop_m if k == 0 else 0.0])
        out.append(layer.step_actor(a, plan, person=True)[0])
    return np.array(out)


def test_the_same_seed_gives_the_same_positions():
    check_vru_motion_determinism()
    a, b = VruMotion(ON, seed=3), VruMotion(ON, seed=4)
    for layer in (a, b):
        layer.start("p", (0.0, 0.0), 0.0, 1.3, person=True, free_mps=1.3)
    assert not np.array_equal(_walk(a, "p", 1.3, 50), _walk(b, "p", 1.3, 50))


def test_a_start_from_standstill_is_smooth_and_a_stop_is_immediate():
    layer = VruMotion(QUIET, seed=0)
    layer.start("p", (0.0, 0.0), 0.0, 0.0, person=True, free_mps=1.3)
    speed = np.diff(np.r_[[[0.0, 0.0]], _walk(layer, "p", 1.3, 30)], axis=0)[:, 0] / 0.1
    assert speed[0] < 0.3 * 1.3                      # no instant start
    t80 = (np.argmax(speed >= 0.8 * 1.3) + 1) * 0.1
    assert 0.5 <= t80 <= 1.5                         # tau 0.6 s: 80 % after ~1 s
    assert np.all(np.diff(speed) >= -1e-9)           # monotone ramp, no overshoot
    assert speed[-1] == pytest.approx(1.3, rel=1e-2)
    still = _walk(layer, "p", 0.0, 5)                # the plan stops (a red light): so do we
    assert np.allclose(still, still[0])


def test_a_sideways_hop_of_the_plan_becomes_a_slow_drift():
    layer = VruMotion(QUIET, seed=0)
    layer.start("p", (0.0, 0.0), 0.0, 1.3, person=True, free_mps=1.3)
    path = _walk(layer, "p", 1.3, 40, lateral_hop_m=0.8)
    assert abs(path[0, 1]) <= QUIET.ped_max_lat_speed_mps * 0.1 + 1e-9
    assert np.all(np.abs(np.diff(path[:, 1])) <= QUIET.ped_max_lat_speed_mps * 0.1 + 1e-9)


def test_heading_wander_bends_the_path_and_the_offset_stays_small():
    layer = VruMotion(ON, seed=1)
    layer.start("p", (0.0, 0.0), 0.0, 1.3, person=True, free_mps=1.3)
    path = _walk(layer, "p", 1.3, 600)
    d = np.diff(path[::4], axis=0)                   # 0.4 s steps, as metrics.realism
    turn = np.diff(np.arctan2(d[:, 1], d[:, 0]))
    assert np.mean(np.abs(turn) < 1e-3) < 0.4        # few exactly straight steps
    assert np.max(np.abs(path[:, 1])) < 3.0          # the wander relaxes (offset_tau_s)
    assert np.max(np.degrees(np.abs(turn))) < 60


def test_vru_motion_table_is_checked_and_left_out_of_the_identity_when_off(tmp_path):
    assert load_scenario("urban_grid").vru_motion.enabled  # the built-ins turn the layer on
    plain = tmp_path / "plain.toml"
    plain.write_text('name = "plain"\n')  # a file without the table keeps the old identity
    base = load_scenario_file(plain)
    assert "vru_motion" not in base.to_dict()
    assert not any(k in base.to_dict()["demand"] for k in DemandSpec.OPTIONAL_FIELDS)
    on = dataclasses.replace(base, vru_motion=ON)
    assert on.to_dict()["vru_motion"]["enabled"] is True
    assert on.content_hash() != base.content_hash()
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[vru_motion]\nenabled = true\nped_accel_tau_s = -1\n')
    with pytest.raises(ScenarioError) as e:
        load_scenario_file(bad)
    assert str(e.value) == f"{bad}: vru_motion.ped_accel_tau_s: must be >= 0, got -1"
    typo = tmp_path / "typo.toml"
    typo.write_text('name = "x"\n[vru_motion]\nenable = true\n')
    with pytest.raises(ScenarioError, match=r"vru_motion\.enable: unknown key"):
        load_scenario_file(typo)


def test_bicycle_vtype_fields_are_written_only_when_set(tmp_path):
    plain = ET.parse(write_vtypes(DemandSpec(), tmp_path / "a.xml")).getroot()
    bike = plain.find("vType[@id='bike']").attrib
    assert not {"desiredMaxSpeed", "accel", "decel", "sigma"} & set(bike)
    assert bike["speedFactor"] == "normc(1,0.15,0.2,2)"
    set_ = DemandSpec(bike_desired_max_speed_mps=3.8, bike_accel_mps2=2, bike_decel_mps2=3,
                      bike_sigma=0.3, bike_speed_factor_mean=1.1, bike_speed_dev=0.3,
                      bike_max_speed_mps=12)
    bike = ET.parse(write_vtypes(set_, tmp_path / "b.xml")).getroot().find(
        "vType[@id='bike']").attrib
    assert (bike["desiredMaxSpeed"], bike["accel"], bike["decel"], bike["sigma"]) == \
        ("3.8", "2", "3", "0.3")
    assert bike["speedFactor"] == "normc(1.1,0.3,0.2,2)" and bike["maxSpeed"] == "12"
    assert not any(k.startswith("jmIgnore") for k in bike)  # riders yield unless asked
    blind = DemandSpec(bike_ignore_foe_prob=1.0, bike_red_violation_prob=0.3)
    root = ET.parse(write_vtypes(blind, tmp_path / "c.xml")).getroot()
    for vtype in ("bike_ok", "bike_red"):  # both members of the red-running distribution
        bike = root.find(f"vType[@id='{vtype}']").attrib
        assert (bike["jmIgnoreFoeProb"], bike["jmIgnoreJunctionFoeProb"],
                bike["jmIgnoreFoeSpeed"]) == ("1", "1", "100"), vtype
    assert "bike_ignore_foe_prob" not in load_scenario("urban_grid").to_dict()["demand"]


@pytest.mark.parametrize("field,value,message", [
    ("bike_desired_max_speed_mps", 0, "must be > 0, got 0"),
    ("bike_accel_mps2", 11, "must be <= 10, got 11"),
    ("bike_sigma", 1.5, "must be <= 1, got 1.5"),
    ("bike_speed_factor_mean", 0.1, "must be >= 0.2, got 0.1"),
])
def test_bicycle_vtype_fields_have_bounds(tmp_path, field, value, message):
    path = tmp_path / "x.toml"
    path.write_text(f'name = "x"\n[demand]\n{field} = {value}\n')
    with pytest.raises(ScenarioError) as e:
        load_scenario_file(path)
    assert str(e.value) == f"{path}: demand.{field}: {message}"


def _zero_heading_share(actors_per_tick, kind: ActorType) -> float:
    """Share of 0.4 s steps of actors of `kind` (both steps moving) with a heading change below
    1e-3 rad."""
    tracks: dict[str, list] = {}
    for actors in actors_per_tick:
        for i in np.flatnonzero(actors.actor_type == int(kind)):
            tracks.setdefault(actors.actor_ids[i], []).append(actors.xy_m[i])
    zero, n = 0, 0
    for xy in tracks.values():
        d = np.diff(np.array(xy)[::4], axis=0)
        moving = np.hypot(d[:, 0], d[:, 1]) > 0.08
        turn = np.abs(np.diff(np.arctan2(d[:, 1], d[:, 0])))
        ok = moving[:-1] & moving[1:]
        zero += int(np.sum(np.minimum(turn, 2 * math.pi - turn)[ok] < 1e-3))
        n += int(ok.sum())
    return zero / max(n, 1)


@pytest.mark.sumo
@pytest.mark.slow
def test_real_sumo_run_with_the_layer_bends_pedestrian_and_bicycle_paths(tmp_path):
    from sim.plan import SumoPlan
    from sim.world.sumo import SumoWorld

    base = dataclasses.replace(load_scenario("urban_grid"), vru_motion=VRU_MOTION_OFF)
    runs = {}
    for name, scenario in (("off", base), ("on", dataclasses.replace(base, vru_motion=ON)),
                           ("on_again", dataclasses.replace(base, vru_motion=ON))):
        plan = SumoPlan(scenario)
        inputs = plan.demand(plan.build_net(), seed=0, workdir=tmp_path / name, end_s=60)
        with SumoWorld(inputs, seed=0) as world:
            runs[name] = [world.step().actors for _ in range(600)]
    on, again = runs["on"], runs["on_again"]
    assert all(np.array_equal(a.xy_m, b.xy_m) for a, b in zip(on, again))  # same seed, same run
    shares = {(name, kind.name): _zero_heading_share(runs[name], kind) for name in ("off", "on")
              for kind in (ActorType.PEDESTRIAN, ActorType.BICYCLE)}
    # measured on urban_grid seed 0 x 60 s (SUMO 1.28): pedestrians 0.93 off, 0.37 on;
    # bicycles 0.72 off, 0.07 on; the bounds leave a margin on both sides of each
    assert shares["off", "PEDESTRIAN"] > 0.85 and shares["on", "PEDESTRIAN"] < 0.55, shares
    assert shares["off", "BICYCLE"] > 0.6 and shares["on", "BICYCLE"] < 0.3, shares


def test_docs_table_lists_every_vru_motion_field_with_its_default():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "scenarios.md").read_text()
    section = doc.split("## `[vru_motion]`")[1].split("\n## ")[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if line.startswith("| `") and len(cells) == 4:
            for key, default in zip(cells[0].split(", "), cells[2].split(", ")):
                rows[key.strip("`")] = default
    fields = {f.name: f.default for f in dataclasses.fields(VruMotionSpec)}
    assert set(rows) == set(fields)
    for name, default in fields.items():
        assert rows[name] == (str(default).lower() if isinstance(default, bool)
                              else f"{default:g}"), name


@pytest.mark.sumo
@pytest.mark.slow
def test_real_sumo_walkers_that_turn_back_are_left_to_sumo(tmp_path):
    """zebra's random walks include routes such as ZE, EZ (to a street's end and back). Moved by
    the layer on such an edge, striping took the wrong end of it for the turn and put the
    walker ~150 m away in one tick (32 of 200 walkers in 300 s, seed 0; this 100 s run has such
    jumps without the guard). The world reports those edges (`_where`'s fourth value) and the
    layer leaves them to SUMO: no walker jumps."""
    from sim.plan import SumoPlan
    from sim.world.sumo import SumoWorld

    scenario = dataclasses.replace(load_scenario("zebra"), vru_motion=ON)
    plan = SumoPlan(scenario)
    inputs = plan.demand(plan.build_net(), seed=0, workdir=tmp_path, end_s=100)
    last, jumps, flagged = {}, [], set()
    with SumoWorld(inputs, seed=0) as world:
        for _ in range(1000):
            tick = world.step()
            peds = tick.actors.actor_type == int(ActorType.PEDESTRIAN)
            for aid, xy in zip(tick.actors.actor_ids[peds], tick.actors.xy_m[peds]):
                if aid in last and np.hypot(*(xy - last[aid])) > 3.0:
                    jumps.append((tick.frame, aid, last[aid].round(1), xy.round(1)))
                last[aid] = xy
            flagged |= {p for (p, _), hit in world._turns_back.items() if hit}
    assert flagged, "no walk in this run turns back: the test would not exercise the guard"
    assert not jumps, jumps


@pytest.mark.sumo
@pytest.mark.slow
def test_reduced_realism_of_urban_grid_with_the_layer_and_bicycle_vtypes(tmp_path):
    """The reduced-size realism check of issue 21 (1 seed x 120 s of urban_grid instead of 4 x 300
    s of three scenarios, so looser bounds): with the layer and the bicycle vType fields of
    docs/results/realism.md (the built-in urban_grid since 24 Dec 2026) the pedestrians'
    constant-velocity nADE is in a real band, their paths bend and the bicycles start within
    seconds (the vType's accel); the world before (layer off, no bicycle fields) fails the nADE
    band. Measured here (seed 0, 120 s): on, pedestrians nADE 0.124, zero-heading 35 %, mean
    divergence vs ETH/UCY 0.141; bicycles zero-heading 3 %, median start 1.9 s, mean divergence
    vs SDD 0.215 (26 tracks); off, pedestrians nADE ~0.05."""
    from pathlib import Path

    from metrics.realism import measure
    from metrics.scoring.realism_features import load_reference
    from sim.generate import ShardJob, generate_shard

    on = (Path(__file__).resolve().parents[1] / "scenarios" / "urban_grid.toml").read_text()
    bikes = ("bike_desired_max_speed_mps = 3.8\nbike_max_speed_mps = 12.0\nbike_speed_dev = 0.3\n"
             "bike_accel_mps2 = 2.0\nbike_decel_mps2 = 3.0\n")
    assert on.count(bikes) == 1 and on.count("[vru_motion]\nenabled = true\n") == 1  # the built-in
    off = on.replace('name = "urban_grid"', 'name = "urban_grid_off"').replace(bikes, "").replace(
        "[vru_motion]\nenabled = true\n", "[vru_motion]\nenabled = false\n")  # the world before
    rows = {}
    for name, toml in (("on", on), ("off", off)):
        path = tmp_path / f"{name}.toml"
        path.write_text(toml)
        out = tmp_path / name
        generate_shard(ShardJob(str(path), 0, 120.0, out, progress=False))
        shards = [p for p in out.iterdir() if p.is_dir() and not p.name.startswith(".")]
        rows[name] = {r["actor_type"]: r for r in measure(shards, load_reference())}
    ped, bike = rows["on"]["pedestrian"], rows["on"]["bicycle"]
    assert 0.09 <= ped["cv"]["nade"] <= 0.20, ped["cv"]  # real: 0.157 / 0.156
    assert ped["zero_heading_share"] <= 0.45  # real: 17-29 %; the 4 x 300 s target: <= 40 %
    assert ped["sources"]["pedestrian/eth_ucy"]["divergence"]["mean"] <= 0.22
    assert bike["zero_heading_share"] <= 0.15 and bike["start_s"]["median"] >= 0.5
    # the vType fields' accel 2: without them SUMO's default gives 4.6 s (4 x 300 s, layer on)
    assert bike["start_s"]["median"] <= 3.0, bike["start_s"]
    assert bike["sources"]["bicycle/stanford_drone"]["divergence"]["mean"] <= 0.30
    assert rows["off"]["pedestrian"]["cv"]["nade"] < 0.08  # the default world is too easy
