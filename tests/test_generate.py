"""`python -m sim.generate` end to end on real SUMO runs."""

import json
import signal
import subprocess
import sys
import time

import pytest

from sim.dataset import Shard, list_shards
from sim.types import ActorType
from tests.sumo_fixtures import grid_net

pytestmark = [pytest.mark.sumo, pytest.mark.slow]  # every test runs python -m sim.generate


def _gen(*args, timeout=600):
    return subprocess.run([sys.executable, "-m", "sim.generate", "--no-progress", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("gen")
    r = _gen("--scenario", "urban_grid", "--seeds", 3, 4, "--duration", 30, "--out", out,
             "--workers", 2)
    assert r.returncode == 0, r.stderr
    return out, r.stdout


def test_writes_one_shard_per_seed(dataset):
    out, stdout = dataset
    assert [p.name for p in list_shards(out)] == ["urban_grid_s003", "urban_grid_s004"]
    assert "samples" in stdout and "pedestrian" in stdout
    meta = json.loads((out / "urban_grid_s003" / "meta.json").read_text())
    assert meta["seed"] == 3 and meta["scenario"] == "urban_grid" and meta["ticks"] == 300
    assert meta["versions"]["sumo"] == "1.28.0"


def test_shard_contents_are_sane(dataset):
    shard = Shard.open(dataset[0] / "urban_grid_s003")
    types = set(shard._type_code.tolist())
    assert {ActorType.PEDESTRIAN, ActorType.BICYCLE, ActorType.VEHICLE} <= types
    ctx = shard.context(200)
    assert ctx.tracks.num_actors > 0 and len(ctx.signals.tls_id) > 0
    assert shard.hdmap.layer("crosswalk").num > 0


def test_same_seed_same_bytes_and_rerun_skips(dataset, tmp_path):
    out, _ = dataset
    r = _gen("--scenario", "urban_grid", "--seeds", 3, "--duration", 30, "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    for f in ("map.parquet", "tracks.parquet", "signals.parquet", "meta.json"):
        assert (tmp_path / "urban_grid_s003" / f).read_bytes() == \
            (out / "urban_grid_s003" / f).read_bytes(), f
    again = _gen("--scenario", "urban_grid", "--seeds", 3, "--duration", 30, "--out", tmp_path)
    assert again.returncode == 0 and "1 already present" in again.stdout


def test_user_net(tmp_path):
    net = grid_net(tmp_path / "user.net.xml", number=2)
    r = _gen("--net", net, "--seeds", 0, "--duration", 20, "--out", tmp_path / "d")
    assert r.returncode == 0, r.stderr
    (shard,) = list_shards(tmp_path / "d")
    assert Shard.open(shard).meta["net"].endswith("user.net.xml")


@pytest.mark.parametrize("args, needle", [
    (("--scenario", "no_such_scenario"), "no_such_scenario"),
    (("--net", "missing.net.xml"), "missing.net.xml"),
    (("--duration", "-1"), "--duration"),
])
def test_bad_input_one_line(tmp_path, args, needle):
    r = _gen(*args, "--out", tmp_path / "x")
    assert r.returncode == 2
    assert needle in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "x").exists()


def test_killed_run_leaves_no_half_shard(tmp_path):
    proc = subprocess.Popen([sys.executable, "-m", "sim.generate", "--no-progress", "--scenario",
                             "urban_grid", "--seeds", "5", "--duration", "600", "--out",
                             str(tmp_path)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    time.sleep(8)
    import os

    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert list_shards(tmp_path) == []
    r = _gen("--scenario", "urban_grid", "--seeds", 5, "--duration", 10, "--out", tmp_path)
    assert r.returncode == 0 and [p.name for p in list_shards(tmp_path)] == ["urban_grid_s005"]


def test_user_net_demand_scales_with_the_network(tmp_path):
    """--net: the default rates per km of sidewalk / bike lane / road of the default grid, so a
    bigger net gets proportionally more demand; a .net.xml.gz shard drops both suffixes."""
    import gzip

    from sim.generate import ShardJob, job_shard_name
    from sim.scenario.net_demand import REFERENCE_KM, demand_for_net, net_lane_km
    from sim.scenario.netbuild import build_network
    from sim.scenario.spec import DEFAULT_DEMAND, Scenario

    default = build_network(Scenario(name="d"), cache_dir=tmp_path / "cache")
    assert net_lane_km(default) == pytest.approx(REFERENCE_KM, rel=1e-3)
    d = demand_for_net(default)
    assert d.pedestrians_per_hour == pytest.approx(DEFAULT_DEMAND.pedestrians_per_hour, rel=1e-3)
    small = net_lane_km(grid_net(tmp_path / "small.net.xml", number=2))
    big_net = grid_net(tmp_path / "big.net.xml", number=5)
    big = net_lane_km(big_net)
    assert big["sidewalk"] > 3 * small["sidewalk"] > 0
    ratio = demand_for_net(big_net).pedestrians_per_hour / demand_for_net(
        tmp_path / "small.net.xml").pedestrians_per_hour
    assert ratio == pytest.approx(big["sidewalk"] / small["sidewalk"], rel=1e-2)
    gz = tmp_path / "town.net.xml.gz"
    gz.write_bytes(gzip.compress(big_net.read_bytes()))
    assert net_lane_km(gz) == big
    assert job_shard_name(ShardJob("", 7, 5.0, tmp_path, net=gz)) == "town_s007"


def test_ray_makes_the_same_shard_bytes_as_the_process_pool(dataset, tmp_path):
    """`--ray` (a local Ray instance, 2 CPUs) against the `--workers 2` process pool."""
    pytest.importorskip("ray")
    out, _ = dataset
    r = _gen("--scenario", "urban_grid", "--seeds", 3, 4, "--duration", 30, "--out", tmp_path,
             "--ray", "--workers", 2)
    if r.returncode == 2 and "Ray could not start" in r.stderr:
        pytest.skip(r.stderr.strip())
    assert r.returncode == 0, r.stderr
    assert "2 shard(s) written" in r.stdout
    for name in ("urban_grid_s003", "urban_grid_s004"):
        for f in ("map.parquet", "tracks.parquet", "signals.parquet", "meta.json"):
            assert (tmp_path / name / f).read_bytes() == (out / name / f).read_bytes(), (name, f)
    again = _gen("--scenario", "urban_grid", "--seeds", 3, 4, "--duration", 30, "--out",
                 tmp_path, "--ray", "--workers", 2)
    assert again.returncode == 0 and "2 already present" in again.stdout, again.stderr


def test_unreachable_ray_address_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "d"
    r = _gen("--scenario", "urban_grid", "--seeds", 0, "--duration", 1, "--out", out,
             "--ray-address", "127.0.0.1:1", timeout=60)
    assert r.returncode == 2 and "no Ray head answers" in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and not out.exists()
