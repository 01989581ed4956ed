"""Golden outputs: a shard regenerated now has the bytes of one made before the refactor of
issue 10, and the offline evaluation of every shipped predictor on it prints the same table.

The expected files in tests/expect/ were written by the code at commit 26a87e7 (before the
restructuring): `python -m sim.generate --scenario urban_grid --seeds 3 --duration 20` and
`python -m metrics.evaluate --split all --stride 10 --predictors fmnet=models/fmnet_pedestrian ukf cv
social_lstm=models/social_lstm oracle` on that shard. A change that moves these bytes or digits
must say why in its commit and rewrite the files on purpose with `tests/make_golden.py` (the
commit that does so is then their provenance).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from metrics.evaluate import main as evaluate_main
from sim.generate import main as generate_main

EXPECT = Path(__file__).parent / "expect"
ROOT = Path(__file__).resolve().parent.parent
SHARD = "urban_grid_s003"

pytestmark = [pytest.mark.sumo, pytest.mark.slow]


@pytest.fixture(scope="module")
def golden_data(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("golden") / "data"
    rc = generate_main(["--scenario", "urban_grid", "--seeds", "3", "--duration", "20",
                        "--out", str(out), "--workers", "1"])
    assert rc == 0
    return out


def test_shard_bytes_match_the_pre_refactor_shard(golden_data):
    want = json.loads((EXPECT / f"golden_shard_{SHARD}_20s.json").read_text())
    shard = golden_data / SHARD
    for name in ("map.parquet", "tracks.parquet", "signals.parquet"):
        assert hashlib.sha256((shard / name).read_bytes()).hexdigest() == want[name], name
    meta = json.loads((shard / "meta.json").read_text())
    meta.pop("versions")
    assert meta == want["meta_without_versions"]


def test_evaluation_table_matches_the_pre_refactor_table(golden_data, tmp_path):
    rc = evaluate_main(["--data", str(golden_data), "--split", "all", "--stride", "10",
                        "--predictors", f"fmnet={ROOT / 'models' / 'fmnet_pedestrian'}", "ukf", "cv",
                        f"social_lstm={ROOT / 'models' / 'social_lstm'}", "oracle",
                        "--out", str(tmp_path / "eval"), "--no-progress"])
    assert rc == 0
    got = [ln for ln in (tmp_path / "eval" / "results.md").read_text().splitlines()
           if ln.startswith("|")]
    want = (EXPECT / f"golden_eval_{SHARD}_20s.md").read_text().splitlines()
    assert got == want
