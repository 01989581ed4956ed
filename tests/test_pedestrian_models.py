"""metrics.pedestrian_models: the motion statistics on constructed tracks, and JuPedSim through
libsumo on the built-in `zebra_jupedsim` scenario."""

import numpy as np
import pandas as pd
import pytest

from metrics.pedestrian_models import compare, motion_samples
from sim.scenario.spec import load_scenario


def _walk(actor: str, xy: np.ndarray, atype: str = "pedestrian", f0: int = 0) -> pd.DataFrame:
    d = np.diff(xy, axis=0, append=xy[-1:] + (xy[-1:] - xy[-2:-1]))
    return pd.DataFrame({"frame": np.arange(f0, f0 + len(xy)), "actor_id": actor,
                         "actor_type": atype, "gt_x": xy[:, 0], "gt_y": xy[:, 1],
                         "gt_heading": np.arctan2(d[:, 1], d[:, 0]).astype(np.float32),
                         "gt_speed": (np.linalg.norm(d, axis=1) / 0.1).astype(np.float32)})


def test_straight_walk_has_no_path_spread_and_a_sideways_jump_has_some():
    t = np.arange(200) * 0.1
    straight = np.stack([1.2 * t, np.zeros_like(t)], 1)
    jump = straight.copy()
    jump[100:, 1] += 0.8  # a stripe change
    s = motion_samples(pd.concat([_walk("a", straight), _walk("b", jump)]))["pedestrian"]
    a, b = s["actor"] == "a", s["actor"] == "b"
    assert np.allclose(s["speed_mps"][a], 1.2, atol=1e-5)
    assert np.allclose(s["path_dev_m"][a], 0.0, atol=1e-9)
    assert np.allclose(s["heading_rate_dps"][a], 0.0, atol=1e-3)
    assert np.nanmax(s["path_dev_m"][b]) > 0.3 and np.nanmax(s["heading_rate_dps"][b]) > 10
    # the two walk side by side until the jump: nearest pedestrian 0 m, then 0.8 m
    assert np.nanmin(s["nearest_ped_m"]) == pytest.approx(0.0) and \
        np.nanmax(s["nearest_ped_m"]) == pytest.approx(0.8, abs=1e-6)


def test_standing_actors_and_gappy_tracks_are_not_sampled():
    still = np.zeros((100, 2))
    t = np.arange(100) * 0.1
    walk = np.stack([t, 0 * t], 1)
    gappy = pd.concat([_walk("g", walk[:50]), _walk("g", walk[50:], f0=60)])
    s = motion_samples(pd.concat([_walk("s", still), gappy]))["pedestrian"]
    assert len(s["speed_mps"]) == 0


def test_compare_reads_the_interval():
    rng = np.random.default_rng(0)
    t = np.arange(120) * 0.1

    def model(speed):
        walks = [_walk(f"p{i}", np.stack([speed * (1 + 0.02 * rng.standard_normal()) * t,
                                          np.full_like(t, 5.0 * i)], 1)) for i in range(12)]
        return motion_samples(pd.concat(walks))

    rows = compare({"striping": model(1.0), "jupedsim": model(1.5)}, seed=0)
    speed = next(r for r in rows if r["type"] == "pedestrian" and r["stat"] == "speed_mps")
    assert speed["diff"][0] == pytest.approx(0.5, abs=0.05)
    assert speed["reading"] == "JuPedSim higher" and speed["diff"][1][0] > 0
    base = model(1.0)
    same = compare({"striping": base, "jupedsim": base}, seed=0)
    speed = next(r for r in same if r["type"] == "pedestrian" and r["stat"] == "speed_mps")
    assert speed["reading"] == "no difference at 95 %"


def test_zebra_jupedsim_differs_from_zebra_only_in_the_pedestrian_model():
    a, b = load_scenario("zebra"), load_scenario("zebra_jupedsim")
    assert b.sumo.pedestrian_model == "jupedsim" and a.sumo.pedestrian_model == "striping"
    assert a.network == b.network and a.demand == b.demand and a.ego == b.ego


@pytest.mark.sumo
@pytest.mark.slow
def test_jupedsim_pedestrians_walk_through_libsumo(tmp_path):
    """The shard path (libsumo, perception, tracker, writer) with --pedestrian.model jupedsim."""
    from sim.dataset import Shard
    from sim.generate import ShardJob, run_job

    run_job(ShardJob("zebra_jupedsim", 0, 30.0, tmp_path, progress=False))
    shard = Shard.open(tmp_path / "zebra_jupedsim_s000")
    tracks = pd.read_parquet(tmp_path / "zebra_jupedsim_s000" / "tracks.parquet",
                             columns=["actor_type", "gt_speed"])
    peds = tracks[tracks.actor_type == "pedestrian"]
    assert len(peds) > 1000 and peds.gt_speed.max() > 0.5
    assert shard.meta["scenario"] == "zebra_jupedsim"
