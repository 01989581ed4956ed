"""The study pages say which UKF rollout their UKF row scored: the recorded decay, or for a study
JSON written before the decay existed, the plain CTRA rollout."""

import json
from pathlib import Path

from metrics.study.labels import ukf_row_note
from predictor.baselines.ukf_rollout import DECAY, decay_record
from sim.types import ActorType

ROOT = Path(__file__).resolve().parents[1]


def test_decay_record_is_the_fitted_decay_as_strict_json():
    rec = json.loads(json.dumps(decay_record(), allow_nan=False))
    for t in (ActorType.PEDESTRIAN, ActorType.BICYCLE):
        want = [DECAY[t].accel_tau_s, DECAY[t].yaw_rate_tau_s]
        assert rec[t.label] == [None if v == float("inf") else v for v in want]


def test_note_names_the_recorded_decay_and_flags_an_older_json():
    rec = {"decay_tau_s": {"pedestrian": [0.0, None], "bicycle": [1.5, 2.0]}}
    note = ukf_row_note({"ukf_rollout": rec})
    assert "pedestrian: tau_a 0 s, tau_w inf (none)" in note
    assert "bicycle: tau_a 1.5 s, tau_w 2 s" in note
    old = ukf_row_note({})
    assert "plain CTRA rollout" in old and "re-run" in old


def test_committed_pages_carry_the_note_of_their_json():
    study = json.loads((ROOT / "docs" / "results" / "study.json").read_text())
    note = ukf_row_note(study)
    for page in ("README.md", "docs/results/study_verdicts.md"):
        assert note in (ROOT / page).read_text(), page
