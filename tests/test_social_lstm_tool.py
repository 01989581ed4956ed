"""Social-LSTM as a tool on your own trajectories: text-file scenes (and file / folder paths),
bad values refused by file, line and column, multi-scene fit / predict that never mixes agents
across scenes, validation selection, early stopping, lr schedules, bucketed batches, progress
within an epoch, the constant-velocity baseline. The leave-one-out protocol (the `--scenes` CLI
and the docs example): tests/test_social_lstm_protocol.py."""

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from predictor.baselines import social_lstm as sl
from predictor.baselines.social_lstm import train as sl_train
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


@pytest.mark.slow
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
    thirds = sl.fit(train, TINY, epochs=6, lr=1e-2, lr_schedule="thirds", seed=0)
    assert [g["lr"] for g in thirds.history] == pytest.approx([1e-2] * 2 + [3e-3] * 2 + [9e-4] * 2)
    seven = sl.fit(train, TINY, epochs=7, lr=1e-2, lr_schedule="thirds", seed=0)  # two decays only
    assert [g["lr"] for g in seven.history] == pytest.approx([1e-2] * 3 + [3e-3] * 3 + [9e-4])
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


def test_progress_counts_windows_within_each_epoch(capsys, monkeypatch):
    """One bar over the windows of all epochs, redrawn batch by batch (every batch once the
    redraw interval is 0), with windows / s; silent by default; windows_per_s in the history."""
    rows = crowd_rows(4, 30, seed=5)
    quiet = sl.fit(rows, TINY, epochs=2, seed=0)
    assert capsys.readouterr().err == ""
    assert all(g["windows_per_s"] > 0 for g in quiet.history)
    monkeypatch.setattr(sl_train, "PROGRESS_INTERVAL_S", 0.0)
    result = sl.fit(rows, TINY, epochs=2, batch_size=4, seed=0, progress=True)
    n = result.train_windows
    assert n == len(sl.windows_from_scenes(sl.as_scenes(rows), TINY)) > 8
    err = capsys.readouterr().err
    assert f"{2 * n}/{2 * n}" in err and "win/s" in err and "epoch 2/2" in err
    counts = {int(c) for c in re.findall(r"\| *(\d+)/" + str(2 * n), err)}
    assert len(counts & set(range(1, n))) >= 2  # drawn within the first epoch, not only at its end


def test_bad_values_are_refused_with_file_line_and_column(tmp_path):
    """NaN / inf in every column, a frame off the others' grid and a duplicate agent, in a text
    file (file, line, column named) and in rows (row index named); nothing reaches the model."""
    good = crowd_rows(3, 20, seed=40)
    cases = {  # row index 4 is file line 6 (a comment line and 1-based lines)
        "x": (4, 2, np.nan, r"line 6, column x: nan is not a finite number"),
        "y": (4, 3, np.inf, r"line 6, column y: inf is not a finite number"),
        "frame": (4, 0, np.nan, r"line 6, column frame: nan is not a finite number"),
        "agent": (4, 1, np.nan, r"line 6, column agent_id: nan is not a finite number"),
    }
    for name, (i, j, value, message) in cases.items():
        rows = good.copy()
        rows[i, j] = value
        write_scene(tmp_path / f"{name}.txt", rows)
        with pytest.raises(ValueError, match=re.escape(str(tmp_path / f"{name}.txt")) + ": "
                           + message):
            sl.load_scene_file(tmp_path / f"{name}.txt")
        with pytest.raises(ValueError, match=message.replace("line 6", "row 4")):
            sl.Scene.from_rows(rows)
    odd = np.concatenate([good, [[65.0, 99, 0.0, 0.0]]])  # frames every 10, one at 65
    write_scene(tmp_path / "odd.txt", odd)
    with pytest.raises(ValueError, match=rf"line {len(odd) + 1}, column frame: frame 65 is off "
                                         r"the regular grid of step 10"):
        sl.load_scene_file(tmp_path / "odd.txt")
    twice = np.concatenate([good, good[2:3] + [0, 0, 1.0, 1.0]])
    write_scene(tmp_path / "twice.txt", twice)
    with pytest.raises(ValueError, match=rf"line 4 and line {len(twice) + 1}: agent "
                                         rf"{int(good[2, 1])} appears twice in frame"):
        sl.load_scene_file(tmp_path / "twice.txt")
    (tmp_path / "word.txt").write_text("0 1 2.0 3.0\n10 1 abc 3.0\n")
    with pytest.raises(ValueError, match=r"word.txt: line 2, column x: 'abc' is not a number"):
        sl.load_scene_file(tmp_path / "word.txt")
    sparse = [[f, 1, 0.1 * f, 0.0] for f in (0, 10, 30, 40, 60, 70, 90, 100, 120)]
    np.testing.assert_array_equal(sl.Scene.from_rows(sparse).frames, np.arange(0, 130, 10))


def test_nan_never_reaches_the_model_or_its_neighbours():
    """A Scene built by hand with a NaN position, NaN training windows and a diverging loss are
    each refused, where before they gave NaN predictions (the neighbours' too) or NaN weights."""
    rows = crowd_rows(4, 30, seed=6, spread_m=1.0, life=(30, 31))
    scene = sl.Scene.from_rows(rows, name="walk")
    xy = scene.xy_m.copy()
    xy[3, 1] = np.nan
    bad = dataclasses.replace(scene, xy_m=xy)
    model = sl.new_model(TINY, seed=0)
    with pytest.raises(ValueError, match=r"'walk': agent 2 at frame 30 has a non-finite position"):
        sl.predict(model, bad.crop(0, 8))
    with pytest.raises(ValueError, match="non-finite position"):
        sl.fit([bad], TINY, epochs=1, seed=0)
    preds = sl.predict(model, scene.crop(0, 8))
    assert all(np.isfinite(p).all() for p in preds.values())
    windows = sl.windows_from_scenes([scene], TINY)
    nan_xy = windows.xy_m.copy()
    nan_xy[0, 2, 0] = np.nan
    with pytest.raises(ValueError, match="training windows: 1 window"):
        sl.train_windows(model, sl.Windows(nan_xy, windows.valid), sl.TrainConfig(epochs=1),
                         seed=0)
    huge = windows.xy_m * 0 + np.where(np.arange(TINY.seq_len) % 2, 1e30, -1e30)[
        None, :, None, None].astype(np.float32)  # finite, but its squared error overflows
    with pytest.raises(ValueError, match=r"epoch 1, batch 1: the training loss is (inf|nan)"):
        sl.train_windows(sl.new_model(TINY, seed=0), sl.Windows(huge, windows.valid),
                         sl.TrainConfig(epochs=1), seed=0)
    for value in (np.nan, np.inf):
        with pytest.raises(ValueError, match="lr > 0"):
            sl.TrainConfig(lr=value)


def test_file_and_folder_paths_are_scenes(tmp_path):
    rows = [crowd_rows(5, 40, seed=s, spread_m=2.0) for s in (50, 51)]
    for i, r in enumerate(rows):
        write_scene(tmp_path / "set" / f"s{i}.txt", r)
    one = tmp_path / "set" / "s0.txt"
    result = sl.fit(str(one), TINY, val=[one, tmp_path / "set" / "s1.txt"], epochs=1, seed=0)
    again = sl.fit(rows[0], TINY, val=rows, epochs=1, seed=0)
    assert result.history[0]["val_ade_m"] == pytest.approx(again.history[0]["val_ade_m"],
                                                           rel=1e-4)
    observed = rows[0][rows[0][:, 0] < 80]
    write_scene(tmp_path / "obs.txt", observed)
    by_path = sl.predict(result.model, tmp_path / "obs.txt")
    by_rows = sl.predict(result.model, observed)
    assert sorted(by_path) == sorted(by_rows)
    for a in by_rows:
        np.testing.assert_allclose(by_path[a], by_rows[a], atol=1e-2)
    folder = sl.predict(result.model, tmp_path / "set")
    assert isinstance(folder, list) and len(folder) == 2
    assert sl.evaluate(result.model, tmp_path / "set")["count"] == sl.evaluate(
        result.model, rows)["count"] > 0
    with pytest.raises(FileNotFoundError, match="no such scene file"):
        sl.fit(tmp_path / "missing.txt", TINY, epochs=1, seed=0)
    with pytest.raises(ValueError, match="load_scene_file"):
        sl.as_scenes(np.array(3.0))


def test_constant_velocity_baseline_beside_the_model(capsys):
    """Straight walkers: constant velocity is exact, the untrained model is not; evaluate scores
    both on the same windows and prints them side by side; a gap uses the latest earlier frame."""
    rows = []
    for a in (1, 2, 3):
        v = np.array([0.5, -0.2]) * a
        rows += [(10.0 * k, a, 3.0 * a + v[0] * k, v[1] * k) for k in range(30)]
    rows = np.array(rows)
    observed = rows[rows[:, 0] < 80]
    cv = sl.constant_velocity(observed, TINY)
    assert sorted(cv) == [1, 2, 3]
    for a, pred in cv.items():
        v = np.array([0.5, -0.2]) * a
        np.testing.assert_allclose(pred, [3.0 * a, 0.0] + v * np.arange(8, 20)[:, None],
                                   atol=1e-5)  # windows hold float32
    model = sl.new_model(TINY, seed=0)
    scores = sl.evaluate(model, rows, verbose=True)
    assert scores["cv_ade_m"] < 1e-4 and scores["ade_m"] > 0.1 and scores["count"] == 3 * 11
    out = capsys.readouterr().out
    assert "Social-LSTM ADE" in out and "constant velocity ADE 0.00 m" in out
    assert "(33 windows)" in out
    gap = observed[~((observed[:, 0] == 60) & (observed[:, 1] == 1))]
    np.testing.assert_allclose(sl.constant_velocity(gap, TINY)[1], cv[1], atol=1e-5)


def test_train_config_checks():
    with pytest.raises(ValueError, match="epochs"):
        sl.TrainConfig(epochs=0)
    with pytest.raises(ValueError, match="patience"):
        sl.TrainConfig(patience=0)
    assert dataclasses.replace(sl.TrainConfig(), patience=2).needs_validation
