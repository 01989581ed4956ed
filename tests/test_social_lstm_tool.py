"""Social-LSTM as a tool on your own trajectories: text-file scenes, multi-scene fit / predict
that never mixes agents across scenes, validation selection, early stopping, lr schedules,
bucketed batches, the per-epoch progress bar, and the leave-one-out example of
docs/social_lstm.md run as written on a synthetic ETH/UCY-like folder made here."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from predictor.baselines import social_lstm as sl
from predictor.baselines.social_lstm.train import batch_loss
from predictor.baselines.social_lstm.windows import batch_indices

torch.set_num_threads(1)  # other jobs share the machine

TINY = sl.SocialLSTMConfig(dt_s=0.4, obs_len=8, pred_len=12, grid_size=4, neighborhood_m=4.0,
                           hidden=24, embed=12, max_neighbors=4, neighbor_radius_m=6.0)
DOC = Path(__file__).resolve().parent.parent / "docs" / "social_lstm.md"


def crowd_rows(n_agents, n_frames, *, seed, frame_step=10, id0=1, spread_m=6.0, life=(24, 40)):
    """Rows (frame, agent, x, y) of walkers at 2.5 Hz that enter and leave at random frames,
    walking at 0.8-1.6 m/s with a slow turn."""
    rng = np.random.default_rng(seed)
    rows = []
    for a in range(n_agents):
        first = int(rng.integers(0, max(n_frames - life[0], 1)))
        last = min(n_frames, first + int(rng.integers(*life)))
        p, h = rng.uniform(-spread_m, spread_m, 2), rng.uniform(-np.pi, np.pi)
        v, turn = rng.uniform(0.8, 1.6), rng.uniform(-0.2, 0.2)
        for f in range(first, last):
            rows.append((f * frame_step, id0 + a, p[0], p[1]))
            p = p + v * 0.4 * np.array([np.cos(h), np.sin(h)])
            h += turn * 0.4
    return np.array(rows)


def write_scene(path: Path, rows: np.ndarray) -> None:
    """The ETH/UCY text format: frame, agent, x, y; tabs in even rows, spaces in odd ones."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [("\t" if i % 2 == 0 else "  ").join(
        [f"{r[0]:.1f}", f"{r[1]:.1f}", f"{r[2]:.3f}", f"{r[3]:.3f}"]) for i, r in enumerate(rows)]
    path.write_text("# frame agent x y\n" + "\n".join(lines) + "\n")


def test_scene_files_and_folders(tmp_path):
    rows = crowd_rows(3, 30, seed=0)
    write_scene(tmp_path / "sets" / "eth" / "test" / "biwi_eth.txt", rows)
    write_scene(tmp_path / "sets" / "hotel" / "test" / "biwi_hotel.txt", crowd_rows(2, 20, seed=1))
    scene = sl.load_scene_file(tmp_path / "sets" / "eth" / "test" / "biwi_eth.txt")
    scene.validate()
    assert scene.name == "biwi_eth" and scene.agent_ids.dtype == np.int64
    want = sl.Scene.from_rows(rows)
    np.testing.assert_array_equal(scene.valid, want.valid)
    np.testing.assert_allclose(scene.xy_m, want.xy_m, atol=1e-3)
    scenes = sl.load_scene_folder(tmp_path / "sets", pattern="*/test/*.txt")
    assert [s.name for s in scenes] == ["biwi_eth", "biwi_hotel"]
    head, tail = scene.split(0.8)
    f = len(scene.frames)
    assert len(head.frames) == round(0.8 * f) and len(head.frames) + len(tail.frames) == f
    assert head.frames[-1] + 10 == tail.frames[0]
    with pytest.raises(ValueError, match="fraction"):
        scene.split(1.0)
    write_scene(tmp_path / "sets" / "univ" / "val" / "biwi_eth.txt", rows)
    with pytest.raises(ValueError, match="several files named"):
        sl.load_scene_folder(tmp_path / "sets", pattern="**/*.txt")
    with pytest.raises(ValueError, match="no file matches"):
        sl.load_scene_folder(tmp_path / "sets", pattern="*.csv")
    with pytest.raises(FileNotFoundError):
        sl.load_scene_folder(tmp_path / "missing")
    (tmp_path / "bad.txt").write_text("1 2 3\n4 5 6\n")
    with pytest.raises(ValueError, match="bad.txt"):
        sl.load_scene_file(tmp_path / "bad.txt")


def test_scenes_are_never_mixed():
    """Two scenes over the same frames, place and ids: as one array they are rejected; as a list
    or a scene column each window only holds agents of its own scene, and predictions of a scene
    do not depend on the other scenes passed with it."""
    a = crowd_rows(4, 30, seed=2, spread_m=1.0, life=(30, 31))
    b = crowd_rows(4, 30, seed=3, spread_m=1.0, life=(30, 31))
    with pytest.raises(ValueError, match="twice"):
        sl.as_scenes(np.concatenate([a, b]))
    per_scene = [len(sl.windows_from_scenes([s], TINY)) for s in sl.as_scenes([a, b])]
    both = sl.windows_from_scenes(sl.as_scenes([a, b]), TINY)
    assert len(both) == sum(per_scene)
    assert both.n_agents().max() <= 4  # at most the 4 agents of the window's own scene
    merged = sl.Scene.from_rows(np.concatenate([a, b + [0, 100, 0, 0]]))  # the silent mix-up
    assert sl.windows_from_scenes([merged], TINY).n_agents().max() > both.n_agents().max()
    column = np.repeat(["zara", "hotel"], [len(a), len(b)])
    by_label = sl.as_scenes(np.concatenate([a, b]), scene=column)
    assert [s.name for s in by_label] == ["hotel", "zara"]
    model = sl.new_model(TINY, seed=0)
    observed = [a[a[:, 0] < 80], b[b[:, 0] < 80]]
    alone = sl.predict(model, observed[0])
    together = sl.predict(model, observed)
    labelled = sl.predict(model, np.concatenate(observed), scene=column[np.concatenate(
        [a[:, 0] < 80, b[:, 0] < 80])])
    assert isinstance(together, list) and sorted(labelled) == ["hotel", "zara"]
    assert sorted(alone) == sorted(together[0]) == sorted(labelled["zara"]) == [1, 2, 3, 4]
    for agent, pred in alone.items():
        assert pred.shape == (12, 2)
        np.testing.assert_allclose(together[0][agent], pred, atol=1e-5)
        np.testing.assert_allclose(labelled["zara"][agent], pred, atol=1e-5)
    with pytest.raises(ValueError, match="one label per row"):
        sl.as_scenes(a, scene=column)


def test_validation_selects_the_best_epoch_and_patience_stops():
    train = [crowd_rows(6, 40, seed=s) for s in (10, 11)]
    val = [crowd_rows(6, 40, seed=12)]
    result = sl.fit(train, TINY, val=val, epochs=40, patience=3, lr=3e-2, batch_size=16,
                    seed=0)
    ades = [g["val_ade_m"] for g in result.history]
    assert result.best_epoch == int(np.argmin(ades)) + 1
    assert result.stopped_early and len(result.history) == result.best_epoch + 3 < 40
    again = sl.evaluate(result.model, val)  # the model holds the best epoch's weights
    assert again["ade_m"] == pytest.approx(ades[result.best_epoch - 1], rel=1e-6)
    assert again["count"] == result.history[0]["val_count"] > 0
    last = sl.fit(train, TINY, val=val, epochs=result.best_epoch + 2, lr=3e-2, batch_size=16,
                  seed=0, keep_best=False)
    assert last.best_epoch == len(last.history) and not last.stopped_early
    assert sl.evaluate(last.model, val)["ade_m"] == pytest.approx(ades[-2], rel=1e-6)
    with pytest.raises(ValueError, match="need validation"):
        sl.fit(train, TINY, epochs=2, patience=1, seed=0)
    with pytest.raises(ValueError, match="validation scenes"):
        sl.fit(train, TINY, val=[crowd_rows(2, 10, seed=1)], epochs=2, seed=0)


def test_learning_rate_schedules():
    train, val = [crowd_rows(5, 30, seed=20)], [crowd_rows(5, 30, seed=21)]
    cosine = sl.fit(train, TINY, epochs=5, lr=1e-2, lr_schedule="cosine", seed=0)
    lrs = [g["lr"] for g in cosine.history]
    assert lrs[0] == 1e-2 and lrs[-1] == pytest.approx(1e-4) and np.all(np.diff(lrs) < 0)
    plateau = sl.fit(train, TINY, val=val, epochs=4, lr=1e-2, lr_schedule="plateau", seed=0)
    assert all(g["lr"] <= 1e-2 for g in plateau.history)
    assert "lr" not in sl.fit(train, TINY, epochs=1, seed=0).history[0]
    with pytest.raises(ValueError, match="need validation"):
        sl.fit(train, TINY, epochs=2, lr_schedule="plateau", seed=0)
    with pytest.raises(ValueError, match="lr_schedule"):
        sl.TrainConfig(lr_schedule="linear")


def test_bucketed_batches_cost_less_and_compute_the_same():
    windows = sl.windows_from_scenes(sl.as_scenes([crowd_rows(12, 40, seed=s) for s in (0, 1)]),
                                     TINY)
    n = windows.n_agents()
    assert n.min() >= 1 and len(np.unique(n)) > 1  # a mix of sparse and crowded windows
    batches = batch_indices(n, 16, rng=np.random.default_rng(0), bucket=True)
    assert np.array_equal(np.sort(np.concatenate(batches)), np.arange(len(windows)))
    assert all(len(np.unique(n[b])) == 1 for b in batches)
    padded = batch_indices(n, 16, rng=np.random.default_rng(0), bucket=False)
    assert np.array_equal(np.concatenate(padded), np.random.default_rng(0).permutation(len(n)))
    model = sl.new_model(TINY, seed=0)
    b = batches[0]
    xy, valid = torch.from_numpy(windows.xy_m[b]), torch.from_numpy(windows.valid[b])
    k = int(n[b[0]])
    full = batch_loss(model, xy, valid, teacher_forcing=False)
    cut = batch_loss(model, xy[:, :, :k], valid[:, :, :k], teacher_forcing=False)
    torch.testing.assert_close(cut, full, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(sl.rollout_windows(model, windows, bucket=True),
                               sl.rollout_windows(model, windows), atol=1e-4)


def test_progress_is_one_bar_per_run_and_off_by_default(capsys):
    rows = crowd_rows(4, 30, seed=5)
    sl.fit(rows, TINY, epochs=3, seed=0)
    assert capsys.readouterr().err == ""
    sl.fit(rows, TINY, epochs=3, batch_size=4, seed=0, progress=True)
    err = capsys.readouterr().err
    assert "3/3" in err and err.count("epochs:") <= 3 + 2  # updates per epoch, not per batch


def test_docs_leave_one_out_example_runs_as_written(tmp_path, monkeypatch):
    """The docs example, unchanged but for fewer epochs, on five synthetic scenes laid out as the
    ETH/UCY download (datasets/<set>/test/<scene>.txt)."""
    text = DOC.read_text()
    code = re.search(r"<!-- example: leave-one-out -->\s*```python\n(.*?)```", text, re.S).group(1)
    assert "epochs=50" in code
    code = code.replace("epochs=50", "epochs=3")
    names = {"eth": "biwi_eth", "hotel": "biwi_hotel", "univ": "students001",
             "zara1": "crowds_zara01", "zara2": "crowds_zara02"}
    for i, (folder, scene) in enumerate(names.items()):
        write_scene(tmp_path / "datasets" / folder / "test" / f"{scene}.txt",
                    crowd_rows(10, 120, seed=30 + i, id0=100 * i))
    monkeypatch.chdir(tmp_path)
    ns: dict = {}
    exec(compile(code, str(DOC), "exec"), ns)
    assert ns["HELD_OUT"] == "biwi_hotel" and [s.name for s in ns["test"]] == ["biwi_hotel"]
    assert len(ns["halves"]) == 4  # leave-one-out: every other scene trains and validates
    assert (tmp_path / "runs" / "slstm_loo" / "biwi_hotel" / "model.pt").is_file()
    assert ns["scores"]["count"] > 0 and np.isfinite(ns["scores"]["ade_m"])
    assert ns["preds"] and all(100 <= a < 200 for a in ns["preds"])  # hotel's agents only
    assert all(p.shape == (12, 2) for p in ns["preds"].values())


def test_train_config_checks():
    with pytest.raises(ValueError, match="epochs"):
        sl.TrainConfig(epochs=0)
    with pytest.raises(ValueError, match="patience"):
        sl.TrainConfig(patience=0)
    assert dataclasses.replace(sl.TrainConfig(), patience=2).needs_validation
