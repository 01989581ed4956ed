"""The leave-one-out protocol of docs/social_lstm.md on synthetic sets laid out as the ETH/UCY
download (<set>/{train,val,test}/*.txt, written here in the text format): the `--scenes`
training CLI (windows per split, test scores against constant velocity, its one-line errors)
and the docs example run as written."""

import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from predictor.baselines import social_lstm as sl
from tests.test_social_lstm_tool import DOC, crowd_rows, write_scene

torch.set_num_threads(1)  # other jobs share the machine


def write_fold(root: Path, sets: dict, *, seed: int) -> None:
    """A fold of the ETH/UCY download: root/{train,val,test}/<file>.txt, `sets` {split: names}."""
    for k, (split, names) in enumerate(sets.items()):
        for i, name in enumerate(names):
            write_scene(root / split / f"{name}.txt",
                        crowd_rows(8, 60, seed=seed + 10 * k + i, id0=100 * i))


FOLD = {"train": ["biwi_eth_train", "crowds_zara01_train", "students001_train"],
        "val": ["biwi_eth_val", "crowds_zara01_val"], "test": ["biwi_hotel"]}


@pytest.mark.slow
def test_training_cli_on_text_scenes(tmp_path, capsys):
    write_fold(tmp_path / "hotel", FOLD, seed=70)
    out = tmp_path / "run"
    rc = sl.main(["--scenes", str(tmp_path / "hotel"), "--out", str(out), "--epochs", "2",
                  "--keep-best", "--bucket", "--seed", "0"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    config = json.loads((out / "config.json").read_text())
    for split in ("train", "val", "test"):
        scenes = sl.load_scene_folder(tmp_path / "hotel" / split)
        assert config[f"{split}_windows"] == len(sl.windows_from_scenes(scenes, sl.ETH_UCY)) > 0
        assert config[f"{split}_scenes"] == FOLD[split]
        assert f"{split} {config[f'{split}_windows']:,} ({len(FOLD[split])} scenes)" in captured.err
    test = json.loads((out / "test.json").read_text())
    model = sl.load_checkpoint(out)
    want = sl.evaluate(model, tmp_path / "hotel" / "test")
    assert test == pytest.approx(want)
    assert "constant velocity ADE" in captured.out and "win/s" in captured.err
    assert len((out / "metrics.jsonl").read_text().splitlines()) == 2


def test_training_cli_scene_errors(tmp_path, capsys):
    write_fold(tmp_path / "hotel", FOLD, seed=80)
    cases = [
        (["--data", str(tmp_path / "hotel"), "--train-seeds", "0"], "looks like a text scene: "
         "train on text scenes with --scenes DIR"),
        (["--scenes", str(tmp_path / "hotel" / "train")], "train: no *.txt scene files (--scenes "
         "expects"),
        (["--scenes", str(tmp_path / "nowhere")], "no such scenes folder"),
        (["--scenes", str(tmp_path / "hotel"), "--train-seeds", "0"], "--train-seeds: options of "
         "--data"),
    ]
    for argv, message in cases:
        assert sl.main(argv + ["--out", str(tmp_path / "run"), "--epochs", "1"]) == 2
        err = capsys.readouterr().err
        assert message in err and len(err.strip().splitlines()) == 1, err
    (tmp_path / "hotel" / "val" / "biwi_eth_val.txt").write_text("0 1 nan 2\n")
    assert sl.main(["--scenes", str(tmp_path / "hotel"), "--out", str(tmp_path / "run")]) == 2
    assert "biwi_eth_val.txt: line 1, column x: nan" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_docs_leave_one_out_example_runs_as_written(tmp_path, monkeypatch, capsys):
    """The docs example, unchanged but for fewer epochs, on synthetic sets laid out as the ETH/UCY
    download (datasets/<set>/{train,val,test}/*.txt; univ's test holds two files): it trains on
    train/, validates on val/, scores test/ and prints the windows of each split."""
    text = DOC.read_text()
    code = re.search(r"<!-- example: leave-one-out -->\s*```python\n(.*?)```", text, re.S).group(1)
    assert "epochs=50" in code and 'HELD_OUT = "hotel"' in code
    code = code.replace("epochs=50", "epochs=3")
    tests = {"eth": ["biwi_eth"], "hotel": ["biwi_hotel"], "univ": ["students001", "students003"],
             "zara1": ["crowds_zara01"], "zara2": ["crowds_zara02"]}
    for k, (held, names) in enumerate(tests.items()):
        others = [n for h, ns in tests.items() if h != held for n in ns]
        write_fold(tmp_path / "datasets" / held, {"train": [f"{n}_train" for n in others],
                                                  "val": [f"{n}_val" for n in others],
                                                  "test": names}, seed=100 * k)
    monkeypatch.chdir(tmp_path)
    for held in ("hotel", "univ"):
        ns: dict = {}
        exec(compile(code.replace('HELD_OUT = "hotel"', f'HELD_OUT = "{held}"'), str(DOC),
                     "exec"), ns)
        assert [s.name for s in ns["test"]] == tests[held]
        assert len(ns["train"]) == len(ns["val"]) == 6 - len(tests[held])
        assert not {s.name for s in ns["train"] + ns["val"]} & set(tests[held])
        assert (tmp_path / "runs" / "slstm_loo" / held / "model.pt").is_file()
        result, scores = ns["result"], ns["scores"]
        assert result.train_windows == len(sl.windows_from_scenes(ns["train"], sl.ETH_UCY)) > 0
        assert result.val_windows == len(sl.windows_from_scenes(ns["val"], sl.ETH_UCY)) > 0
        assert scores["count"] == len(sl.windows_from_scenes(ns["test"], sl.ETH_UCY)) > 0
        assert np.isfinite(scores["ade_m"]) and np.isfinite(scores["cv_ade_m"])
        out = capsys.readouterr().out
        assert (f"{held}: {result.train_windows:,} training / {result.val_windows:,} validation"
                in out)
        assert f"constant velocity ADE {scores['cv_ade_m']:.2f} m" in out
        assert ns["preds"] and all(0 <= a < 100 for a in ns["preds"])  # the first test file's
        assert all(p.shape == (12, 2) for p in ns["preds"].values())
