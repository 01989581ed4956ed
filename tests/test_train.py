"""predictor.train and predictor.fmnet_predictor on tiny code-written shards (32 px rasters):
end-to-end run, determinism, exact resume, --init refusal, CLI errors, 2-process DDP (gloo)."""

from __future__ import annotations

import json
import os
import socket

import cv2
import numpy as np
import pytest
import torch

from predictor.data import RasterSampleDataset
from sim.geometry import to_world_frame
from predictor.fmnet_predictor import RasterNetPredictor
from predictor.predictors import make_predictor
from predictor.models.checkpoint import load_checkpoint
from predictor.train import (TrainConfig, TrainError, build_parser, config_from_args, main,
                             raster_config_for, train)
from sim.dataset import Shard
from sim.types import HORIZON, ActorType
from tests.test_data import TINY
from tests.train_fixtures import toy_train_config as _cfg


pytestmark = pytest.mark.usefixtures("one_torch_thread")


def _args(cfg: TrainConfig) -> list[str]:
    return ["--data", cfg.data_dir, "--out", cfg.out_dir, "--raster-size", str(cfg.raster_size),
            "--iterations", str(cfg.iterations), "--batch", str(cfg.batch), "--val-every",
            str(cfg.val_every), "--log-every", "1", "--workers", "0", "--val-seeds", "1",
            "--test-seeds", "2", "--val-max-samples", "16", "--lr", str(cfg.lr), "--no-progress",
            "--arch", cfg.arch, "--fusion", cfg.fusion]


def _rows(out):
    return [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]


def test_end_to_end_run_and_predictor(toy_data_dir, tmp_path, capsys):
    out = tmp_path / "run"
    assert main(_args(_cfg(toy_data_dir, out))) == 0
    assert "val ADE" in capsys.readouterr().out
    for f in ("run.json", "metrics.jsonl", "loss_curve.png", "last.pt", "best.pt"):
        assert (out / f).is_file(), f
    curve = cv2.imread(str(out / "loss_curve.png"))  # 7 x 4 in at 100 dpi, lines and labels
    assert curve is not None and curve.shape == (400, 700, 3) and curve.std() > 10
    run = json.loads((out / "run.json").read_text())
    assert [r["seed"] for r in run["splits"]["train"]] == [0]
    assert [r["seed"] for r in run["splits"]["val"]] == [1]
    assert [r["seed"] for r in run["splits"]["test"]] == [2]
    assert run["samples"]["val"] == 16 and run["samples"]["train"] > 16  # for the run's epochs
    assert run["git_revision"] == load_checkpoint(out / "best.pt").git_rev  # one provenance
    rows = _rows(out)
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4, 5, 6]
    val = [r for r in rows if "val_ade" in r]
    assert [r["iteration"] for r in val] == [3, 6]
    assert all(np.isfinite(r["val_ade"]) and 0 <= r["cv_ade"] < 1.0 for r in val)  # walkers: CV ~ exact

    # The predictor reproduces the model on a dataset item, mapped back to the world frame.
    pred = RasterNetPredictor(out)
    assert pred.name == "fmnet" and pred.actor_type == "pedestrian"
    assert pred.checkpoint_path == out / "best.pt"  # a run folder serves its best checkpoint
    last = make_predictor(f"fmnet={out / 'last.pt'}")  # a checkpoint file serves itself
    assert isinstance(last, RasterNetPredictor) and last.checkpoint_path == out / "last.pt"
    last_sd, want = last.model.state_dict(), load_checkpoint(out / "last.pt").model.state_dict()
    assert all(torch.equal(v, want[k]) for k, v in last_sd.items())
    shard = Shard.open(toy_data_dir / "toy_s2")
    ds = RasterSampleDataset([shard], ActorType.PEDESTRIAN, raster_config_for(_cfg(toy_data_dir, out)))
    frame, aid = int(ds.frame[5]), ds.actor_id[5]
    ctx = shard.context(frame)
    ids = [aid, *[a for a in ctx.tracks.actor_ids if a != aid]]  # any actor type is accepted
    world = pred.predict(ctx, ids)
    assert world.shape == (len(ids), HORIZON, 2) and world.dtype == np.float64
    assert pred.last_latency_s > 0
    s = ds[5]
    with torch.no_grad():
        local = pred.model(s.raster[None].float() / 255, s.state[None]).numpy().astype(np.float64)
    col = ctx.tracks.index_of([aid])
    expect = to_world_frame(local, ctx.tracks.xy_m[-1, col], ctx.tracks.heading_rad[-1, col])
    np.testing.assert_allclose(world[:1], expect, atol=1e-4)


@pytest.mark.slow
def test_same_seed_same_curve_and_resume_is_exact(toy_data_dir, tmp_path):
    full = train(_cfg(toy_data_dir, tmp_path / "a", iterations=8, val_every=4), progress=False)
    again = train(_cfg(toy_data_dir, tmp_path / "b", iterations=8, val_every=4), progress=False)
    assert [r["loss"] for r in _rows(tmp_path / "a")] == [r["loss"] for r in _rows(tmp_path / "b")]
    train(_cfg(toy_data_dir, tmp_path / "c", iterations=4, val_every=4), progress=False)
    resumed = train(_cfg(toy_data_dir, tmp_path / "c", iterations=8, val_every=4), resume=True,
                    progress=False)
    for k, v in full["state_dict"].items():
        assert torch.equal(v, again["state_dict"][k]), k
        assert torch.equal(v, resumed["state_dict"][k]), k
    assert [r["loss"] for r in _rows(tmp_path / "c")] == [r["loss"] for r in _rows(tmp_path / "a")]
    with pytest.raises(TrainError, match="--resume: seed"):
        train(_cfg(toy_data_dir, tmp_path / "c", iterations=9, seed=5), resume=True, progress=False)


@pytest.mark.slow
def test_resumed_checkpoint_holds_the_uninterrupted_random_state(toy_data_dir, tmp_path):
    """A resumed run's last.pt holds the same RNG state as an uninterrupted run's, so a second
    resume continues the same stream (issue 14: data loaders must not draw from the global RNG
    when they start, or every resume shifts it by one draw)."""
    train(_cfg(toy_data_dir, tmp_path / "a", iterations=8, val_every=4), progress=False)
    train(_cfg(toy_data_dir, tmp_path / "c", iterations=4, val_every=4), progress=False)
    train(_cfg(toy_data_dir, tmp_path / "c", iterations=8, val_every=4), resume=True, progress=False)
    rng = [load_checkpoint(tmp_path / d / "last.pt").extra["train_state"]["rng"]["torch"]
           for d in ("a", "c")]
    assert torch.equal(rng[0], rng[1])
    # The study's way: the whole config as JSON to the CLI gives the same run.
    cfg = _cfg(toy_data_dir, tmp_path / "d", iterations=8, val_every=4)
    (tmp_path / "d.json").write_text(json.dumps(cfg.as_json()))
    assert main(["--config", str(tmp_path / "d.json"), "--no-progress"]) == 0
    assert [r["loss"] for r in _rows(tmp_path / "d")] == [r["loss"] for r in _rows(tmp_path / "a")]


def test_options_are_the_config_fields(tmp_path, capsys):
    """One option per TrainConfig field with the field's default; --config FILE gives the whole
    config (as the study passes it), options given as well override it."""
    import dataclasses

    a = build_parser().parse_args(["--data", "d", "--out", "o"])
    assert config_from_args(a) == TrainConfig("d", "o")
    cfg = TrainConfig("d", "o", actor_type="bicycle", raster_size=48, val_seeds=(3, 4),
                      test_scenarios=("campus",), amp=True, max_samples=7, lr=3e-4)
    path = tmp_path / "cfg.json"
    path.write_text(json.dumps(cfg.as_json()))
    assert config_from_args(build_parser().parse_args(
        ["--val-seeds", "3,4", "--test-scenarios", "campus", "--actor-type", "bicycle", "--amp",
         "--raster-size", "48", "--max-samples", "7", "--lr", "3e-4", "--data", "d", "--out", "o"])) == cfg
    from predictor.train import _parse

    assert config_from_args(_parse(["--config", str(path)])[1]) == cfg
    assert config_from_args(_parse(["--config", str(path), "--iterations", "3"])[1]) == \
        dataclasses.replace(cfg, iterations=3)
    path.write_text(json.dumps({**cfg.as_json(), "bogus": 1}))
    with pytest.raises(SystemExit) as e:
        main(["--config", str(path)])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "bogus" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit):
        build_parser().parse_args(["--data", "d", "--out", "o", "--val-seeds", "x"])
    assert "--val-seeds" in capsys.readouterr().err


def test_init_other_arch_refused_and_bad_input_is_one_line(toy_data_dir, tmp_path, capsys):
    src = tmp_path / "src"
    train(_cfg(toy_data_dir, src, iterations=3), progress=False)
    cfg = _cfg(toy_data_dir, tmp_path / "ft", arch="alexnet", fusion="concat", iterations=2)
    with pytest.raises(SystemExit) as e:
        main(_args(cfg) + ["--init", str(src / "best.pt")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1
    assert "checkpoint arch 'fmnet' differs from --arch 'alexnet'" in err
    ok = _cfg(toy_data_dir, tmp_path / "ft2", iterations=2)  # same arch: fine-tunes
    assert main(_args(ok) + ["--init", str(src / "best.pt")]) == 0
    with pytest.raises(SystemExit) as e:
        main(_args(_cfg(tmp_path / "nowhere", tmp_path / "x")))
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "nowhere" in err and len(err.splitlines()) == 1
    with pytest.raises(SystemExit):
        main(_args(_cfg(toy_data_dir, src)))  # an existing run is not overwritten
    assert "already holds a run" in capsys.readouterr().err


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank: int, world: int, port: int, cfg: TrainConfig, out_dir: str) -> None:
    os.environ.update(MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port), RANK=str(rank),
                      WORLD_SIZE=str(world), LOCAL_RANK=str(rank))
    torch.set_num_threads(1)
    result = train(cfg, device="cpu", progress=False)
    torch.save(result["state_dict"], os.path.join(out_dir, f"rank{rank}.pt"))
    torch.distributed.destroy_process_group()


@pytest.mark.slow
def test_ddp_two_ranks_end_identical(toy_data_dir, tmp_path):
    cfg = _cfg(toy_data_dir, tmp_path / "ddp", iterations=4, val_every=2)
    torch.multiprocessing.spawn(_ddp_worker, args=(2, _free_port(), cfg, str(tmp_path)), nprocs=2)
    w0 = torch.load(tmp_path / "rank0.pt", weights_only=True)
    w1 = torch.load(tmp_path / "rank1.pt", weights_only=True)
    for k in w0:
        assert torch.equal(w0[k], w1[k]), k
    init = _cfg(toy_data_dir, tmp_path / "one", iterations=1)
    assert any(not torch.equal(w0[k], v) for k, v in _initial_weights(init).items())
    run = json.loads((tmp_path / "ddp" / "run.json").read_text())
    assert run["world_size"] == 2 and (tmp_path / "ddp" / "best.pt").is_file()


def _initial_weights(cfg: TrainConfig) -> dict:
    from predictor.train import build_run_model

    torch.manual_seed(cfg.seed)
    return build_run_model(cfg, raster_config_for(cfg), TINY).state_dict()


@pytest.mark.sumo
@pytest.mark.slow
def test_cli_on_generated_sumo_data(tmp_path):
    """The real pipeline: sim.generate (SUMO) -> predictor.train CLI (subprocess) -> predictor."""
    import subprocess
    import sys

    data, out = tmp_path / "data", tmp_path / "run"
    gen = subprocess.run([sys.executable, "-m", "sim.generate", "--scenario", "urban_grid", "--seeds",
                          "0", "--duration", "30", "--out", str(data), "--no-progress"],
                         capture_output=True, text=True, timeout=300)
    assert gen.returncode == 0, gen.stderr[-2000:]
    cmd = [sys.executable, "-m", "predictor.train", "--data", str(data), "--out", str(out),
           "--raster-size", "48", "--iterations", "3", "--batch", "8", "--val-every", "3",
           "--workers", "1", "--no-progress"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=300,
                         env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert "no validation" in res.stderr  # one shard, no --val-seeds: best.pt = last.pt
    shard = Shard.open(data / "urban_grid_s000")  # sim.generate.shard_name
    frame = int(shard.samples(actor_types=(ActorType.PEDESTRIAN,))["frame"][0])
    ctx = shard.context(frame)
    pred = RasterNetPredictor(out).predict(ctx, list(ctx.tracks.actor_ids[:5]))
    assert pred.shape == (min(5, ctx.tracks.num_actors), HORIZON, 2) and np.isfinite(pred).all()


def test_head_form_defaults_to_paper_is_recorded_and_guards_resume_and_init(toy_data_dir, tmp_path,
                                                                            capsys):
    """New runs get the paper's fusion head; --head-form legacy the shipped models' head; the
    checkpoint config records it; a run.json from before head forms resumes only as legacy."""
    assert TrainConfig("d", "o").head_form == "paper"
    paper, legacy = tmp_path / "paper", tmp_path / "legacy"
    assert main(_args(_cfg(toy_data_dir, paper, iterations=2, val_every=2))) == 0
    assert main(_args(_cfg(toy_data_dir, legacy, iterations=2, val_every=2))
                + ["--head-form", "legacy"]) == 0
    a, b = load_checkpoint(paper / "best.pt"), load_checkpoint(legacy / "best.pt")
    assert a.config["head_form"] == "paper" and b.config["head_form"] == "legacy"
    assert set(a.model.state_dict()) - set(b.model.state_dict()) == {"head.fc.weight", "head.fc.bias"}
    assert json.loads((legacy / "run.json").read_text())["config"]["head_form"] == "legacy"
    with pytest.raises(SystemExit) as e:  # fine-tuning a legacy checkpoint into a paper head
        main(_args(_cfg(toy_data_dir, tmp_path / "ft", iterations=2)) + ["--init", str(legacy / "best.pt")])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and "head_form 'legacy' differs from --head-form 'paper'" in err
    run = json.loads((legacy / "run.json").read_text())
    del run["config"]["head_form"]  # as written before head forms existed
    (legacy / "run.json").write_text(json.dumps(run))
    with pytest.raises(TrainError, match="--resume: head_form was 'legacy'"):
        train(_cfg(toy_data_dir, legacy, iterations=3, val_every=2), resume=True, progress=False)
    train(_cfg(toy_data_dir, legacy, iterations=3, val_every=2, head_form="legacy"), resume=True,
          progress=False)
    assert load_checkpoint(legacy / "last.pt").config["head_form"] == "legacy"


@pytest.mark.parametrize("flag, value, needle", [
    ("--lr", "inf", "lr: must be in (0, 1], got inf"), ("--lr", "nan", "lr: must be in (0, 1]"),
    ("--lr", "0", "lr: must be in (0, 1], got 0.0"), ("--lr", "-1e-3", "lr: must be in (0, 1]"),
    ("--lr", "2", "lr: must be in (0, 1], got 2.0"),
    ("--raster-size", "0", "raster_size: must be in [32, 1024], got 0"),
    ("--raster-size", "100000", "raster_size: must be in [32, 1024]"),
    ("--batch", "0", "batch: must be in [1, 65536]"),
    ("--mode-loss-weight", "inf", "mode_loss_weight: must be in [0, 100]"),
    ("--seed", "-1", "seed: must be in [0, 2147483647]"),
])
def test_numeric_options_refused_with_their_bound(toy_data_dir, tmp_path, capsys, flag, value, needle):
    args = _args(_cfg(toy_data_dir, tmp_path / "run"))
    i = args.index(flag) if flag in args else len(args)
    args[i:i + 2] = [f"{flag}={value}"]  # '=': argparse reads '-1e-3' as an option otherwise
    with pytest.raises(SystemExit) as e:
        main(args)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and needle in err, err
    assert not (tmp_path / "run" / "run.json").exists()


def test_help_shows_every_numeric_bound(capsys):
    from predictor.train_config import RANGES

    with pytest.raises(SystemExit):
        build_parser().parse_args(["--help"])
    text = " ".join(capsys.readouterr().out.split())
    for name, bounds in RANGES.items():
        assert f"in {bounds}" in text, name


def test_val_seed_without_a_shard_is_an_error_not_a_run_without_validation(toy_data_dir, tmp_path,
                                                                            capsys):
    args = _args(_cfg(toy_data_dir, tmp_path / "run"))
    args[args.index("--val-seeds") + 1] = "7"
    with pytest.raises(SystemExit) as e:
        main(args)
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1, err
    assert "--val-seeds: no shard under" in err and "has seed 7 (shard seeds: 0, 1, 2)" in err
    assert not (tmp_path / "run" / "last.pt").exists()


def test_docs_table_shows_every_numeric_bound():
    """docs/predictors.md lists every numeric option with the range the code enforces."""
    import re
    from pathlib import Path

    from predictor.train_config import RANGES

    doc = (Path(__file__).resolve().parents[1] / "docs" / "predictors.md").read_text()
    rows = dict(re.findall(r"^\| `--([a-z-]+)` \| ([\[(][^|]*[\])]) \|", doc, re.M))
    assert {name: str(bounds) for name, bounds in RANGES.items()} == \
        {n.replace("-", "_"): r for n, r in rows.items()}
