"""The plateau criterion (predictor.plateau) on hand-made curves, the run-scaled lr schedule and
the bf16 / channels-last step on a tiny config, the verdict a run records in run.json, and the
overlaid validation-curve plot (predictor.train_curves)."""

from __future__ import annotations

import json
import math

import pytest
import torch

from predictor.plateau import lr_step_size, plateau_of, read_val_curve
from predictor.train import TrainConfig, TrainError, main, train
from predictor.train_curves import main as curves_main
from predictor.train_curves import plot_val_curves
from predictor.train_speed import autocast, prepare_batch, prepare_model
from tests.train_fixtures import toy_train_config


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _cfg(data_dir, out, **kw) -> TrainConfig:
    """The shared toy run, 8 iterations with a validation point every 2."""
    return toy_train_config(data_dir, out, **({"iterations": 8, "val_every": 2} | kw))


# ----------------------------------------------------------------------------- criterion

def test_flat_curve_plateaus_and_falling_curve_does_not():
    its = list(range(50, 1001, 50))  # quarter (750, 1000]: 800 ... 1000 = 5 points
    flat = [1.0 - 0.02 * min(i, 500) / 500 for i in its]  # stops improving at 500
    v = plateau_of(its, flat, iterations=1000)
    assert v.plateaued and v.points_in_quarter == 5 and v.quarter_start_iteration == 750
    assert v.before_best_val_ade_m == pytest.approx(0.98) and v.gain == pytest.approx(0.0)
    falling = [1.0 - 0.3 * i / 1000 for i in its]  # still 3 % a quarter
    v = plateau_of(its, falling, iterations=1000)
    assert not v.plateaued and v.gain == pytest.approx((0.775 - 0.7) / 0.775)
    assert "(>= 2 %)" in v.reason


def test_the_two_percent_boundary_and_a_worse_quarter():
    its = [100, 200, 300, 310, 340, 370, 400]  # quarter (300, 400]: 4 points
    just_under = [1.5, 1.2, 1.0, 0.99, 0.985, 0.981, 0.99]  # 1.9 % better
    just_over = [1.5, 1.2, 1.0, 0.99, 0.985, 0.979, 0.99]  # 2.1 % better
    assert plateau_of(its, just_under, iterations=400).plateaued
    assert not plateau_of(its, just_over, iterations=400).plateaued
    worse = [1.5, 1.2, 1.0, 1.1, 1.2, 1.3, 1.4]  # overfitting: no gain at all
    v = plateau_of(its, worse, iterations=400)
    assert v.plateaued and v.gain == pytest.approx(-0.1) and v.before_best_iteration == 300


def test_too_few_points_or_none_before_is_not_a_plateau():
    v = plateau_of([250, 500, 750, 1000], [1.0, 1.0, 1.0, 1.0], iterations=1000)
    assert not v.plateaued and v.points_in_quarter == 1 and "1 validation point(s)" in v.reason
    v = plateau_of([800, 850, 900, 950], [1.0, 1.0, 1.0, 1.0], iterations=1000)
    assert not v.plateaued and "no validation point at or before iteration 750" in v.reason
    assert math.isnan(v.gain) and v.as_json()["gain"] is None  # JSON-safe
    v = plateau_of([], [], iterations=10)
    assert not v.plateaued and v.points_in_quarter == 0
    nan_in_quarter = plateau_of([1, 8, 9, 10], [1.0, 1.0, 1.0, math.nan], iterations=10)
    assert not nan_in_quarter.plateaued and nan_in_quarter.points_in_quarter == 2


def test_bad_curves_refused():
    with pytest.raises(ValueError, match="3 iterations but 2 val ADE"):
        plateau_of([1, 2, 3], [1.0, 1.0], iterations=3)
    with pytest.raises(ValueError, match="past iterations=3"):
        plateau_of([1, 4], [1.0, 1.0], iterations=3)


def test_lr_step_size():
    assert lr_step_size(1000, 20_000, None) == 20_000  # the paper's: never fires in 1000
    assert lr_step_size(1000, 20_000, 10) == 100
    assert lr_step_size(7, 20_000, 7) == 1


# ----------------------------------------------------------------------------- in a run

@pytest.mark.slow
def test_scaled_schedule_decays_within_the_run_and_guards_resume(toy_data_dir, tmp_path):
    cfg = _cfg(toy_data_dir, tmp_path / "a", lr_decays_per_run=4, lr_decay=0.5)
    train(cfg, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()]
    assert [r["lr"] for r in rows] == pytest.approx([1e-3 * 0.5 ** (i // 2) for i in range(1, 9)])
    default = _cfg(toy_data_dir, tmp_path / "b", lr_decay=0.5)  # the paper's 20k: constant here
    train(default, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "b" / "metrics.jsonl").read_text().splitlines()]
    assert {r["lr"] for r in rows} == {1e-3}
    with pytest.raises(TrainError, match="iterations was 8 .* may not change"):
        train(_cfg(toy_data_dir, tmp_path / "a", lr_decays_per_run=4, lr_decay=0.5, iterations=12),
              resume=True, progress=False)
    with pytest.raises(TrainError, match="lr_decays_per_run: 9 decays do not fit in 8"):
        _cfg(toy_data_dir, tmp_path / "c", lr_decays_per_run=9)


@pytest.mark.slow
def test_run_records_its_plateau_verdict(toy_data_dir, tmp_path, capsys):
    out = tmp_path / "run"
    cfg = _cfg(toy_data_dir, out, iterations=16, val_every=1)
    argv = ["--config", str(tmp_path / "cfg.json"), "--no-progress"]
    (tmp_path / "cfg.json").write_text(json.dumps(cfg.as_json()))
    assert main(argv) == 0
    doc = json.loads((out / "run.json").read_text())["plateau"]
    its, ade = read_val_curve(out / "metrics.jsonl")
    assert its == list(range(1, 17)) and doc["points_in_quarter"] == 4
    expect = plateau_of(its, ade, iterations=16)
    assert doc == expect.as_json() and isinstance(doc["plateaued"], bool)
    assert f"plateaued: {str(expect.plateaued).lower()}" in capsys.readouterr().out
    short = _cfg(toy_data_dir, tmp_path / "short")  # val every 2 of 8: 1 point in (6, 8]
    result = train(short, progress=False)
    assert result["metrics"]["plateau"]["plateaued"] is False
    assert json.loads((tmp_path / "short" / "run.json").read_text())["plateau"][
        "points_in_quarter"] == 1


@pytest.mark.slow
def test_bf16_channels_last_step_trains_and_is_recorded(toy_data_dir, tmp_path):
    cfg = _cfg(toy_data_dir, tmp_path / "bf", precision="bf16", channels_last=True)
    result = train(cfg, progress=False)
    rows = [json.loads(line) for line in (tmp_path / "bf" / "metrics.jsonl").read_text().splitlines()]
    assert all(math.isfinite(r["loss"]) and r["samples_per_s"] > 0 for r in rows)
    assert all(v.dtype == torch.float32 for v in result["state_dict"].values()
               if v.is_floating_point())  # weights stay float32
    ref = train(_cfg(toy_data_dir, tmp_path / "fp"), progress=False)
    assert any(not torch.equal(v, ref["state_dict"][k]) for k, v in result["state_dict"].items())
    run = json.loads((tmp_path / "bf" / "run.json").read_text())["config"]
    assert run["precision"] == "bf16" and run["channels_last"] is True
    with pytest.raises(TrainError, match="--resume: precision was 'bf16'"):
        train(_cfg(toy_data_dir, tmp_path / "bf", iterations=10), resume=True, progress=False)
    with pytest.raises(TrainError, match="bf16 and amp"):
        _cfg(toy_data_dir, tmp_path / "x", precision="bf16", amp=True)
    with pytest.raises(TrainError, match="precision: 'fp16'"):
        _cfg(toy_data_dir, tmp_path / "x", precision="fp16")


def test_autocast_and_layout_helpers():
    conv = torch.nn.Conv2d(3, 4, 3)
    x = torch.rand(2, 3, 8, 8)
    with autocast("cpu", precision="bf16", amp=False):
        assert conv(x).dtype == torch.bfloat16
    with autocast("cpu", precision="fp32", amp=False):
        assert conv(x).dtype == torch.float32
    with pytest.raises(ValueError, match="precision: 'int8'"):
        autocast("cpu", precision="int8", amp=False)
    m = prepare_model(torch.nn.Conv2d(3, 4, 3), channels_last=True)
    assert m.weight.is_contiguous(memory_format=torch.channels_last)
    from predictor.data import Sample

    b = prepare_batch(Sample(x, torch.zeros(2), torch.zeros(2), torch.zeros(2)), channels_last=True)
    assert b.raster.is_contiguous(memory_format=torch.channels_last) and torch.equal(b.raster, x)


@pytest.mark.slow
def test_overlaid_val_curves(toy_data_dir, tmp_path, capsys):
    runs = {}
    for seed in (0, 1):
        runs[f"seed {seed}"] = tmp_path / f"s{seed}"
        train(_cfg(toy_data_dir, runs[f"seed {seed}"], seed=seed, iterations=16, val_every=1),
              progress=False)
    verdicts = plot_val_curves(runs, tmp_path / "curves.png", title="pedestrian")
    assert (tmp_path / "curves.png").stat().st_size > 1000 and set(verdicts) == set(runs)
    assert curves_main(["--runs", *map(str, runs.values()), "--out", str(tmp_path / "c.png")]) == 0
    assert "s0: plateaued" in capsys.readouterr().out
    with pytest.raises(SystemExit) as e:
        curves_main(["--runs", str(tmp_path / "nope"), "--out", str(tmp_path / "c.png")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "not a readable training run" in err
    with pytest.raises(SystemExit):
        curves_main(["--runs", str(runs["seed 0"]), "--labels", "a", "b", "--out", "x.png"])


def test_study_reuses_runs_from_before_these_options_and_copies_the_verdict(tmp_path):
    """A committed study run's done.json has no precision / channels_last / lr_decays_per_run:
    it was trained with their defaults, so it is reused; another value is refused. done.json
    gets the verdict run.json holds."""
    from metrics.study.training import _check_done, _plateau

    done = tmp_path / "done.json"
    old = {"iterations": 1000, "head_form": "paper"}
    done.write_text(json.dumps({"config": old}))
    _check_done(done, old | {"precision": "fp32", "channels_last": False, "lr_decays_per_run": None})
    with pytest.raises(ValueError, match="precision='fp32'.*wants 'bf16'"):
        _check_done(done, old | {"precision": "bf16"})
    with pytest.raises(ValueError, match="lr_decays_per_run=None.*wants 10"):
        _check_done(done, old | {"lr_decays_per_run": 10})
    assert _plateau(tmp_path) is None  # no run.json: no verdict
    (tmp_path / "run.json").write_text(json.dumps({"plateau": {"plateaued": True}}))
    assert _plateau(tmp_path) == {"plateaued": True}


def test_social_lstm_run_folder_is_read_per_epoch(tmp_path, capsys):
    """A predictor.baselines.social_lstm run folder (config.json, metrics.jsonl with one val row
    per epoch) is a curve in epochs, judged against its configured epochs."""
    from predictor.train_curves import run_curve, run_unit

    run = tmp_path / "slstm"
    run.mkdir()
    (run / "config.json").write_text(json.dumps({"model": {}, "train": {"epochs": 8}}))
    ade = [4.0, 3.0, 2.0, 1.5, 1.40, 1.39, 1.385, 1.38]  # the last quarter (epochs 7-8) gains < 2 %
    (run / "metrics.jsonl").write_text("".join(
        json.dumps({"epoch": i + 1, "nll": 1.0, "val_ade_m": a}) + "\n" for i, a in enumerate(ade))
        + '{"epoch": 9, "nll": 1.0}\n{"cut sh')  # a row without validation, a cut-short line
    assert run_unit(run) == "epoch" and run_unit(tmp_path) == "iteration"
    eps, got, total = run_curve(run)
    assert eps == list(range(1, 9)) and got == ade and total == 8
    verdicts = plot_val_curves({"slstm": run}, tmp_path / "c.png")
    v = verdicts["slstm"]
    # 2 points in the last quarter (epochs > 6): fewer than the 4 the criterion needs
    assert not v.plateaued and v.points_in_quarter == 2 and v.quarter_start_iteration == 6
    assert curves_main(["--runs", str(run), "--out", str(tmp_path / "d.png")]) == 0
    assert "slstm: plateaued false" in capsys.readouterr().out
    (run / "config.json").write_text("{}")
    with pytest.raises(ValueError, match="not a readable training run"):
        run_curve(run)
