"""Social-LSTM: pooling grid, windows, training, the standalone array API, checkpoints (both
formats), the harness predictor and the training CLI (on shards written in code). Multi-scene
input, loaders, validation selection and bucketing: tests/test_social_lstm_tool.py."""

import dataclasses
import json

import numpy as np
import pyarrow as pa
import pytest
import torch

from predictor.baselines import social_lstm as sl
from predictor.predictors import make_predictor
from sim.hdmap import Centerlines, HDMap, StopLines
from sim.types import ActorType, PredictionContext, SignalStates, Tracks

torch.set_num_threads(1)  # other jobs share the machine

TINY = sl.SocialLSTMConfig(dt_s=0.4, obs_len=8, pred_len=12, grid_size=4, neighborhood_m=4.0,
                           hidden=24, embed=12, max_neighbors=4, neighbor_radius_m=6.0)


def walkers(n_agents, n_frames, *, seed, dt_s=0.4, frame_step=10, turn=0.0):
    """Rows (frame, agent_id, x, y) of agents walking at constant speed (and turn rate)."""
    rng = np.random.default_rng(seed)
    rows = []
    for a in range(n_agents):
        p = rng.uniform(-4, 4, 2)
        h, v = rng.uniform(-np.pi, np.pi), rng.uniform(0.8, 1.6)
        for f in range(n_frames):
            rows.append((f * frame_step, 100 + a, p[0], p[1]))
            p = p + v * dt_s * np.array([np.cos(h), np.sin(h)])
            h += turn * dt_s
    return np.array(rows)


def test_config_checks_and_presets():
    assert (sl.HARNESS.dt_s, sl.HARNESS.obs_len, sl.HARNESS.pred_len) == (0.1, 11, 60)
    assert (sl.ETH_UCY.obs_len, sl.ETH_UCY.pred_len, sl.ETH_UCY.hidden) == (8, 12, 128)
    with pytest.raises(ValueError):
        sl.SocialLSTMConfig(obs_len=1)
    with pytest.raises(ValueError, match="unknown field"):
        sl.SocialLSTMConfig.from_dict({"bogus": 1})


def test_social_tensor_puts_hidden_state_in_the_right_cell():
    model = sl.SocialLSTM(dataclasses.replace(TINY, neighborhood_m=8.0, hidden=3))  # 2 m cells
    xy = torch.tensor([[[0.0, 0.0], [1.5, -0.5], [5.0, 0.0], [0.5, 0.5]]])
    valid = torch.tensor([[True, True, True, False]])
    h = torch.arange(12.0).reshape(1, 4, 3) + 1.0
    soc = model.social_tensor(xy, valid, h).reshape(1, 4, 16, 3)
    # agent 1 relative to agent 0: (1.5, -0.5) -> col floor(5.5/2)=2, row floor(3.5/2)=1 -> 6
    want0 = torch.zeros(16, 3)
    want0[6] = h[0, 1]
    torch.testing.assert_close(soc[0, 0], want0)  # agent 2 (5 m away) and invalid 3 ignored
    want1 = torch.zeros(16, 3)
    want1[2 * 4 + 1] = h[0, 0]  # agent 0 relative to 1: (-1.5, 0.5) -> col 1, row 2 -> 9
    want1[2 * 4 + 3] = h[0, 2]  # agent 2 relative to 1: (3.5, 0.5) -> col 3, row 2 -> 11
    torch.testing.assert_close(soc[0, 1], want1)
    assert soc[0, 3].abs().sum() == 0  # invalid agents pool nothing


def test_crop_windows_nearest_neighbours_and_padding():
    cfg = dataclasses.replace(TINY, max_neighbors=2, neighbor_radius_m=4.5)
    xy = np.array([[[0, 0], [4, 0], [1, 0], [2, 0], [9, 0]]], float).repeat(3, axis=0)
    valid = np.ones((3, 5), bool)
    valid[2, 3] = False  # not valid at the reference frame -> not a neighbour
    w = sl.crop_windows(xy, valid, np.array([0]), 2, cfg)
    assert w.xy_m.shape == (1, 3, 3, 2)
    np.testing.assert_allclose(w.xy_m[0, 0, :, 0], [0, 1, 4])  # target, then nearest first
    w = sl.crop_windows(xy, valid, np.array([4]), 2, cfg)  # nobody within 4.5 m of x=9
    np.testing.assert_array_equal(w.valid[0, :, 1:], False)


def test_scene_from_rows_grid_and_errors():
    rows = np.array([[0, 7, 0.0, 0.0], [20, 7, 1.0, 0.0], [10, 8, 5.0, 5.0]])
    scene = sl.Scene.from_rows(rows)
    scene.validate()
    np.testing.assert_array_equal(scene.frames, [0, 10, 20])
    assert list(scene.agent_ids) == [7, 8]
    np.testing.assert_array_equal(scene.valid, [[True, False], [False, True], [True, False]])
    np.testing.assert_array_equal(scene.xy_m[2, 0], [1.0, 0.0])
    with pytest.raises(ValueError, match="regular grid"):
        sl.Scene.from_rows(np.array([[0, 1, 0, 0], [10, 1, 0, 0], [15.5, 1, 0, 0]]))
    with pytest.raises(ValueError, match="twice"):
        sl.Scene.from_rows(np.array([[0, 1, 0, 0], [0, 1, 1, 1]]))
    with pytest.raises(ValueError, match=r"\(R, 4\)"):
        sl.Scene.from_rows(np.zeros((3, 3)))


@pytest.mark.parametrize("teacher_forcing", [False, True])
@pytest.mark.slow
def test_overfits_a_tiny_set(teacher_forcing):
    rows = walkers(4, 24, seed=1, turn=0.3)
    result = sl.fit(rows, TINY, epochs=40, seed=0, stride=4, batch_size=16,
                    teacher_forcing=teacher_forcing)
    assert len(result.history) == 40 and result.best_epoch == 40 and not result.stopped_early
    first, last = result.history[0], result.history[-1]
    assert last["vel_mse"] < first["vel_mse"] / 5.0
    assert last["nll"] < first["nll"] - 1.0


@pytest.mark.slow
def test_standalone_api_other_rates_and_lengths():
    cfg = dataclasses.replace(TINY, dt_s=0.25, obs_len=5, pred_len=7)
    rows = walkers(6, 30, seed=2, dt_s=0.25, frame_step=3)
    model = sl.fit(rows, cfg, epochs=25, seed=0, batch_size=32).model
    test = walkers(3, 12, seed=9, dt_s=0.25, frame_step=3)
    observed = test[test[:, 0] < 5 * 3]
    observed = observed[~((observed[:, 1] == 102) & (observed[:, 0] == 12))]  # 102 left
    preds = sl.predict(model, observed)
    assert sorted(preds) == [100, 101]
    for a, pred in preds.items():
        assert pred.shape == (7, 2)
        gt = test[(test[:, 1] == a) & (test[:, 0] >= 15)][:7, 2:]
        stay = np.linalg.norm(gt - observed[observed[:, 1] == a][-1, 2:], axis=1).mean()
        assert np.linalg.norm(pred - gt, axis=1).mean() < 0.5 * stay  # learnt to keep walking
    again = sl.predict(model, observed)  # deterministic
    np.testing.assert_array_equal(again[100], preds[100])


def _context_from_rows(rows, n_ticks):
    scene = sl.Scene.from_rows(rows)
    ids, xy, valid = scene.agent_ids, scene.xy_m[-n_ticks:], scene.valid[-n_ticks:]
    k = len(ids)
    zeros = np.zeros((n_ticks, k))
    tracks = Tracks(actor_ids=np.array([f"p{i}" for i in ids], dtype=object),
                    actor_type=np.full(k, ActorType.PEDESTRIAN, np.int8),
                    length_m=np.full(k, 0.5), width_m=np.full(k, 0.5),
                    t_s=np.arange(n_ticks) * 0.1, valid=valid, xy_m=xy,
                    vel_mps=np.zeros((n_ticks, k, 2)), acc_mps2=np.zeros((n_ticks, k, 2)),
                    heading_rad=zeros, heading_rate_rps=zeros)
    tracks.validate()
    hdmap = HDMap({}, Centerlines.from_list([], []), StopLines.empty())
    return PredictionContext(hdmap, tracks, SignalStates.empty())


def test_checkpoint_and_harness_predictor(tmp_path):
    cfg = dataclasses.replace(sl.HARNESS, hidden=16, embed=8)
    model = sl.new_model(cfg, seed=0)
    sl.save_checkpoint(model, tmp_path / "run" / "model.pt")
    rows = walkers(5, 11, seed=3, dt_s=0.1, frame_step=1)
    ctx = _context_from_rows(rows, 11)
    pred = make_predictor(f"social_lstm={tmp_path / 'run'}")
    out = pred.predict(ctx, ["p103", "p100"])
    assert out.shape == (2, 60, 2) and out.dtype == np.float64
    assert pred.last_latency_s > 0
    direct = sl.predict(sl.load_checkpoint(tmp_path / "run"), rows)
    np.testing.assert_allclose(out[0], direct[103], atol=1e-5)
    np.testing.assert_allclose(out[1], direct[100], atol=1e-5)
    other = sl.new_model(dataclasses.replace(cfg, dt_s=0.4), seed=0)
    with pytest.raises(ValueError, match="does not match the harness"):
        sl.SocialLSTMPredictor(other)
    torch.save({"format": "something else"}, tmp_path / "bad.pt")
    with pytest.raises(ValueError, match="not a Social-LSTM checkpoint"):
        sl.load_checkpoint(tmp_path / "bad.pt")
    (tmp_path / "garbage.pt").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable checkpoint"):
        sl.load_checkpoint(tmp_path / "garbage.pt")
    with pytest.raises(FileNotFoundError):
        sl.load_checkpoint(tmp_path / "absent")


def test_checkpoint_is_the_project_format_and_old_files_still_load(tmp_path):
    from predictor.models.checkpoint import FORMAT, CheckpointError, export_checkpoint
    from predictor.models.checkpoint import load_checkpoint as load_motion_model

    model = sl.new_model(dataclasses.replace(sl.HARNESS, hidden=16, embed=8), seed=1)
    path = sl.save_checkpoint(model, tmp_path / "run" / "model.pt", extra={"config": {"seed": 1}})
    payload = torch.load(path, weights_only=True)
    assert payload["format"] == FORMAT and payload["config"]["arch"] == "social_lstm"
    assert payload["extra"] == {"config": {"seed": 1}}
    shipped = export_checkpoint(path, tmp_path / "shipped.pt")
    rows = walkers(5, 11, seed=4, dt_s=0.1, frame_step=1)
    want = sl.predict(model, rows)
    for loaded in (sl.load_checkpoint(tmp_path / "run"), sl.load_checkpoint(shipped)):
        got = sl.predict(loaded, rows)
        assert all(np.array_equal(got[a], want[a]) for a in want)
    with pytest.raises(CheckpointError, match="social_lstm"):  # not a build_model backbone
        load_motion_model(path)
    legacy = tmp_path / "legacy.pt"  # the format written before the package existed
    torch.save({"format": "social_lstm/1", "config": dataclasses.asdict(model.config),
                "state_dict": model.state_dict(), "extra": {"train": {}}}, legacy)
    got = sl.predict(sl.load_checkpoint(legacy), rows)
    assert all(np.array_equal(got[a], want[a]) for a in want)
    torch.save({"format": FORMAT, "config": {"arch": "fmnet"}, "state_dict": {}}, tmp_path / "f.pt")
    with pytest.raises(ValueError, match="not a Social-LSTM checkpoint"):
        sl.load_checkpoint(tmp_path / "f.pt")


def _write_synthetic_shard(out_dir, seed, n_frames=90, n_peds=4):
    """A shard of pedestrians walking straight lines plus one car, written with sim.dataset."""
    from sim.dataset import TRACK_COLUMNS, write_shard

    rows = walkers(n_peds, n_frames, seed=seed, dt_s=0.1, frame_step=1)
    car = [(f, 999, -20.0 + 8.0 * 0.1 * f, 3.0) for f in range(n_frames)]
    rows = np.concatenate([rows, np.array(car)])
    n = len(rows)
    col = {k: np.zeros(n) for k in TRACK_COLUMNS}
    col["frame"] = rows[:, 0].astype(np.int64)
    col["t"] = rows[:, 0] * 0.1
    col["actor_id"] = np.array([f"a{int(a)}" for a in rows[:, 1]], dtype=object)
    col["actor_type"] = np.array(["vehicle" if a == 999 else "pedestrian" for a in rows[:, 1]],
                                 dtype=object)
    col["gt_x"], col["gt_y"] = rows[:, 2], rows[:, 3]
    col["trk_x"], col["trk_y"] = rows[:, 2], rows[:, 3]
    col["det_valid"] = np.ones(n, bool)
    col["trk_valid"] = np.ones(n, bool)
    tracks = pa.table({k: (list(v) if v.dtype == object else v) for k, v in col.items()})
    signals = pa.table({"frame": pa.array([], pa.int64()), "tls_id": pa.array([], pa.string()),
                        "link_index": pa.array([], pa.int32()), "state": pa.array([], pa.string())})
    hdmap = HDMap({}, Centerlines.from_list([], []), StopLines.empty())
    write_shard(out_dir, f"synthetic_{seed}", hdmap, tracks, signals,
                {"scenario": "synthetic", "seed": seed})


def test_training_cli_on_shards(tmp_path, capsys):
    data = tmp_path / "data"
    _write_synthetic_shard(data, 0)
    _write_synthetic_shard(data, 1)
    out = tmp_path / "run"
    rc = sl.main(["--data", str(data), "--train-seeds", "0", "--val-seeds", "1", "--out", str(out),
                  "--epochs", "2", "--stride", "5"])
    assert rc == 0
    assert json.loads((out / "config.json").read_text())["train"]["train_seeds"] == [0]
    logs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [g["epoch"] for g in logs] == [1, 2] and logs[-1]["val_count"] > 0
    assert np.isfinite(logs[-1]["val_ade_m"])
    assert make_predictor(f"social_lstm={out}").name == "social_lstm"
    capsys.readouterr()
    sub = tmp_path / "run_sub"  # a fixed, seeded subset of the validation windows
    n_val = min(5, logs[-1]["val_count"] - 1)
    assert sl.main(["--data", str(data), "--train-seeds", "0", "--val-seeds", "1", "--out", str(sub),
                    "--epochs", "1", "--stride", "5", "--val-max-windows", str(n_val)]) == 0
    assert json.loads((sub / "metrics.jsonl").read_text().splitlines()[0])["val_count"] == n_val
    assert sl.main(["--data", str(data), "--train-seeds", "0", "--val-seeds", "1", "--out",
                    str(tmp_path / "y"), "--val-max-windows", "0"]) == 2
    assert "--val-max-windows must be >= 1" in capsys.readouterr().err
    rc = sl.main(["--data", str(data), "--train-seeds", "5", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.count("\n") == 0 and "no shard has a meta.json seed in [5]" in err
    rc = sl.main(["--data", str(tmp_path / "none"), "--train-seeds", "0", "--out", str(out)])
    assert rc == 2 and "not found" in capsys.readouterr().err
    rc = sl.main(["--data", str(data), "--train-seeds", "0", "--val-seeds", "0", "--out", str(out)])
    assert rc == 2 and "overlap: [0]" in capsys.readouterr().err
    rc = sl.main(["--data", str(data), "--train-seeds", "x", "--out", str(out)])
    assert rc == 2 and "--train-seeds: 'x'" in capsys.readouterr().err
    rc = sl.main(["--data", str(data), "--train-seeds", "0", "--patience", "2", "--out", str(out)])
    assert rc == 2 and "need --val-seeds" in capsys.readouterr().err


@pytest.mark.slow
def test_training_cli_options_and_the_deprecated_alias(tmp_path, capsys):
    """--split-seeds still works (with a warning) and trains exactly as --train-seeds; the
    bucketed, scheduled, early-stopped run keeps its best epoch."""
    data = tmp_path / "data"
    for seed in (0, 1, 2):
        _write_synthetic_shard(data, seed)
    common = ["--data", str(data), "--epochs", "2", "--stride", "5", "--max-windows", "200"]
    assert sl.main([*common, "--split-seeds", "0..1", "--out", str(tmp_path / "a")]) == 0
    assert "--split-seeds is deprecated" in capsys.readouterr().err
    assert sl.main([*common, "--train-seeds", "0", "1", "--out", str(tmp_path / "b")]) == 0
    a, b = (torch.load(tmp_path / r / "model.pt", weights_only=True)["state_dict"] for r in "ab")
    assert all(torch.equal(a[k], b[k]) for k in a)
    out = tmp_path / "c"
    rc = sl.main(["--data", str(data), "--train-seeds", "0", "1", "--val-seeds", "2", "--epochs",
                  "4", "--stride", "5", "--bucket", "--keep-best", "--patience", "1",
                  "--lr-schedule", "cosine", "--out", str(out)])
    assert rc == 0
    logs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    best = min(logs, key=lambda g: g["val_ade_m"])["epoch"]
    assert torch.load(out / "model.pt", weights_only=True)["extra"]["best_epoch"] == best
    assert f'best epoch: {{"epoch": {best},' in capsys.readouterr().out
    assert logs[0]["lr"] == 3e-3 and all(g["lr"] < 3e-3 for g in logs[1:])
    assert len(logs) == 4 or logs[-1]["epoch"] - best == 1  # ran out, or stopped by patience


@pytest.mark.slow
def test_module_entry_point_help():
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "predictor.baselines.social_lstm", "--help"],
                         capture_output=True, text=True, timeout=120, check=False)
    assert out.returncode == 0 and "--train-seeds" in out.stdout and "--split-seeds" in out.stdout
