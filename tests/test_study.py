"""metrics.study.run: run plan, config checks and tables (the full study is a long job, not a test)."""

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from tests.eval_results import eval_result, modal_scores
from metrics.study.run import ABLATIONS, PRESETS, StudyConfig, _table, study_runs

ROOT = Path(__file__).resolve().parent.parent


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
    res = eval_result(err_m=np.ones((n, 60)), actor_type=["bicycle"] * n, predictor=["UKF"] * n)
    md = _table(res.summary_rows(seed=0), ["UKF", "absent"], ["bicycle", "pedestrian"])
    assert "| UKF | 1.000 ±0.000 | 1.000 | 1.000 | 10 | — | — | — | — |" in md
    assert "| absent | — |" in md


def test_train_config_is_the_run_and_goes_whole_to_the_child(tmp_path, monkeypatch):
    """Each study run is one TrainConfig: the study's scale, the run's model and data; the child
    `predictor.train --config` reads back exactly that config."""
    import json

    import metrics.study.run as study
    import metrics.study.training as training
    from predictor.train import TrainConfig, load_config

    cfg = PRESETS["cpu"]
    data, runs = tmp_path / "data", tmp_path / "runs"
    by = {r.name: study.train_config(cfg, r, data, runs) for r in study_runs(cfg)}
    ft = by["pedestrian_finetuned"]
    assert ft.init == str(runs / "vehicle_fmnet_spatial" / "best.pt") and ft.raster_size == 64
    assert (ft.iterations, by["vehicle_alexnet_concat"].iterations) == (8000, 1000)
    # the plateau schedule: x0.3 at 1/3 and 2/3 of the run, 20 validations, every sample
    assert (ft.lr_decay, ft.lr_decays_per_run, ft.val_every, ft.val_max_samples) == (
        0.3, 3, 400, 4096)
    assert ft.max_samples is None and ft.workers == 0
    veh = by["vehicle_alexnet_concat"]
    assert (veh.val_every, veh.val_max_samples, veh.lr_decays_per_run) == (50, 1024, 3)
    assert (ft.raster_min_box_px, ft.raster_min_tl_px, ft.raster_cache) == (2.0, 4.0, None)
    cached = study.train_config(cfg, study_runs(cfg)[0], data, runs, tmp_path / "rc")
    assert cached.raster_cache == str(tmp_path / "rc")
    assert by["vehicle_highway_fmnet_spatial"].data_dir == str(tmp_path / "data_highway")
    assert ft.test_scenarios == cfg.heldout_scenarios and ft.val_seeds == cfg.val_seeds
    paper = study.train_config(PRESETS["paper"], study_runs(PRESETS["paper"])[0], data, runs)
    assert paper.raster_size is None and paper.max_samples is None
    assert TrainConfig.from_json(json.loads(json.dumps(ft.as_json()))) == ft

    cmds = []
    monkeypatch.setattr("metrics.study.training._run", lambda cmd, log: cmds.append(cmd))
    spec = next(r for r in study_runs(cfg) if r.name == "pedestrian_finetuned")
    out = training.train_run(cfg, spec, data, runs, tmp_path / "log")
    assert cmds[-1][1:] == ["-m", "predictor.train", "--config", str(out / "train_config.json"),
                            "--no-progress"]
    assert load_config(out / "train_config.json") == ft
    assert json.loads((out / "done.json").read_text())["config"] == ft.as_json()
    training.train_run(cfg, spec, data, runs, tmp_path / "log")
    assert len(cmds) == 1  # done.json: never retrained
    (out / "done.json").unlink()
    (out / "last.pt").write_bytes(b"")
    training.train_run(cfg, spec, data, runs, tmp_path / "log")
    assert cmds[-1][-1] == "--resume"


def test_two_training_seeds_per_vru_rasternet_row_in_the_cpu_preset(tmp_path):
    import metrics.study.run as study

    cfg = PRESETS["cpu"]
    runs = study_runs(cfg)
    names = [r.name for r in runs]
    assert cfg.model_seeds == (0, 1)  # three before the plateau schedule; cut to fit ~6 h
    for s, tag in ((0, ""), (1, "_seed1")):
        spec = runs[names.index(f"pedestrian_no_rotation{tag}")]
        assert spec.seed == s
        assert study.train_config(cfg, spec, tmp_path, tmp_path).seed == s
    assert sum(n.startswith("vehicle_fmnet_spatial") for n in names) == 1  # vehicles: one seed
    with pytest.raises(ValueError, match="model_seeds"):
        StudyConfig(model_seeds=(1, 1))


def test_paired_delta_is_the_cluster_bootstrap_for_one_seed_and_wider_with_seed_noise():
    from metrics.scoring.displacement import cluster_bootstrap_ci
    from metrics.study.paper import paired_delta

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


@pytest.mark.parametrize("lo, hi, paper_delta, want", [
    (0.02, 0.05, +0.02, "agrees"), (-0.05, -0.02, +0.04, "disagrees"),
    (-0.01, 0.03, +0.02, "inconclusive"), (-0.05, -0.02, -0.02, "agrees"),
    (0.02, 0.05, -0.05, "disagrees"),
    (-0.005, 0.008, 0.0, "agrees"), (0.02, 0.05, 0.0, "disagrees"), (-0.005, 0.03, 0.0, "inconclusive"),
    (0.02, 0.05, +0.01, "within the paper's rounding"),
    (-0.05, -0.02, -0.01, "within the paper's rounding"),
    (0.02, 0.05, None, "not in the paper")])
def test_verdict_rule_reads_the_papers_rounding(lo, hi, paper_delta, want):
    from metrics.study.paper import verdict

    assert verdict(lo, hi, paper_delta, margin_m=0.01) == want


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
    return eval_result(**out, err_m=np.concatenate(err), valid=np.concatenate(valid))


def test_verdict_rows_pair_the_same_samples_and_compute_the_verdict():
    from metrics.study.paper import FULL_ROW, verdict_rows
    from metrics.study.verdict_pages import verdict_table

    rng = np.random.default_rng(1)
    full = rng.gamma(2.0, 0.3, 150)
    res = _res({FULL_ROW: full, "no rotation": full + 0.2, "learned colours": full,
                "RasterNet 0.1 m": full + rng.normal(0, 0.3, 150),
                "highway-env vehicle model fine-tuned": full - 0.1})
    rows = verdict_rows(res, "pedestrian", {FULL_ROW: [FULL_ROW], "no rotation": ["no rotation"],
                                            "learned colours": ["learned colours"],
                                            "RasterNet 0.1 m": ["RasterNet 0.1 m"],
                                            "highway-env vehicle model fine-tuned":
                                                ["highway-env vehicle model fine-tuned"]},
                        scale="test")
    by = {(r["row"], r["metric"]): r for r in rows}
    assert {m for _, m in by} == {"ade", "de1", "de5"}  # every Table II column
    assert by[("no rotation", "ade")]["delta_m"] == pytest.approx(0.2)
    assert by[("no rotation", "de5")]["delta_m"] == pytest.approx(0.2)
    assert by[("no rotation", "ade")]["verdict"] == "agrees"  # the paper: 0.58 vs 0.52
    assert by[("no rotation", "ade")]["n"] == 150 and by[("no rotation", "ade")]["actors"] == 30
    # learned colours, pedestrians: 0.53 vs 0.52 is one rounding step; @1s 0.18 vs 0.18 a tie
    lc = by[("learned colours", "ade")]
    assert lc["verdict"] == "within the paper's rounding" and lc["reading"] == "rounding"
    assert lc["claim_sign"] == +1 and "Sec. IV-B" in lc["source"]
    assert by[("learned colours", "de1")]["reading"] == "tie"
    assert by[("learned colours", "de1")]["verdict"] == "agrees"  # identical errors: delta 0
    assert by[("RasterNet 0.1 m", "de5")]["verdict"] == "inconclusive"  # noise; paper -0.03
    hw = by[("highway-env vehicle model fine-tuned", "ade")]
    assert hw["verdict"] == "not in the paper" and hw["paper_delta_m"] is None
    md = verdict_table(rows)
    assert "**agrees**" in md and "**within the paper's rounding**" in md and "@5s" in md
    shuffled = dataclasses.replace(res, frame=np.r_[res.frame[:150], res.frame[150:][::-1]])
    with pytest.raises(ValueError, match="not scored on the samples"):
        verdict_rows(shuffled, "pedestrian", {FULL_ROW: [FULL_ROW], "no rotation": ["no rotation"]})


def test_claim_rows_compare_rows_with_each_other():
    from metrics.study.paper import FULL_ROW, claim_rows

    rng = np.random.default_rng(2)
    full = rng.gamma(2.0, 0.3, 150)
    res = _res({FULL_ROW: full, "UKF": full + 0.5, "Social-LSTM": full + 0.3,
                "vehicle model, no fine-tuning": full + 1.0})
    rows = claim_rows(res, "pedestrian", {FULL_ROW: [FULL_ROW], "vehicle model, no fine-tuning":
                                          ["vehicle model, no fine-tuning"]})
    by = {(r["row"], r["ref"], r["metric"]): r for r in rows}
    assert by[(FULL_ROW, "UKF", "ade")]["delta_m"] == pytest.approx(-0.5)
    assert by[(FULL_ROW, "UKF", "ade")]["verdict"] == "agrees"  # finding 1
    assert by[("vehicle model, no fine-tuning", "UKF", "de1")]["verdict"] == "agrees"  # 9
    # finding 2: 0.53 vs 0.52 is one step; @1s 0.29 vs 0.18 a direction ours agrees with
    assert by[("Social-LSTM", FULL_ROW, "ade")]["verdict"] == "within the paper's rounding"
    assert by[("Social-LSTM", FULL_ROW, "de1")]["verdict"] == "agrees"
    assert {r["finding"] for r in rows} == {1, 2, 9}
    assert not any(r["actor_type"] == "bicycle" for r in rows)
    assert claim_rows(res, "bicycle", {FULL_ROW: [FULL_ROW]}) == []


def test_from_json_rewrites_the_verdict_pages_of_a_committed_study(tmp_path, capsys):
    import shutil

    from metrics.study.run import main

    # the study committed before 24 Dec 2026, whose JSON kept no per-sample errors
    shutil.copy(ROOT / "tests" / "expect" / "study_unpaired.md", tmp_path / "study.md")
    assert main(["--from-json", str(ROOT / "tests" / "expect" / "study_unpaired.json"),
                 "--results", str(tmp_path)]) == 0
    page = (tmp_path / "study_verdicts.md").read_text()
    assert "unpaired bound" in page and "no per-sample errors" in page
    assert "within the paper's rounding" in page and "Reached in" in page
    assert "no lane headings: bicyclists slightly worse" in page  # the listed conflict
    assert "RasterNet 0.1 m preset (64 px: 0.47 m/px)" in page
    assert "| RasterNet 0.1 m |" not in page
    md = (tmp_path / "study.md").read_text()
    assert "### Claims between rows" in md and "| RasterNet 0.3 m preset (64 px: 1.41 m/px) |" in md
    assert md.count("## Verdicts: each row") == 1 and "## Table I ADE" in md
    (tmp_path / "bad.json").write_text("{}")
    assert main(["--from-json", str(tmp_path / "bad.json"), "--results", str(tmp_path)]) == 1
    assert "bad.json: not a metrics.study JSON" in capsys.readouterr().err


def test_resolution_rows_are_labelled_with_their_real_resolution():
    from metrics.study.labels import display_label, relabel_markdown

    assert display_label("RasterNet 0.1 m", 64) == "RasterNet 0.1 m preset (64 px: 0.47 m/px)"
    assert display_label("RasterNet 0.3 m [seed 1]", 64).endswith("(64 px: 1.41 m/px) [seed 1]")
    assert display_label("RasterNet 0.2 m (paper)", None) == "RasterNet 0.2 m (paper)"
    assert display_label("no rotation", 64) == "no rotation"
    text = "| RasterNet 0.2 m (paper) @ campus | 1 |\n| RasterNet MTP (M = 3) | 2 |"
    once = relabel_markdown(text, 64)
    assert "| RasterNet 0.2 m (paper) preset (64 px: 0.94 m/px) @ campus |" in once
    assert relabel_markdown(once, 64) == once and "| RasterNet MTP (M = 3) |" in once


def test_social_lstm_step_trains_to_early_stopping_and_plots_its_curve(tmp_path, monkeypatch):
    import json

    import metrics.study.run as study
    from metrics.study.plots import learning_curve

    calls = []
    monkeypatch.setattr("metrics.study.training._run", lambda cmd, log: calls.append(cmd))
    cfg = PRESETS["cpu"]
    study.train_social_lstm(cfg, tmp_path / "data", tmp_path / "runs", tmp_path / "log")
    cmd = calls[0]
    for flag in ("--keep-best", "--bucket"):
        assert flag in cmd
    assert cmd[cmd.index("--val-seeds") + 1] == str(cfg.val_seeds[0])
    # 30 epochs over a 10k-window subset, 8k validation windows, lr x0.3 after epochs 10 and 20;
    # the patience of 30 never stops it (the curve's plateau verdict judges it)
    assert cmd[cmd.index("--lr-schedule") + 1] == "thirds"
    assert cmd[cmd.index("--patience") + 1] == "30" and cmd[cmd.index("--epochs") + 1] == "30"
    assert cmd[cmd.index("--max-windows") + 1] == "10000"
    assert cmd[cmd.index("--val-max-windows") + 1] == "8000"
    log = tmp_path / "metrics.jsonl"
    log.write_text("".join(json.dumps({"epoch": e, "nll": 3.0 - e / 10, "val_ade_m": a}) + "\n"
                           for e, a in ((1, 1.2), (2, 1.0), (3, 1.1))))
    assert learning_curve(log, tmp_path / "curve.png") and (tmp_path / "curve.png").stat().st_size
    (tmp_path / "empty.jsonl").write_text("")
    assert not learning_curve(tmp_path / "empty.jsonl", tmp_path / "none.png")


def test_prefix_must_be_a_plain_name(tmp_path, capsys):
    from metrics.study.run import main

    assert main(["--preset", "tiny", "--out", str(tmp_path), "--prefix", "../escape"]) == 1
    assert "--prefix" in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing started


# ----------------------------------------------------------------------------- RasterNet MTP row

def test_mtp_row_is_the_full_rasternet_with_three_modes_for_both_types_and_every_seed(tmp_path):
    import metrics.study.run as study
    from metrics.study.modal import MTP_MODES

    cfg = PRESETS["cpu"]
    runs = {r.name: r for r in study_runs(cfg)}
    for atype in ("bicycle", "pedestrian"):
        for tag, s in (("", 0), ("_seed1", 1)):
            mtp, full = runs[f"{atype}_mtp3{tag}"], runs[f"{atype}_paper{tag}"]
            assert (mtp.modes, mtp.seed, mtp.actor_type) == (MTP_MODES, s, atype) == (3, s, atype)
            assert dataclasses.replace(mtp, name=full.name, modes=1) == full  # only the head differs
            tc = study.train_config(cfg, mtp, tmp_path, tmp_path)
            assert tc.modes == 3 and tc.raster == "paper" and (tc.arch, tc.fusion) == (
                "fmnet", "spatial")
    assert all(r.modes == 1 for r in runs.values() if "mtp" not in r.name)


def _res_modal(errors: dict, min_ade: dict, n_actors=30, per_actor=5):
    """`_res` with the multimodal columns of `metrics.evaluate` (min_ade given, min_fde and miss
    from it)."""
    res = _res(errors, n_actors, per_actor)
    mins = np.concatenate([np.asarray(min_ade.get(k, v), float) for k, v in errors.items()])
    ok = np.ones(len(mins), bool)
    return dataclasses.replace(res, modal=modal_scores(
        {"min_ade": (mins, ok), "min_fde": (2 * mins, ok),
         "miss": ((2 * mins > 2.0).astype(float), ok)}, len(mins)))


def test_paired_mtp_rows_are_paired_deltas_on_the_same_samples():
    from metrics.study.paper import FULL_ROW, paired_delta
    from metrics.study.modal import MTP_ROW, paired_markdown, paired_rows

    rng = np.random.default_rng(2)
    full = rng.gamma(2.0, 0.3, 150)
    res = _res_modal({FULL_ROW: full, MTP_ROW: full + 0.25}, {MTP_ROW: full - 0.1})
    rows = {r["metric"]: r for r in paired_rows(res, "pedestrian", [MTP_ROW], [FULL_ROW])}
    assert list(rows) == ["ade", "min_ade", "min_fde", "miss"]
    assert rows["ade"]["delta"] == pytest.approx(0.25) and rows["ade"]["reading"] == "MTP higher"
    assert rows["min_ade"]["delta"] == pytest.approx(-0.1) and rows["min_ade"]["reading"] == "MTP lower"
    clusters = np.array([f"s/{a}" for a in res.actor_id[:150]], dtype=object)
    want = paired_delta((full - 0.1)[None], full[None], clusters, seed=0)
    assert (rows["min_ade"]["delta"], rows["min_ade"]["lo"], rows["min_ade"]["hi"]) == want
    assert rows["min_ade"]["full_mean"] == pytest.approx(full.mean())  # M = 1: minADE_1 = ADE
    assert rows["ade"]["n"] == 150 and rows["ade"]["actors"] == 30
    md = paired_markdown(list(rows.values()))
    assert "**MTP lower**" in md and "**MTP higher**" in md and "minADE_M (m)" in md
    assert paired_rows(res, "bicycle", [MTP_ROW], [FULL_ROW]) == []
    shuffled = dataclasses.replace(res, frame=np.r_[res.frame[:150], res.frame[150:][::-1]])
    with pytest.raises(ValueError, match="not scored on the samples"):
        paired_rows(shuffled, "pedestrian", [MTP_ROW], [FULL_ROW])


def _toy_shards(data):
    """Three code-written shards (seeds 0, 1, 2) of walking pedestrians and riding cyclists."""
    import pyarrow as pa

    from sim.dataset import write_shard
    from sim.types import DT_S, ActorType
    from tests.test_data import _actor_rows, toy_map

    for seed in (0, 1, 2):
        rng = np.random.default_rng(seed)
        frames = np.arange(90, dtype=np.int64)
        parts = []
        for i, (atype, v) in enumerate([(ActorType.PEDESTRIAN, 1.3)] * 3 +
                                       [(ActorType.BICYCLE, 4.0)] * 2):
            sign = 1 if i % 2 == 0 else -1
            vel = np.array([sign * v * rng.uniform(0.7, 1.3), rng.uniform(-0.1, 0.1)])
            parts.append(_actor_rows(rng, f"a{seed}_{i}", atype,
                                     np.array([rng.uniform(-30, 30), sign * 5.5]), vel, frames))
        parts.append(_actor_rows(rng, "veh_0", ActorType.VEHICLE, np.array([-60.0, -2.0]),
                                 np.array([8.0, 0.0]), frames))
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
        tracks = pa.table({k: pa.array(v.tolist() if v.dtype == object else v)
                           for k, v in cols.items()})
        signals = pa.table({"frame": frames, "tls_id": ["tls"] * 90,
                            "link_index": np.zeros(90, np.int32), "state": ["G"] * 90})
        write_shard(data, f"toy_s{seed}", toy_map(), tracks, signals,
                    {"scenario": "toy", "seed": seed, "dt_s": DT_S})


@pytest.mark.slow
def test_study_trains_the_mtp_row_and_reports_it_beside_the_unimodal_rasternet(tmp_path,
                                                                                monkeypatch):
    """run_study end to end at toy scale: the MTP run and the full RasterNet are really trained
    (`predictor.train --config` children, 4 iterations); every other run of the plan is stood
    in for by those two checkpoints (training them all is the study's long job), Social-LSTM by
    cv. The report must carry the MTP row in Table II, the paired MTP rows and the multimodal
    table, and leave the paper verdicts to the unimodal rows."""
    import json

    import metrics.study.run as study
    import predictor.predictors as registry
    from metrics.study.paper import FULL_ROW
    from metrics.study.modal import MTP_ROW
    from tests.test_data import TINY

    out, results = tmp_path / "out", tmp_path / "results"
    _toy_shards(out / "data")
    cfg = StudyConfig(scenarios=("toy",), heldout_scenarios=(), train_seeds=(0,), val_seeds=(1,),
                      test_seeds=(2,), raster_size=TINY, iterations=4, vehicle_iterations=4,
                      batch=4, val_every=2, val_max_samples=8, workers=0, eval_stride=5,
                      max_samples=None, highway_env=None)
    import metrics.study.training as training

    real_train, real_make = training.train_run, registry.make_predictor
    trained = []

    def train_run(cfg_, spec, data, runs, log, raster_cache=None, study_log=None):
        if spec.name in ("pedestrian_paper", "pedestrian_mtp3"):
            trained.append(spec.name)
            return real_train(cfg_, spec, data, runs, log, raster_cache, study_log)
        return runs / spec.name

    def make_predictor(spec):
        if spec.startswith("fmnet="):
            run = "pedestrian_mtp3" if "_mtp3" in spec else "pedestrian_paper"
            return real_make(f"fmnet={out / 'runs' / run}")
        return real_make("cv" if spec.startswith("social_lstm=") else spec)

    (out / "runs" / "social_lstm").mkdir(parents=True)
    (out / "runs" / "social_lstm" / "metrics.jsonl").write_text("")
    monkeypatch.setattr(study, "ensure_data", lambda *a: None)
    monkeypatch.setattr(training, "train_run", train_run)
    monkeypatch.setattr(study, "train_social_lstm", lambda cfg_, d, runs, log: runs / "social_lstm")
    monkeypatch.setattr(registry, "make_predictor", make_predictor)
    md = study.run_study(cfg, out, results, ["--preset", "toy"], "toy", prefix="t")
    assert sorted(trained) == ["pedestrian_mtp3", "pedestrian_paper"]
    run = json.loads((out / "runs" / "pedestrian_mtp3" / "run.json").read_text())
    assert run["model_config"]["modes"] == 3  # the study's modes reached the trainer
    doc = json.loads((results / "t.json").read_text())
    # the training record: every run has a line, the trained ones their epochs and a curve
    training = {r["run"]: r for r in doc["training"]}
    assert set(training) >= {r.name for r in study.study_runs(cfg)}
    ped = training["pedestrian_paper"]
    assert ped["length"] == 4 and ped["epochs"] == pytest.approx(16 / ped["train_samples"])
    assert ped["plateaued"] is False  # 2 validation points: too few to judge
    assert training["bicycle_paper"]["reason"].startswith("no training record")
    assert "## Training: iterations, epochs and plateau" in md
    assert "| pedestrian_paper | pedestrian | 4 it |" in md
    assert (results / "t_val_curves_pedestrian.png").stat().st_size > 0
    modal = {(r["actor_type"], r["predictor"]): r for r in doc["multimodal"]}
    for atype in ("bicycle", "pedestrian"):
        mtp, full = modal[(atype, MTP_ROW)], modal[(atype, FULL_ROW)]
        assert (mtp["modes"], full["modes"]) == (3, 1) and mtp["n"] == full["n"] > 0
        assert mtp["min_ade"] <= mtp["ade"] + 1e-9 and full["min_ade"] == pytest.approx(full["ade"])
        main_row = next(r for r in doc["table2"] if (r["actor_type"], r["predictor"]) == (
            atype, MTP_ROW))
        assert main_row["ade"] == pytest.approx(mtp["ade"])  # the main table: most likely mode
        paired = {r["metric"]: r for r in doc["multimodal_paired"] if r["actor_type"] == atype}
        assert set(paired) == {"ade", "min_ade", "min_fde", "miss"}
        assert paired["ade"]["row_mean"] == pytest.approx(mtp["ade"])
        assert paired["min_ade"]["full_mean"] == pytest.approx(full["ade"])
        assert paired["min_ade"]["delta"] == pytest.approx(mtp["min_ade"] - full["ade"])
        assert paired["ade"]["lo"] <= paired["ade"]["delta"] <= paired["ade"]["hi"]
    assert all(v["row"] != MTP_ROW for v in doc["verdicts"])  # no paper claim typed for it
    # a fresh run writes the full set: every Table II column paired, and the between-row claims
    assert {v["metric"] for v in doc["verdicts"]} == {"ade", "de1", "de5"}
    assert all(v["pairing"] == "paired" for v in doc["verdicts"] + doc["claims"])
    assert {(c["row"], c["ref"]) for c in doc["claims"]} >= {(FULL_ROW, "UKF"),
                                                            (FULL_ROW, "Social-LSTM")}
    page = (results / "t_verdicts.md").read_text()
    assert "## Claims between rows" in page and "## Ties: can our interval agree" in page
    assert "no lane headings: bicyclists slightly worse" in page and "unpaired" not in page
    assert f"## {MTP_ROW} beside the unimodal RasterNet" in md and "### Multimodal scores" in md
    assert f"| {MTP_ROW} |" in md and "minADE_M (m)" in md and "miss rate @2 m" in md
    assert (results / "t.md").read_text() == md


def test_a_finished_run_is_reused_only_with_the_same_training_config(tmp_path):
    import json as _json

    from metrics.study.training import _check_done

    done = tmp_path / "run" / "done.json"
    done.parent.mkdir()
    cfg = {"iterations": 1000, "head_form": "paper", "raster_cache": "/a", "workers": 1}
    done.write_text(_json.dumps({"config": cfg}))
    _check_done(done, dict(cfg, raster_cache="/elsewhere", workers=4))  # not in the result
    with pytest.raises(ValueError, match="iterations=1000.*wants 200"):
        _check_done(done, dict(cfg, iterations=200))
    old = {k: v for k, v in cfg.items() if k != "head_form"}  # a run.json from before head_form
    done.write_text(_json.dumps({"config": old}))
    with pytest.raises(ValueError, match="head_form=None"):
        _check_done(done, cfg)
    done.write_text("{")
    with pytest.raises(ValueError, match="not readable"):
        _check_done(done, cfg)


def test_train_runs_runs_children_side_by_side_and_waits_for_init(tmp_path, monkeypatch):
    """`parallel` runs at a time; a fine-tuned run starts only after the run it starts from has
    finished; a failure stops new starts and is raised after the runs in flight end."""
    import threading
    import time

    import metrics.study.training as training

    cfg = dataclasses.replace(PRESETS["tiny"], parallel=2)
    plan = study_runs(cfg)
    events, lock, live, peak = [], threading.Lock(), [0], [0]

    def fake(cfg_, spec, data, runs, log, raster_cache=None, study_log=None):
        with lock:
            events.append(("start", spec.name))
            live[0] += 1
            peak[0] = max(peak[0], live[0])
        time.sleep(0.01)
        with lock:
            live[0] -= 1
            events.append(("end", spec.name))
        return runs / spec.name

    monkeypatch.setattr(training, "train_run", fake)
    training.train_runs(cfg, plan, tmp_path, tmp_path / "runs", tmp_path / "log", progress=False)
    assert peak[0] == 2 and sorted(n for e, n in events if e == "end") == sorted(r.name for r in plan)
    for r in plan:
        if r.init:
            assert events.index(("end", r.init)) < events.index(("start", r.name)), r.name
    # a fine-tuned run next in line still waits for its (slow) init run, with a free slot
    by = {r.name: r for r in plan}
    pair = [by["vehicle_fmnet_spatial"], by["pedestrian_finetuned"]]

    def slow_init(cfg_, spec, *a, **k):
        if spec.name == "vehicle_fmnet_spatial":
            time.sleep(0.2)
        return fake(cfg_, spec, *a, **k)

    events.clear()
    monkeypatch.setattr(training, "train_run", slow_init)
    training.train_runs(cfg, pair, tmp_path, tmp_path / "runs", tmp_path / "log", progress=False)
    assert events == [("start", "vehicle_fmnet_spatial"), ("end", "vehicle_fmnet_spatial"),
                      ("start", "pedestrian_finetuned"), ("end", "pedestrian_finetuned")]

    def failing(cfg_, spec, *a, **k):
        if spec.name in (plan[0].name, plan[1].name):
            time.sleep(0.05 if spec.name == plan[1].name else 0)
            raise RuntimeError(f"boom {spec.name}")
        return fake(cfg_, spec, *a, **k)

    events.clear()
    monkeypatch.setattr(training, "train_run", failing)
    with pytest.raises(RuntimeError, match=f"boom {plan[0].name}"):  # the first failure
        training.train_runs(cfg, plan, tmp_path, tmp_path / "runs", tmp_path / "log",
                            progress=False)
    assert not events  # both slots failed: nothing new started after the first failure
    logged = (tmp_path / "log").read_text()
    assert f"failed {plan[0].name}: RuntimeError" in logged  # every failure in the study log
    assert f"failed {plan[1].name}: RuntimeError" in logged
    orphan = [dataclasses.replace(plan[0], name="ft", init="not_in_plan")]
    with pytest.raises(RuntimeError, match="not in the study's plan"):
        training.train_runs(cfg, orphan, tmp_path, tmp_path / "runs", tmp_path / "log",
                            progress=False)


def test_training_record_reads_each_run_and_social_lstm_epochs(tmp_path):
    """The study page's Training section: the shipped runs' own files give their length, best
    validation ADE and plateau verdict (models/README.md has the same numbers)."""
    from metrics.study.convergence import curve_plots, section, training_rows
    from metrics.study.run import StudyRun

    models = Path(__file__).resolve().parents[1] / "models"
    plan = [StudyRun("fmnet_pedestrian", "pedestrian"), StudyRun("fmnet_bicycle", "bicycle")]
    rows = training_rows(plan, models, models / "social_lstm")
    ped, bike, slstm = rows
    assert (ped["length"], ped["unit"], ped["plateaued"]) == (12000, "iteration", True)
    assert ped["best_val_ade_m"] == pytest.approx(0.607, abs=5e-4)
    assert ped["gain"] == pytest.approx(0.0069, abs=1e-4) and ped["epochs"] is None  # no count
    assert (slstm["unit"], slstm["length"], slstm["train_samples"]) == ("epoch", 30, 10000)
    assert slstm["plateaued"] is False and slstm["epochs"] == 30
    md = section(rows, curve_plots(rows, plan, models, tmp_path, "t", models / "social_lstm"))
    assert "**2 of 3 runs plateaued.**" in md
    assert "| fmnet_pedestrian | pedestrian | 12,000 it | — | — | 0.607 | +0.69 % | yes |" in md
    assert "| social_lstm | social_lstm | 30 epochs | 10,000 | 30.0 |" in md
    assert {p.name for p in tmp_path.iterdir()} == {
        "t_val_curves_pedestrian.png", "t_val_curves_bicycle.png", "t_val_curves_social_lstm.png"}


def test_study_knows_every_social_lstm_schedule():
    from metrics.study.config import SOCIAL_LSTM_SCHEDULES
    from predictor.baselines.social_lstm.config import LR_SCHEDULES

    assert SOCIAL_LSTM_SCHEDULES == LR_SCHEDULES


@pytest.mark.parametrize("fields, message", [
    ({"lr_decays_per_run": 3, "iterations": 2}, "do not fit 2 iterations"),
    ({"vehicle_val_every": 0}, "vehicle_val_every must be >= 1"),
    ({"social_lstm_val_windows": 0}, "social_lstm_val_windows must be >= 1"),
    ({"parallel": 0}, "parallel must be >= 1"),
    ({"social_lstm_lr_schedule": "linear"}, "social_lstm_lr_schedule 'linear'"),
])
def test_study_config_refuses_settings_that_cannot_run(fields, message):
    with pytest.raises(ValueError, match=message):
        dataclasses.replace(PRESETS["cpu"], **fields)


def test_iterations_override_keeps_twenty_validation_points(tmp_path, monkeypatch):
    import metrics.study.run as study

    seen = {}
    monkeypatch.setattr(study, "run_study", lambda cfg, *a, **k: seen.setdefault("cfg", cfg) and "")
    assert study.main(["--iterations", "1000", "--out", str(tmp_path / "w"),
                       "--results", str(tmp_path / "r")]) == 0
    cfg = seen["cfg"]
    assert (cfg.iterations, cfg.val_every, cfg.vehicle_val_every) == (1000, 50, 50)
