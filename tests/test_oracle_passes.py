"""metrics.closed_loop.oracle_passes: the table and the refused inputs (no SUMO run)."""

import pytest

from metrics.closed_loop.oracle_passes import main, passes_table


def _row(**kw):
    base = {"scenario": "right_hook", "seed": 1, "passes": 2, "oracle_passes_used": 2,
            "oracle_replay_gap_m": 0.0641, "oracle_replay_gap_max_m": 17.673, "ade_all_m": 0.1019,
            "vru_collisions": 0, "at_fault_vru_collisions": 0, "conflicts": 3, "ttc_conflicts": 1}
    return base | kw


def test_table_has_one_row_per_run_with_its_values():
    text = passes_table([_row(), _row(passes=3, oracle_replay_gap_m=0.0,
                                      oracle_replay_gap_max_m=0.0)])
    lines = text.strip().splitlines()
    assert len(lines) == 4 and lines[0].count("|") == lines[2].count("|")
    assert "| right_hook | 1 | 2 | 2 | 0.064 | 17.67 | 0.102 | 0 | 0 | 3 | 1 |" == lines[2]
    assert lines[3].startswith("| right_hook | 1 | 3 | 2 | 0.000 | 0.00 |")


@pytest.mark.parametrize("argv, msg", [
    (["--passes", "0"], "--passes"), (["--passes", "11"], "--passes"),
    (["--scenarios", "nowhere"], "nowhere"), (["--duration", "0"], "--duration")])
def test_bad_inputs_exit_2_with_one_line_and_write_nothing(tmp_path, capsys, argv, msg):
    out = tmp_path / "passes.md"
    assert main(argv + ["--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and len(err.splitlines()) == 1 and not out.exists()
