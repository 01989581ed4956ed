"""predictor.data: actor-frame features and transforms, the raster sample dataset over real
(code-written) shards, seed / scenario splits. `write_toy_shard` is shared with test_train."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
import torch

from predictor.data import (STATE_DIM, STATE_FIELDS, RasterSampleDataset, ResumableBatchSampler,
                            batch_to_device, constant_velocity_actor, state_features)
from sim.dataset import Shard, split_shards, write_shard
from sim.hdmap import Centerlines, HDMap, PolygonLayer, StopLines
from sim.types import DT_S, HISTORY, HORIZON, ActorType, Tracks

TINY = 32  # raster side for fast tests


def toy_map() -> HDMap:
    """A 200 m east-west road with sidewalks either side and one signalised crosswalk."""
    road = PolygonLayer.from_list(["road_0"], [[(-100, -4), (100, -4), (100, 4), (-100, 4)]])
    side = PolygonLayer.from_list(["sw_n", "sw_s"], [[(-100, 4), (100, 4), (100, 7), (-100, 7)],
                                                     [(-100, -7), (100, -7), (100, -4), (-100, -4)]])
    cross = PolygonLayer.from_list(["cw"], [[(-2, -4), (2, -4), (2, 4), (-2, 4)]], ["tls"], [0])
    lanes = Centerlines.from_list(["e_0", "w_0"], [[(-100, -2), (100, -2)], [(100, 2), (-100, 2)]])
    stops = StopLines.from_list([[(-2, -4), (2, -4)]], ["tls"], [0], ["crosswalk"], ["cw"])
    return HDMap({"road": road, "sidewalk": side, "crosswalk": cross}, lanes, stops, name="toy")


def _actor_rows(rng, aid, atype, xy0, vel, frames) -> dict:
    n = len(frames)
    t = frames * DT_S
    gt = xy0[None] + vel[None] * t[:, None]
    trk = gt + rng.normal(0, 0.05, gt.shape)
    heading = np.full(n, np.arctan2(vel[1], vel[0]))
    speed = np.full(n, np.hypot(*vel))
    v = vel[None] + rng.normal(0, 0.02, (n, 2))
    return {"frame": frames, "t": t, "actor_id": np.full(n, aid, object),
            "actor_type": np.full(n, atype.label, object), "length": np.full(n, 0.5),
            "width": np.full(n, 0.5), "gt_x": gt[:, 0], "gt_y": gt[:, 1], "gt_heading": heading,
            "gt_speed": speed, "det_valid": np.ones(n, bool), "det_x": trk[:, 0], "det_y": trk[:, 1],
            "det_heading": heading, "trk_valid": np.ones(n, bool), "trk_x": trk[:, 0],
            "trk_y": trk[:, 1], "trk_vx": v[:, 0], "trk_vy": v[:, 1], "trk_ax": np.zeros(n),
            "trk_ay": np.zeros(n), "trk_heading": heading, "trk_heading_rate": np.zeros(n)}


def write_toy_shard(out_dir, *, seed: int, scenario: str = "toy", num_frames: int = 90,
                    num_peds: int = 4) -> "Path":
    """A real shard (sim.dataset.write_shard) of pedestrians walking the sidewalks at random
    speeds plus one vehicle, built in code; returns its folder."""
    rng = np.random.default_rng(seed)
    frames = np.arange(num_frames, dtype=np.int64)
    parts = []
    for i in range(num_peds):
        sign = 1 if i % 2 == 0 else -1
        xy0 = np.array([rng.uniform(-30, 30), sign * 5.5])
        vel = np.array([sign * rng.uniform(0.8, 1.8), rng.uniform(-0.1, 0.1)])
        parts.append(_actor_rows(rng, f"ped_{seed}_{i}", ActorType.PEDESTRIAN, xy0, vel, frames))
    parts.append(_actor_rows(rng, "veh_0", ActorType.VEHICLE, np.array([-60.0, -2.0]),
                             np.array([8.0, 0.0]), frames))
    cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    tracks = pa.table({k: pa.array(v.tolist() if v.dtype == object else v) for k, v in cols.items()})
    signals = pa.table({"frame": frames, "tls_id": ["tls"] * num_frames,
                        "link_index": np.zeros(num_frames, np.int32),
                        "state": ["r" if (f // 30) % 2 else "G" for f in frames]})
    meta = {"scenario": scenario, "seed": seed, "dt_s": DT_S}
    return write_shard(out_dir, f"{scenario}_s{seed}", toy_map(), tracks, signals, meta)


def _tiny_config():
    from predictor.raster import PAPER, scaled

    return scaled(PAPER, TINY)


def _tracks(t: int, n: int, rng) -> Tracks:
    return Tracks(np.array([f"a{i}" for i in range(n)], object), np.zeros(n, np.int8),
                  np.ones(n), np.ones(n), np.arange(t) * DT_S, np.ones((t, n), bool),
                  rng.normal(size=(t, n, 2)), rng.normal(size=(t, n, 2)), rng.normal(size=(t, n, 2)),
                  rng.uniform(-np.pi, np.pi, (t, n)), rng.normal(size=(t, n)))


def test_state_features_layout():
    rng = np.random.default_rng(1)
    tr = _tracks(HISTORY + 1, 3, rng)
    f = state_features(tr, [2, 0])
    assert f.shape == (2, STATE_DIM) and f.dtype == np.float32 and len(STATE_FIELDS) == STATE_DIM
    h = tr.heading_rad[-1, 2]
    v = tr.vel_mps[-1, 2]
    np.testing.assert_allclose(f[0, 0:2], [np.cos(h) * v[0] + np.sin(h) * v[1],
                                           -np.sin(h) * v[0] + np.cos(h) * v[1]], rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(f[0, 2:4]), np.linalg.norm(tr.vel_mps[-6, 2]), rtol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(f[0, 4:6]), np.linalg.norm(tr.vel_mps[0, 2]), rtol=1e-5)
    assert f[0, 8] == np.float32(tr.heading_rate_rps[-1, 2])
    short = _tracks(3, 2, rng)  # window too short for t-0.5 s: current velocity is repeated
    fs = state_features(short, [0])
    np.testing.assert_allclose(fs[0, 2:4], fs[0, 0:2])
    bad = Tracks(**{**short.__dict__, "valid": np.zeros((3, 2), bool)})
    with pytest.raises(ValueError, match="not tracked"):
        state_features(bad, [1])


def test_constant_velocity_actor():
    state = torch.zeros(2, STATE_DIM)
    state[:, 0] = torch.tensor([1.0, 2.0])
    cv = constant_velocity_actor(state)
    assert cv.shape == (2, HORIZON, 2)
    torch.testing.assert_close(cv[1, -1], torch.tensor([2.0 * HORIZON * DT_S, 0.0]))


def test_dataset_items_match_shard(tmp_path):
    path = write_toy_shard(tmp_path, seed=3)
    cfg = _tiny_config()
    ds = RasterSampleDataset([path], ActorType.PEDESTRIAN, cfg)
    shard = Shard.open(path)
    assert len(ds) == len(shard.samples(actor_types=(ActorType.PEDESTRIAN,)))
    s = ds[7]
    assert s.raster.dtype == torch.uint8 and s.raster.shape == (3, TINY, TINY)
    assert s.state.shape == (STATE_DIM,) and s.target_xy_m.shape == (HORIZON, 2)
    assert bool(s.target_valid.all())
    # Pedestrians walk straight: the actor-frame future lies along +x, growing with speed.
    fx, fy = s.target_xy_m[:, 0], s.target_xy_m[:, 1]
    assert float(fx[-1]) > 3.0 and float(fy.abs().max()) < 1.0
    assert float(fx[-1]) == pytest.approx(float(s.state[0]) * HORIZON * DT_S, rel=0.1)
    # Batched fetch (DataLoader's __getitems__) equals item-by-item fetch.
    batch = ds.__getitems__([7, 3, 7 + 1])
    for a, b in zip(batch, [ds[7], ds[3], ds[8]]):
        for x, y in zip(a, b):
            assert torch.equal(x, y)


def test_dataset_pickles_without_open_shards_and_loads_in_workers(tmp_path):
    path = write_toy_shard(tmp_path, seed=4)
    ds = RasterSampleDataset([path], ActorType.PEDESTRIAN, _tiny_config(), max_samples=16, seed=0)
    _ = ds[0]
    assert ds._open  # opened lazily in this process ...
    assert not pickle.loads(pickle.dumps(ds))._open  # ... and not shipped to workers
    dl = torch.utils.data.DataLoader(ds, batch_size=8, num_workers=1)
    b = batch_to_device(next(iter(dl)), "cpu")
    assert b.raster.dtype == torch.float32 and float(b.raster.max()) <= 1.0
    assert b.raster.shape == (8, 3, TINY, TINY) and b.target_valid.shape == (8, HORIZON)


def test_dataset_max_samples_seeded_and_empty_type_raises(tmp_path):
    path = write_toy_shard(tmp_path, seed=5)
    a = RasterSampleDataset([path], ActorType.PEDESTRIAN, _tiny_config(), max_samples=10, seed=1)
    b = RasterSampleDataset([path], ActorType.PEDESTRIAN, _tiny_config(), max_samples=10, seed=1)
    assert len(a) == 10 and list(a.frame) == list(b.frame) and list(a.actor_id) == list(b.actor_id)
    with pytest.raises(ValueError, match="no bicycle samples"):
        RasterSampleDataset([path], ActorType.BICYCLE, _tiny_config())


def test_split_by_seed_never_trains_on_test(tmp_path):
    shards = [write_toy_shard(tmp_path, seed=s, num_frames=75, num_peds=1) for s in range(5)]
    shards.append(write_toy_shard(tmp_path, seed=0, scenario="other", num_frames=75, num_peds=1))
    sp = split_shards(shards, val_seeds=[3], test_seeds=[4], test_scenarios=["other"])
    names = lambda ps: {p.name for p in ps}  # noqa: E731
    assert names(sp.train) == {"toy_s0", "toy_s1", "toy_s2"}
    assert names(sp.val) == {"toy_s3"}
    assert names(sp.test) == {"toy_s4", "other_s0"}  # a whole scenario held out, seed 0 or not
    assert not names(sp.train) & names(sp.test) and not names(sp.val) & names(sp.test)
    assert {r["seed"] for r in sp.as_json()["test"]} == {4, 0}
    with pytest.raises(ValueError, match="both val and test"):
        split_shards(shards, val_seeds=[1], test_seeds=[1])
    with pytest.raises(ValueError, match="no training shards"):
        split_shards(shards, test_seeds=range(5))


def test_resumable_batch_sampler_matches_distributed_sampler_and_resumes():
    full = ResumableBatchSampler(50, 8, seed=3)
    it = iter(full)
    first = [next(it) for _ in range(20)]  # spans several epochs (6 batches each)
    assert all(len(b) == 8 for b in first)
    assert len(set(sum(first[:6], []))) == 48  # one epoch: no index twice
    later = iter(ResumableBatchSampler(50, 8, seed=3, start_batch=13))
    assert [next(later) for _ in range(7)] == first[13:]
    r0 = ResumableBatchSampler(50, 8, rank=0, world_size=2, seed=3).epoch_batches(0)
    r1 = ResumableBatchSampler(50, 8, rank=1, world_size=2, seed=3).epoch_batches(0)
    assert not set(sum(r0, [])) & set(sum(r1, []))
    with pytest.raises(ValueError, match="no full batch"):
        ResumableBatchSampler(10, 8, world_size=2)
