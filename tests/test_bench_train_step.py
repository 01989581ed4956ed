"""benchmarks/train_step.py at tiny scale on code-written shards: the table has a ratio row for
every variant, and bad input stops with one argparse error."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

from tests.test_data import write_toy_shard

ROOT = Path(__file__).resolve().parent.parent
SCRIPT = ROOT / "benchmarks" / "train_step.py"


def _module():
    spec = importlib.util.spec_from_file_location("bench_train_step", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def toy_data(tmp_path_factory):
    d = tmp_path_factory.mktemp("toy_data")
    for seed in (0, 1):
        write_toy_shard(d, seed=seed, num_frames=200, num_peds=6)
    return d


@pytest.mark.slow
def test_prints_a_ratio_row_per_variant(toy_data, tmp_path):
    cmd = [sys.executable, str(SCRIPT), "--data", str(toy_data), "--configs", "32:1",
           "--repeats", "1", "--steps", "1", "--held-batches", "1", "--batch", "4",
           "--max-samples", "40", "--cache", str(tmp_path / "cache")]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=600, cwd=ROOT,
                       env={**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"})
    assert r.returncode == 0, r.stderr[-2000:]
    head = "| raster | threads | variant | samples/s (median) | vs fp32 NCHW, same run |"
    assert head in r.stdout
    for variant in ("fp32 NCHW", "fp32 channels-last", "bf16 NCHW", "bf16 channels-last"):
        row = next(line for line in r.stdout.splitlines() if f"| 32 px | 1 | {variant} |" in line)
        assert row.rstrip().endswith("] |") and "x [" in row, row
    assert "| 32 px | 1 | fp32 NCHW |" in r.stdout and "1.00x [1.00-1.00]" in r.stdout
    assert "batch 4, seed 0, 1 timed steps x 1 round-robin repeats" in r.stdout


@pytest.mark.parametrize("args, message", [
    (["--configs", "64"], "want SIZE:THREADS"),
    (["--configs", "64:0"], "threads in [1, 256]"),
    (["--steps", "0"], "must be >= 1"),
    (["--side-by-side", "8"], "size in [32, 1024]"),
    (["--seed", "-1"], "a seed is in"),
])
def test_bad_options_are_argparse_errors(args, message, capsys, tmp_path):
    with pytest.raises(SystemExit) as e:
        _module().main(["--data", str(tmp_path), *args])
    assert e.value.code == 2 and message in capsys.readouterr().err


def test_missing_or_empty_data_is_one_error(capsys, tmp_path):
    mod = _module()
    for data, message in ((tmp_path / "none", "dataset folder not found"), (tmp_path, "no shards")):
        with pytest.raises(SystemExit) as e:
            mod.main(["--data", str(data)])
        assert e.value.code == 2 and message in capsys.readouterr().err
