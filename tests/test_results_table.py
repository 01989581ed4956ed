"""metrics.study.results_table: the README's results table is what the command writes from the
committed study JSON, and bad inputs give one-line errors."""

import json
from pathlib import Path

import pytest

from metrics.study.results_table import BEGIN, END, main, replace_block, table_markdown

ROOT = Path(__file__).resolve().parent.parent
STUDY = ROOT / "docs" / "results" / "study.json"


def test_committed_readme_holds_the_table_of_the_committed_study(monkeypatch):
    monkeypatch.chdir(ROOT)  # the block names the JSON by its path in the repo
    assert main(["--study", str(STUDY.relative_to(ROOT)), "--readme", "README.md",
                 "--check"]) == 0 or pytest.fail(
        "README.md's results table is not the one metrics.study.results_table writes from "
        "docs/results/study.json")


def test_table_cells_come_from_the_json(tmp_path):
    study = json.loads((ROOT / "docs" / "results" / "study_tiny.json").read_text())
    md = table_markdown(study, "study_tiny.json")
    seeds = [r["ade"] for r in study["table2"] if r["actor_type"] == "pedestrian"
             and " @ " not in r["predictor"]
             and r["predictor"].split(" [seed ")[0] == "RasterNet 0.2 m (paper)"]
    assert len(seeds) == len(study["config"]["model_seeds"]) > 1
    line = next(ln for ln in md.splitlines() if ln.startswith("| RasterNet 0.2 m (paper) preset"))
    assert f"| {sum(seeds) / len(seeds):.2f} ({len(seeds)} seeds) |" in line  # the seeds' mean
    v = next(v for v in study["verdicts"] if v["actor_type"] == "bicycle"
             and v["row"] == "no lane heading" and v.get("metric", "ade") == "ade")
    line = next(ln for ln in md.splitlines() if ln.startswith("| no lane heading |"))
    assert f"{v['delta_m']:+.2f}" in line
    # the verdict is recomputed by the rounding rule: the paper ties this row (1.07 vs 1.07)
    assert "no paper claim" not in md and "within the paper's rounding" not in line
    assert "[seed" not in md and " @ " not in md and "mean over seeds" in md
    assert "| RasterNet 0.1 m preset (64 px: 0.47 m/px) |" in md
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{BEGIN}\nold\n{END}\nafter\n")
    (tmp_path / "s.json").write_text(json.dumps(study))
    assert main(["--study", str(tmp_path / "s.json"), "--readme", str(readme), "--check"]) == 1
    assert main(["--study", str(tmp_path / "s.json"), "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith(f"{END}\nafter\n") and "old" not in text
    assert main(["--study", str(tmp_path / "s.json"), "--readme", str(readme), "--check"]) == 0


def test_bad_inputs_are_one_line_errors(tmp_path, capsys):
    readme = tmp_path / "README.md"
    readme.write_text("no markers\n")
    (tmp_path / "s.json").write_text("{}")
    assert main(["--study", str(tmp_path / "s.json"), "--readme", str(readme)]) == 2
    assert "not a metrics.study JSON" in capsys.readouterr().err
    (tmp_path / "t.json").write_text("{not json")
    assert main(["--study", str(tmp_path / "t.json"), "--readme", str(readme)]) == 2
    assert "t.json" in capsys.readouterr().err
    with pytest.raises(ValueError, match="exactly one"):
        replace_block("x", "y", "README.md")
    assert readme.read_text() == "no markers\n"
