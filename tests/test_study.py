"""metrics.study: run plan, config checks and tables (the full study is a long job, not a test)."""

import numpy as np
import pytest

from metrics.evaluate import summarize_errors
from metrics.study import ABLATIONS, PRESETS, StudyConfig, _table, study_runs


def test_fine_tuning_runs_come_after_their_vehicle_model():
    runs = study_runs(PRESETS["cpu"])
    names = [r.name for r in runs]
    assert len(set(names)) == len(names)
    for i, r in enumerate(runs):
        if r.init:
            assert r.init in names[:i], r.name
    for atype in ("bicycle", "pedestrian"):
        for _, preset in ABLATIONS:
            assert f"{atype}_{preset}" in names
    assert {r.raster for r in runs} >= {"paper", "res_0_1", "res_0_3", "no_rotation",
                                        "no_traffic_lights", "no_lane_heading", "learned_colors"}


def test_paper_preset_is_the_paper_recipe():
    p = PRESETS["paper"]
    assert (p.raster_size, p.batch, p.lr, p.lr_decay_every) == (None, 64, 1e-4, 20_000)


def test_overlapping_seeds_rejected():
    with pytest.raises(ValueError, match="overlap"):
        StudyConfig(train_seeds=(0, 1), test_seeds=(1,))


def test_table_marks_missing_rows():
    n = 10
    res = {"err": np.ones((n, 60)), "valid": np.ones((n, 60), bool),
           "actor_type": ["bicycle"] * n, "predictor": ["UKF"] * n, "scenario": ["a"] * n}
    md = _table(summarize_errors(res, seed=0), ["UKF", "absent"], ["bicycle", "pedestrian"])
    assert "| UKF | 1.000 ±0.000 | 1.000 | 1.000 | 10 | — | — | — | — |" in md
    assert "| absent | — |" in md


def test_train_config_is_the_run_and_goes_whole_to_the_child(tmp_path, monkeypatch):
    """Each study run is one TrainConfig: the study's scale, the run's model and data; the child
    `predictor.train --config` reads back exactly that config."""
    import json

    import metrics.study as study
    from predictor.train import TrainConfig, load_config

    cfg = PRESETS["cpu"]
    data, runs = tmp_path / "data", tmp_path / "runs"
    by = {r.name: study.train_config(cfg, r, data, runs) for r in study_runs(cfg)}
    ft = by["pedestrian_finetuned"]
    assert ft.init == str(runs / "vehicle_fmnet_spatial" / "best.pt") and ft.raster_size == 64
    assert (ft.iterations, by["vehicle_alexnet_concat"].iterations) == (200, 250)
    assert by["vehicle_highway_fmnet_spatial"].data_dir == str(tmp_path / "data_highway")
    assert ft.test_scenarios == cfg.heldout_scenarios and ft.val_seeds == cfg.val_seeds
    paper = study.train_config(PRESETS["paper"], study_runs(PRESETS["paper"])[0], data, runs)
    assert paper.raster_size is None and paper.max_samples is None
    assert TrainConfig.from_json(json.loads(json.dumps(ft.as_json()))) == ft

    cmds = []
    monkeypatch.setattr(study, "_run", lambda cmd, log: cmds.append(cmd))
    spec = next(r for r in study_runs(cfg) if r.name == "pedestrian_finetuned")
    out = study.train_run(cfg, spec, data, runs, tmp_path / "log")
    assert cmds[-1][1:] == ["-m", "predictor.train", "--config", str(out / "train_config.json"),
                            "--no-progress"]
    assert load_config(out / "train_config.json") == ft
    assert json.loads((out / "done.json").read_text())["config"] == ft.as_json()
    study.train_run(cfg, spec, data, runs, tmp_path / "log")
    assert len(cmds) == 1  # done.json: never retrained
    (out / "done.json").unlink()
    (out / "last.pt").write_bytes(b"")
    study.train_run(cfg, spec, data, runs, tmp_path / "log")
    assert cmds[-1][-1] == "--resume"
