"""metrics.demo's stage bookkeeping: a stage is skipped only when its output was made by the
same command; an output from another command stops the demo instead of being reused."""

import pytest

from metrics.demo import StageMismatch, _done


def test_absent_output_runs_the_stage(tmp_path):
    assert not _done(tmp_path / ".cmd", "metrics.evaluate A", output=tmp_path / "results.md")


def test_same_command_skips_and_another_command_is_refused(tmp_path):
    out, marker = tmp_path / "results.md", tmp_path / ".cmd"
    out.write_text("table")
    with pytest.raises(StageMismatch, match="unrecorded command"):
        _done(marker, "metrics.evaluate A", output=out)  # made before markers existed
    marker.write_text("metrics.evaluate A")
    assert _done(marker, "metrics.evaluate A", output=out)
    with pytest.raises(StageMismatch, match="made by 'metrics.evaluate A'"):
        _done(marker, "metrics.evaluate B", output=out)
    assert out.read_text() == "table"  # nothing touched
