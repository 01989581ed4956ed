"""The one setup path (`sim.plan`): a scenario, a user net or a highway-env id resolved once into a
frozen plan; the shard identity and meta.json's shared fields come from one place. No SUMO run."""

from __future__ import annotations

import dataclasses

import pytest

from sim import plan as P
from sim.scenario import spec as S
from sim.scenario.spec import ScenarioError
from sim.types import DT_S


def test_a_scenario_toml_is_read_once_per_command(tmp_path, monkeypatch):
    toml = tmp_path / "mine.toml"
    toml.write_text('name = "mine"\nduration_s = 40\n[network]\ngenerator = "grid"\n')
    reads = []
    real = S.read_toml
    monkeypatch.setattr(S, "read_toml", lambda p: reads.append(p) or real(p))
    world = P.plan_world(str(toml))
    shards = [P.plan_shard(world, seed=s, duration_s=None) for s in (0, 1, 2)]
    assert reads == [toml]
    assert isinstance(world, P.SumoPlan) and world.name == "mine" and world.net_sha256 == ""
    assert [s.name for s in shards] == ["mine_s000", "mine_s001", "mine_s002"]
    assert [s.duration_s for s in shards] == [40.0] * 3 and shards[0].ticks == 400
    with pytest.raises(dataclasses.FrozenInstanceError):
        world.scenario = None


def test_meta_json_fields_are_read_from_the_identity():
    shard = P.plan_shard(P.plan_world("urban_grid"), seed=3, duration_s=20.0)
    ident = shard.identity
    assert (ident["seed"], ident["backend"], ident["duration_s"], ident["dt_s"]) == (
        3, "sumo", 20.0, DT_S)
    meta = shard.meta(counts={"rows": 1})
    assert meta == {"scenario": "urban_grid", "seed": 3, "backend": "sumo", "duration_s": 20.0,
                    "ticks": 200, "dt_s": DT_S, "versions": ident["versions"], "net": "",
                    "counts": {"rows": 1}, "tracker": ident["tracker"]}
    assert ident["versions"] == P.library_versions() and ident["versions"]["sumo"] == "1.28.0"


def test_a_highway_id_is_its_own_plan_not_a_none():
    world = P.plan_world("intersection-v1", backend="highway-env")
    assert world == P.HighwayPlan("intersection-v1") and world.backend == "highway-env"
    assert world.name == "hwy_intersection-v1" and world.default_duration_s == 300.0
    shard = P.plan_shard(world, seed=0, duration_s=None)
    assert shard.duration_s == 300.0 and shard.identity["duration_s"] is None  # key as before
    assert shard.identity["env_id"] == "intersection-v1" and shard.meta(counts={})["net"] == ""


@pytest.mark.parametrize("kwargs, error, needle", [
    (dict(scenario="no_such"), ScenarioError, "unknown scenario 'no_such'"),
    (dict(scenario="urban_grid", net="/no/such.net.xml"), ScenarioError,
     "--net: file not found: /no/such.net.xml"),
    (dict(scenario="nope-v0", backend="highway-env"), ValueError, "unsupported highway-env id"),
    (dict(scenario="urban_grid", backend="carla"), ValueError, "unknown backend 'carla'"),
])
def test_bad_jobs_are_refused_when_resolved(kwargs, error, needle):
    with pytest.raises(error, match=needle):
        P.plan_world(**kwargs)


def test_the_env_refuses_a_world_that_is_not_sumo():
    from sim.closed_loop.env import QUICK_ENV, VRUHarnessEnv

    with pytest.raises(ValueError, match="needs a SUMO world, got HighwayPlan"):
        VRUHarnessEnv(QUICK_ENV, plan=P.HighwayPlan("intersection-v1"))
