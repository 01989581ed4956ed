"""benchmarks/train_precision.py: its verdict rule on made-up differences, its argparse errors,
and a tiny-scale run on code-written shards that prints the table, the verdict and the keep
line with their scale."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_data import write_toy_shard

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "train_precision.py"


def _module():
    spec = importlib.util.spec_from_file_location("bench_train_precision", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize("diffs, word", [
    ([0.001, -0.002, 0.0005], "not worse"),  # within 2 % of 1 m, tight
    ([0.10, 0.11, 0.12], "worse"),  # above 0 and past the margin
    ([0.05, -0.04, 0.03], "inconclusive"),  # holds 0, reaches past the margin
])
def test_verdict_comes_from_the_interval(diffs, word):
    got, sentence = _module().verdict("bf16-cl", diffs, [1.0, 1.1, 0.9], 0.02)
    assert got == word and f"**{word}**" in sentence
    assert "95 % t-interval" in sentence and "over 3 seeds" in sentence


@pytest.mark.parametrize("args, message", [
    (["--seeds", "0"], "at least 2 distinct seeds"),
    (["--seeds", "1", "1"], "at least 2 distinct seeds"),
    (["--seeds", "-1", "0"], "must be in 0.."),
    (["--iterations", "3"], "must be in 4.."),
    (["--margin", "2"], "a share in (0, 1)"),
    (["--variants", "fp32"], "at least one variant besides fp32"),
])
def test_bad_options_are_argparse_errors(args, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        _module().main(["--data", str(tmp_path), "--out", str(tmp_path / "runs"), *args])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_data_without_the_val_seed_is_one_error(capsys, tmp_path):
    write_toy_shard(tmp_path / "data", seed=0)
    with pytest.raises(SystemExit) as e:
        _module().main(["--data", str(tmp_path / "data"), "--out", str(tmp_path / "runs"),
                        "--val-seeds", "5"])
    assert e.value.code == 2 and "--val-seeds: no shard" in capsys.readouterr().err


@pytest.mark.slow
def test_tiny_run_prints_the_verdict_with_its_scale(tmp_path):
    data = tmp_path / "data"
    for seed in (0, 1, 2):
        write_toy_shard(data, seed=seed, num_frames=200, num_peds=6)
    cmd = [sys.executable, str(SCRIPT), "--data", str(data), "--out", str(tmp_path / "runs"),
           "--seeds", "0", "1", "--iterations", "4", "--val-max-samples", "16",
           "--variants", "bf16-cl"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    log = tmp_path / "runs" / "train.log"
    assert r.returncode == 0, r.stderr[-2000:] + (log.read_text()[-2000:] if log.is_file() else "")
    out = r.stdout
    assert "scale: 2 seeds x 4 iterations x batch 32 = 128 samples a run" in out
    assert "| seed | fp32 NCHW val ADE (m) | samples/s | bf16 channels-last val ADE (m) |" in out
    verdict = next(line for line in out.splitlines() if line.startswith("- verdict (2 seeds"))
    assert "95 % t-interval" in verdict and "val ADE on 16 samples" in verdict
    assert any(f"**{w}**" in verdict for w in ("not worse", "worse", "inconclusive"))
    assert "x fp32 NCHW's (median of the seeds' ratios" in verdict
    assert any(line.startswith("- keep bf16 channels-last: **") for line in out.splitlines())
    # a second call reuses the finished runs: same table, no training
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT, env=env)
    assert again.returncode == 0 and again.stdout.split("\n", 3)[3] == out.split("\n", 3)[3]
