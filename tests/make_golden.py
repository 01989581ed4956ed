"""Rewrite the golden files that tests/test_golden.py compares against, from the code as it is.

Run it only when a change is meant to move shard bytes or evaluation digits, and say in the commit
which change moved them and why:

    .venv/bin/python tests/make_golden.py
"""

from __future__ import annotations

import hashlib
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from metrics.evaluate import main as evaluate_main  # noqa: E402
from sim.generate import main as generate_main  # noqa: E402

EXPECT = ROOT / "tests" / "expect"
SHARD = "urban_grid_s003"


def main() -> int:
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        assert generate_main(["--scenario", "urban_grid", "--seeds", "3", "--duration", "20",
                              "--out", str(data), "--workers", "1"]) == 0
        shard = data / SHARD
        out = {f: hashlib.sha256((shard / f).read_bytes()).hexdigest()
               for f in ("map.parquet", "tracks.parquet", "signals.parquet")}
        meta = json.loads((shard / "meta.json").read_text())
        meta.pop("versions")
        out["meta_without_versions"] = meta
        (EXPECT / f"golden_shard_{SHARD}_20s.json").write_text(
            json.dumps(out, indent=2, sort_keys=True) + "\n")
        assert evaluate_main(["--data", str(data), "--split", "all", "--stride", "10",
                              "--predictors", f"fmnet={ROOT / 'models' / 'fmnet_pedestrian'}",
                              "ukf", "cv", f"social_lstm={ROOT / 'models' / 'social_lstm'}",
                              "oracle", "--out", str(Path(tmp) / "eval"), "--no-progress"]) == 0
        table = [ln for ln in (Path(tmp) / "eval" / "results.md").read_text().splitlines()
                 if ln.startswith("|")]
        (EXPECT / f"golden_eval_{SHARD}_20s.md").write_text("\n".join(table) + "\n")
    print(f"rewrote {EXPECT}/golden_shard_{SHARD}_20s.json and golden_eval_{SHARD}_20s.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
