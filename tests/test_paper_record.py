"""metrics.study.paper_record holds every cell of the paper's Table I and Table II exactly, and
the claims of Sec. IV-B; the rounding rule reads the table's differences.

The tables below are this test's own copy, transcribed from the paper's Table I and Table II
(Chou et al. 2020); nothing reads files outside the repository."""

import pytest

from metrics.study import paper_record as rec
from metrics.study.paper_record import paper_conflicts, paper_reading

# approach (study row label): bicyclists avg, @1s, @5s, pedestrians avg, @1s, @5s (Table II, m)
TABLE2 = {
    "UKF": (2.89, 0.80, 6.60, 0.67, 0.22, 1.22),
    "Social-LSTM": (3.79, 1.85, 6.61, 0.53, 0.29, 0.95),
    "RasterNet 0.1 m": (1.07, 0.43, 2.73, 0.51, 0.17, 0.90),
    "RasterNet 0.2 m (paper)": (1.07, 0.44, 2.72, 0.52, 0.18, 0.93),
    "RasterNet 0.3 m": (1.09, 0.45, 2.80, 0.53, 0.18, 0.95),
    "no rotation": (1.29, 0.49, 3.30, 0.58, 0.20, 1.02),
    "no traffic lights": (1.11, 0.44, 2.86, 0.55, 0.20, 0.96),
    "no lane heading": (1.07, 0.43, 2.72, 0.52, 0.18, 0.93),
    "learned colours": (1.05, 0.42, 2.70, 0.53, 0.18, 0.93),
    "vehicle model, no fine-tuning": (3.11, 0.89, 8.47, 1.96, 0.40, 3.82),
    "vehicle model fine-tuned": (1.05, 0.42, 2.70, 0.59, 0.20, 1.05),
}
# architecture: ADE (m), latency (ms), FLOPS, params, MAC (MB), ops (Table I)
TABLE1 = {
    "alexnet": (1.36, 15.8, 2.63e9, 70.3e6, 364, 131),
    "resnet18": (1.29, 36.2, 6.26e9, 11.7e6, 163, 641),
    "mobilenet_v2_0.5": (1.27, 21.3, 308e6, 598e3, 146, 1542),
    "mnasnet_0.5": (1.28, 18.3, 323e6, 844e3, 113, 1490),
    "fmnet_concat": (1.28, 12.1, 340e6, 565e3, 55, 336),
    "fmnet_spatial": (1.24, 10.4, 285e6, 558e3, 47, 370),
}


def test_every_table2_cell_equals_the_papers_value():
    assert set(rec.TABLE2) == set(TABLE2)
    for row, cells in TABLE2.items():
        got = tuple(rec.paper_value(row, t, m) for t in ("bicycle", "pedestrian")
                    for m in ("ade", "de1", "de5"))
        assert got == cells, row
        assert rec.TABLE2[row].source == "Table II"
    with pytest.raises(KeyError):
        rec.TABLE2["UKF"].value("vehicle", "ade")


def test_every_table1_cell_equals_the_papers_value():
    assert set(rec.TABLE1) == set(TABLE1)
    for arch, cells in TABLE1.items():
        r = rec.TABLE1[arch]
        assert (r.ade_m, r.latency_ms, r.flops, r.params, r.mac_mb, r.ops) == cells, arch
        assert r.source == "Table I"
    # the ratio the paper's speed argument rests on: FMNet-spatial / MNv2-0.5 latency
    assert rec.TABLE1["fmnet_spatial"].latency_ms / rec.TABLE1["mobilenet_v2_0.5"].latency_ms \
        == pytest.approx(0.488, abs=1e-3)


def test_every_ablation_row_has_a_sourced_claim_for_both_types():
    ablations = set(TABLE2) - {"UKF", "Social-LSTM", "RasterNet 0.2 m (paper)"}
    assert {row for row, _ in rec.CLAIMS} == ablations
    for row in ablations:
        for t in ("bicycle", "pedestrian"):
            c = rec.CLAIMS[(row, t)]
            assert c.sign in (-1, 0, 1) and c.text and c.source == "Sec. IV-B"
    # the claims that were missing before: learned colours, the vehicle model with and without
    assert rec.CLAIMS[("learned colours", "bicycle")].sign == -1
    assert rec.CLAIMS[("learned colours", "pedestrian")].sign == +1
    assert rec.CLAIMS[("vehicle model, no fine-tuning", "bicycle")].sign == +1
    assert rec.CLAIMS[("vehicle model, no fine-tuning", "pedestrian")].sign == +1
    assert rec.CLAIMS[("vehicle model fine-tuned", "bicycle")].sign == -1
    assert rec.CLAIMS[("vehicle model fine-tuned", "pedestrian")].sign == +1
    assert rec.NOT_IN_PAPER == ("highway-env vehicle model fine-tuned",)
    assert rec.paper_value("highway-env vehicle model fine-tuned", "bicycle", "ade") is None


def test_between_row_claims_cover_findings_1_2_and_9_and_match_the_table():
    got = {(c.row, c.ref, c.actor_type): c for c in rec.BETWEEN_CLAIMS}
    assert {c.finding for c in got.values()} == {1, 2, 9}
    for t in ("bicycle", "pedestrian"):
        for ref in ("UKF", "Social-LSTM"):  # finding 1
            assert got[("RasterNet 0.2 m (paper)", ref, t)].sign == -1
        assert got[("vehicle model, no fine-tuning", "UKF", t)].sign == +1  # finding 9
    assert got[("Social-LSTM", "UKF", "bicycle")].sign == +1  # finding 2
    assert got[("Social-LSTM", "RasterNet 0.2 m (paper)", "pedestrian")].sign == 0
    for c in got.values():  # a direction the text gives is the table's average direction
        d = rec.paper_delta_m(c.row, c.ref, c.actor_type, "ade")
        assert (d > 0) - (d < 0) == c.sign or paper_reading(d) == "rounding"


@pytest.mark.parametrize("row, ref, atype, metric, delta, reading", [
    ("no lane heading", "RasterNet 0.2 m (paper)", "bicycle", "ade", 0.0, "tie"),
    ("no lane heading", "RasterNet 0.2 m (paper)", "bicycle", "de1", -0.01, "rounding"),
    ("RasterNet 0.3 m", "RasterNet 0.2 m (paper)", "bicycle", "ade", 0.02, "directional"),
    ("learned colours", "RasterNet 0.2 m (paper)", "pedestrian", "ade", 0.01, "rounding"),
    ("Social-LSTM", "UKF", "bicycle", "de5", 0.01, "rounding"),
    ("vehicle model fine-tuned", "RasterNet 0.2 m (paper)", "pedestrian", "ade", 0.07,
     "directional"),
])
def test_paper_differences_sit_on_the_rounding_grid(row, ref, atype, metric, delta, reading):
    d = rec.paper_delta_m(row, ref, atype, metric)
    assert d == delta and paper_reading(d) == reading
    assert paper_reading(None) == "none"


def test_the_only_internal_conflict_is_the_lane_heading_row_for_bicyclists():
    conflicts = paper_conflicts()
    assert [(c["row"], c["actor_type"]) for c in conflicts] == [("no lane heading", "bicycle")]
    c = conflicts[0]
    assert c["claim_sign"] == +1 and c["paper_delta_m"] == {"ade": 0.0, "de1": -0.01, "de5": 0.0}
    assert c["opposite"] == ["de1"]
