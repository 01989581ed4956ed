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


def test_three_training_seeds_per_vru_rasternet_row_in_the_cpu_preset(tmp_path):
    import metrics.study as study

    cfg = PRESETS["cpu"]
    runs = study_runs(cfg)
    names = [r.name for r in runs]
    assert cfg.model_seeds == (0, 1, 2)
    for s, tag in ((0, ""), (1, "_seed1"), (2, "_seed2")):
        spec = runs[names.index(f"pedestrian_no_rotation{tag}")]
        assert spec.seed == s
        assert study.train_config(cfg, spec, tmp_path, tmp_path).seed == s
    assert sum(n.startswith("vehicle_fmnet_spatial") for n in names) == 1  # vehicles: one seed
    with pytest.raises(ValueError, match="model_seeds"):
        StudyConfig(model_seeds=(1, 1))


def test_paired_delta_is_the_cluster_bootstrap_for_one_seed_and_wider_with_seed_noise():
    from metrics.displacement import cluster_bootstrap_ci
    from metrics.paper import paired_delta

    rng = np.random.default_rng(0)
    m = 400
    clusters = np.repeat(np.arange(40), 10)
    full = rng.gamma(2.0, 0.5, m)
    row = full + 0.1 + rng.normal(0, 0.05, m)
    mean, lo, hi = paired_delta(row[None], full[None], clusters, seed=3)
    assert (lo, hi) == cluster_bootstrap_ci(row - full, clusters, seed=3)
    assert mean == pytest.approx(np.mean(row - full)) and lo > 0
    # three seeds whose offsets scatter by 0.1 m: the interval must widen to cover seed noise
    rows = np.stack([row + d for d in (-0.1, 0.0, 0.1)])
    fulls = np.stack([full + d for d in (-0.1, 0.0, 0.1)])
    _, lo3, hi3 = paired_delta(rows, fulls, clusters, seed=3)
    assert hi3 - lo3 > 2 * (hi - lo)
    with pytest.raises(ValueError, match="sample axis"):
        paired_delta(row[None], full[None, :10], clusters)


@pytest.mark.parametrize("lo, hi, sign, want", [
    (0.02, 0.05, +1, "agrees"), (-0.05, -0.02, +1, "disagrees"), (-0.01, 0.03, +1, "inconclusive"),
    (-0.05, -0.02, -1, "agrees"), (0.02, 0.05, -1, "disagrees"),
    (-0.005, 0.008, 0, "agrees"), (0.02, 0.05, 0, "disagrees"), (-0.005, 0.03, 0, "inconclusive"),
    (0.02, 0.05, None, "no paper claim")])
def test_verdict_rule(lo, hi, sign, want):
    from metrics.paper import verdict

    assert verdict(lo, hi, sign, margin_m=0.01) == want


def _res(errors: dict, n_actors=30, per_actor=5):
    """An evaluate()-shaped result: every label scored on the same samples, in the same order."""
    n = n_actors * per_actor
    out = {k: [] for k in ("shard", "frame", "actor_id", "actor_type", "predictor")}
    err, valid = [], []
    for label, ade in errors.items():
        out["shard"] += ["s"] * n
        out["frame"] += list(np.tile(np.arange(per_actor), n_actors))
        out["actor_id"] += [f"a{i}" for i in np.repeat(np.arange(n_actors), per_actor)]
        out["actor_type"] += ["pedestrian"] * n
        out["predictor"] += [label] * n
        err.append(np.repeat(np.asarray(ade, float)[:, None], 60, axis=1))
        valid.append(np.ones((n, 60), bool))
    return out | {"err": np.concatenate(err), "valid": np.concatenate(valid)}


def test_verdict_rows_pair_the_same_samples_and_compute_the_verdict():
    from metrics.paper import FULL_ROW, verdict_rows, verdict_table

    rng = np.random.default_rng(1)
    full = rng.gamma(2.0, 0.3, 150)
    res = _res({FULL_ROW: full, "no rotation": full + 0.2, "learned colours": full,
                "RasterNet 0.1 m": full + rng.normal(0, 0.3, 150)})
    rows = verdict_rows(res, "pedestrian", {FULL_ROW: [FULL_ROW], "no rotation": ["no rotation"],
                                            "learned colours": ["learned colours"],
                                            "RasterNet 0.1 m": ["RasterNet 0.1 m"]},
                        scale="test")
    by = {r["row"]: r for r in rows}
    assert by["no rotation"]["delta_m"] == pytest.approx(0.2)
    assert by["no rotation"]["verdict"] == "agrees"  # the paper: worse without rotation
    assert by["no rotation"]["n"] == 150 and by["no rotation"]["actors"] == 30
    assert by["learned colours"]["verdict"] == "no paper claim"
    assert by["RasterNet 0.1 m"]["verdict"] == "inconclusive"  # noise around 0, paper: better
    md = verdict_table(rows)
    assert "**agrees**" in md and "**inconclusive**" in md and "test" in md
    shuffled = dict(res, frame=res["frame"][:150] + res["frame"][150:][::-1])
    with pytest.raises(ValueError, match="not scored on the samples"):
        verdict_rows(shuffled, "pedestrian", {FULL_ROW: [FULL_ROW], "no rotation": ["no rotation"]})


def test_paper_table_entries_name_their_source_and_only_sourced_numbers():
    from metrics.paper import FULL_ROW, PAPER_TABLE1, PAPER_TABLE2
    from metrics.study import ABLATIONS

    rows = {label for label, _ in ABLATIONS} | {"vehicle model fine-tuned",
                                                 "vehicle model, no fine-tuning"}
    for (row, atype), eff in PAPER_TABLE2.items():
        assert row in rows and atype in ("bicycle", "pedestrian") and eff.source
        assert eff.sign in (None, -1, 0, 1)
    # the three statements issue 11 corrects
    assert PAPER_TABLE2[("no lane heading", "bicycle")].sign == 0
    assert PAPER_TABLE2[("no lane heading", "pedestrian")].ade_m == 0.52
    assert PAPER_TABLE2[("vehicle model fine-tuned", "pedestrian")].sign == +1
    assert PAPER_TABLE2[("RasterNet 0.1 m", "pedestrian")].sign == -1
    assert PAPER_TABLE2[(FULL_ROW, "bicycle")].ade_m == 1.07 and PAPER_TABLE1 == {}


def test_social_lstm_step_trains_to_early_stopping_and_plots_its_curve(tmp_path, monkeypatch):
    import json

    import metrics.study as study
    from metrics.study_plots import learning_curve

    calls = []
    monkeypatch.setattr(study, "_run", lambda cmd, log: calls.append(cmd))
    cfg = PRESETS["cpu"]
    study.train_social_lstm(cfg, tmp_path / "data", tmp_path / "runs", tmp_path / "log")
    cmd = calls[0]
    for flag in ("--keep-best", "--bucket"):
        assert flag in cmd
    assert cmd[cmd.index("--val-seeds") + 1] == str(cfg.val_seeds[0])
    assert cmd[cmd.index("--patience") + 1] == "3" and cmd[cmd.index("--epochs") + 1] == "30"
    assert int(cmd[cmd.index("--max-windows") + 1]) >= 10 ** 9  # every training window
    log = tmp_path / "metrics.jsonl"
    log.write_text("".join(json.dumps({"epoch": e, "nll": 3.0 - e / 10, "val_ade_m": a}) + "\n"
                           for e, a in ((1, 1.2), (2, 1.0), (3, 1.1))))
    assert learning_curve(log, tmp_path / "curve.png") and (tmp_path / "curve.png").stat().st_size
    (tmp_path / "empty.jsonl").write_text("")
    assert not learning_curve(tmp_path / "empty.jsonl", tmp_path / "none.png")


def test_prefix_must_be_a_plain_name(tmp_path, capsys):
    from metrics.study import main

    assert main(["--preset", "tiny", "--out", str(tmp_path), "--prefix", "../escape"]) == 1
    assert "--prefix" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing started
