"""The paper's record as data: every cell of Table I and Table II, and the claims of Sec. IV.

Chou et al. 2020, "Predicting Motion of Vulnerable Road Users using High-Definition Maps and
Efficient ConvNets" (IEEE IV 2020, arXiv:1906.08469). Every number below is transcribed from
the paper's own Table I / Table II and cited beside it; the claims paraphrase its Sec. IV-A
(architectures) and Sec. IV-B (Table II ablations). Values are the paper's, rounded as it
prints them (two decimals in Table II: one rounding step is 0.01 m).

Row keys are the study's row labels (`metrics.study.run`); the paper's own row name is kept in
`Table2Row.approach`. The highway-env pre-training row of the study has no paper row: it is ours
(`NOT_IN_PAPER`).
"""

from __future__ import annotations

import dataclasses

__all__ = ["ROUNDING_STEP_M", "METRICS", "METRIC_TITLES", "BASE_ROW", "Table2Row", "TABLE2",
           "Table1Row", "TABLE1", "Claim", "CLAIMS", "BetweenClaim", "BETWEEN_CLAIMS",
           "NOT_IN_PAPER", "TABLE2_NOTE", "TABLE1_DEFINITIONS", "TABLE1_FINDINGS", "paper_value",
           "paper_delta_m", "paper_reading", "paper_conflicts"]

ROUNDING_STEP_M = 0.01  # Table II prints metres with two decimals
METRICS = ("ade", "de1", "de5")  # Table II columns: average over 6 s, DE @1 s, DE @5 s
METRIC_TITLES = {"ade": "avg", "de1": "@1s", "de5": "@5s"}
BASE_ROW = "RasterNet 0.2 m (paper)"  # the paper's RasterNet at 0.2 m: every ablation's reference
NOT_IN_PAPER = ("highway-env vehicle model fine-tuned",)  # study rows that the paper does not have
TABLE2_NOTE = ("In Table II the learned-colours and the fine-tuned vehicle-model rows are "
               "identical for bicyclists (1.05 / 0.42 / 2.70).")


@dataclasses.dataclass(frozen=True)
class Table2Row:
    """One Table II row: displacement errors in metres, (average over 6 s, @1 s, @5 s) per type.

    approach: the paper's row name; resolution_m: raster resolution (None for UKF / Social-LSTM);
    source: where the numbers are printed."""

    approach: str
    resolution_m: float | None
    bicycle: tuple[float, float, float]
    pedestrian: tuple[float, float, float]
    source: str = "Table II"

    def value(self, actor_type: str, metric: str) -> float:
        """The cell for `actor_type` ("bicycle" | "pedestrian") and `metric` (of METRICS), metres.
        Raises KeyError for another type or metric."""
        if actor_type not in ("bicycle", "pedestrian") or metric not in METRICS:
            raise KeyError(f"Table II has no cell ({actor_type!r}, {metric!r})")
        return getattr(self, actor_type)[METRICS.index(metric)]


# study row label -> Table II row (bicyclists avg, @1s, @5s; pedestrians avg, @1s, @5s), metres
TABLE2: dict[str, Table2Row] = {
    "UKF": Table2Row("UKF", None, (2.89, 0.80, 6.60), (0.67, 0.22, 1.22)),
    "Social-LSTM": Table2Row("Social-LSTM", None, (3.79, 1.85, 6.61), (0.53, 0.29, 0.95)),
    "RasterNet 0.1 m": Table2Row("RasterNet", 0.1, (1.07, 0.43, 2.73), (0.51, 0.17, 0.90)),
    BASE_ROW: Table2Row("RasterNet", 0.2, (1.07, 0.44, 2.72), (0.52, 0.18, 0.93)),
    "RasterNet 0.3 m": Table2Row("RasterNet", 0.3, (1.09, 0.45, 2.80), (0.53, 0.18, 0.95)),
    "no rotation": Table2Row("RasterNet w/o rotation", 0.2, (1.29, 0.49, 3.30),
                             (0.58, 0.20, 1.02)),
    "no traffic lights": Table2Row("RasterNet w/o traffic lights", 0.2, (1.11, 0.44, 2.86),
                                   (0.55, 0.20, 0.96)),
    "no lane heading": Table2Row("RasterNet w/o lane headings", 0.2, (1.07, 0.43, 2.72),
                                 (0.52, 0.18, 0.93)),
    "learned colours": Table2Row("RasterNet, learned colours", 0.2, (1.05, 0.42, 2.70),
                                 (0.53, 0.18, 0.93)),
    "vehicle model, no fine-tuning": Table2Row("RasterNet vehicle model (no fine-tuning)", 0.2,
                                               (3.11, 0.89, 8.47), (1.96, 0.40, 3.82)),
    "vehicle model fine-tuned": Table2Row("RasterNet vehicle model, fine-tuned", 0.2,
                                          (1.05, 0.42, 2.70), (0.59, 0.20, 1.05)),
}


@dataclasses.dataclass(frozen=True)
class Table1Row:
    """One Table I row (vehicles, 6 s horizon): ADE (m); latency (ms per batch of 32 actors on a
    GTX 1080Ti, TensorFlow built-in ops); FLOPS; params (excluding the fusion layers); MAC (MB,
    the sum of tensor sizes of all graph nodes); ops (operations in the TensorFlow graph)."""

    architecture: str
    ade_m: float
    latency_ms: float
    flops: float
    params: float
    mac_mb: float
    ops: int
    source: str = "Table I"


# metrics.architecture case label -> Table I row
TABLE1: dict[str, Table1Row] = {
    "alexnet": Table1Row("AlexNet", 1.36, 15.8, 2.63e9, 70.3e6, 364, 131),
    "resnet18": Table1Row("ResNet18", 1.29, 36.2, 6.26e9, 11.7e6, 163, 641),
    "mobilenet_v2_0.5": Table1Row("MNv2-0.5", 1.27, 21.3, 308e6, 598e3, 146, 1542),
    "mnasnet_0.5": Table1Row("MnasNet-0.5", 1.28, 18.3, 323e6, 844e3, 113, 1490),
    "fmnet_concat": Table1Row("FMNet", 1.28, 12.1, 340e6, 565e3, 55, 336),
    "fmnet_spatial": Table1Row("FMNet, spatial fusion", 1.24, 10.4, 285e6, 558e3, 47, 370),
}
TABLE1_DEFINITIONS = (
    "Table I: latency for a batch of 32 actors on a GTX 1080Ti with TensorFlow built-in ops; "
    "parameters exclude the fusion layers (the concatenation FC layer, 1024 x 4096, would add "
    "4M); MAC is the sum of tensor sizes of all graph nodes; ops is the number of operations in "
    "the TensorFlow graph.")
TABLE1_FINDINGS = (
    "Sec. IV-A: FMNet is about as accurate as ResNet18 / MNv2 / MnasNet and much faster, owing to "
    "low MAC and op counts; AlexNet is the second fastest despite the second largest FLOPS (fewest "
    "layers) but the least accurate; spatial fusion is both more accurate and faster than "
    "concatenation, with lower FLOPS, parameters and MAC, because it drops the large "
    "fully-connected fusion layer.")


@dataclasses.dataclass(frozen=True)
class Claim:
    """A Sec. IV-B statement about one row against the 0.2 m base row for one actor type.

    sign: the direction the text gives to error(row) - error(base): +1 worse, -1 better, 0 no
    (significant) change; text: the paraphrase; source: where it is said."""

    row: str
    actor_type: str
    sign: int
    text: str
    source: str = "Sec. IV-B"


CLAIMS: dict[tuple[str, str], Claim] = {c[:2]: Claim(*c) for c in (
    ("RasterNet 0.1 m", "pedestrian", -1, "0.1 m: lower error for pedestrians"),
    ("RasterNet 0.1 m", "bicycle", 0, "0.1 m: no significant change for bicyclists"),
    ("RasterNet 0.3 m", "pedestrian", +1, "0.3 m: the worst resolution for pedestrians"),
    ("RasterNet 0.3 m", "bicycle", +1, "0.3 m: slightly higher error for bicyclists"),
    ("no rotation", "bicycle", +1, "no rotation: a significant loss of accuracy"),
    ("no rotation", "pedestrian", +1, "no rotation: a significant loss of accuracy"),
    ("no traffic lights", "bicycle", +1, "no traffic lights: higher error (and Fig. 6)"),
    ("no traffic lights", "pedestrian", +1, "no traffic lights: higher error"),
    ("no lane heading", "bicycle", +1, "no lane headings: bicyclists slightly worse"),
    ("no lane heading", "pedestrian", 0, "no lane headings: pedestrians unaffected"),
    ("learned colours", "bicycle", -1, "learned colours: slightly better for bicyclists"),
    ("learned colours", "pedestrian", +1, "learned colours: slightly worse for pedestrians"),
    ("vehicle model, no fine-tuning", "bicycle", +1,
     "vehicle model without fine-tuning: poor, worse than UKF"),
    ("vehicle model, no fine-tuning", "pedestrian", +1,
     "vehicle model without fine-tuning: poor, worse than UKF"),
    ("vehicle model fine-tuned", "bicycle", -1, "fine-tuned vehicle model: better for bicyclists"),
    ("vehicle model fine-tuned", "pedestrian", +1,
     "fine-tuned vehicle model: worse for pedestrians"),
)}


@dataclasses.dataclass(frozen=True)
class BetweenClaim:
    """A Sec. IV-B statement comparing two rows other than (row, base): `row` against `ref` for
    `actor_type`; sign of error(row) - error(ref) as the text gives it (+1 worse, -1 better,
    0 close); finding: its number in the paper's list of Sec. IV-B findings."""

    row: str
    ref: str
    actor_type: str
    sign: int
    text: str
    finding: int
    source: str = "Sec. IV-B"


BETWEEN_CLAIMS: tuple[BetweenClaim, ...] = tuple(BetweenClaim(*c) for c in (
    (BASE_ROW, "UKF", "bicycle", -1, "RasterNet beats UKF", 1),
    (BASE_ROW, "UKF", "pedestrian", -1, "RasterNet beats UKF", 1),
    (BASE_ROW, "Social-LSTM", "bicycle", -1, "RasterNet beats Social-LSTM", 1),
    (BASE_ROW, "Social-LSTM", "pedestrian", -1, "RasterNet beats Social-LSTM", 1),
    ("Social-LSTM", BASE_ROW, "pedestrian", 0,
     "Social-LSTM is close to RasterNet for pedestrians (0.53 vs 0.52)", 2),
    ("Social-LSTM", "UKF", "bicycle", +1,
     "Social-LSTM is behind even UKF for bicyclists (3.79 vs 2.89): no map or signal context", 2),
    ("vehicle model, no fine-tuning", "UKF", "bicycle", +1,
     "the vehicle model without fine-tuning is worse than UKF", 9),
    ("vehicle model, no fine-tuning", "UKF", "pedestrian", +1,
     "the vehicle model without fine-tuning is worse than UKF", 9),
))


def paper_value(row: str, actor_type: str, metric: str) -> float | None:
    """Table II's cell (m) for a study row label, None where the paper has no such row."""
    r = TABLE2.get(row)
    return None if r is None else r.value(actor_type, metric)


def paper_delta_m(row: str, ref: str, actor_type: str, metric: str) -> float | None:
    """Table II's difference row - ref (m), rounded to the table's 0.01 m grid (so a tie is
    exactly 0.0); None where either row is missing from the paper."""
    a, b = paper_value(row, actor_type, metric), paper_value(ref, actor_type, metric)
    if a is None or b is None:
        return None
    return round(round((a - b) / ROUNDING_STEP_M) * ROUNDING_STEP_M, 2)


def paper_reading(paper_delta_m: float | None) -> str:
    """The rounding rule's reading of a Table II difference (m): "directional" (two steps or
    more), "rounding" (one step), "tie" (zero), "none" (no paper value)."""
    if paper_delta_m is None:
        return "none"
    steps = round(abs(paper_delta_m) / ROUNDING_STEP_M)
    return "tie" if steps == 0 else "rounding" if steps == 1 else "directional"


def paper_conflicts() -> list[dict]:
    """Where the paper's Sec. IV-B text gives a direction that its Table II contradicts: the
    table ties the averages, or some column moves the other way. One dict per (row, type):
    row, actor_type, claim, claim_sign, and paper_delta_m per metric (Table II, m)."""
    out = []
    for (row, atype), c in CLAIMS.items():
        deltas = {m: paper_delta_m(row, BASE_ROW, atype, m) for m in METRICS}
        if c.sign == 0 or any(d is None for d in deltas.values()):
            continue
        opposite = [m for m, d in deltas.items() if d * c.sign < 0]
        if deltas["ade"] == 0 or opposite:
            out.append({"row": row, "actor_type": atype, "claim": c.text, "claim_sign": c.sign,
                        "paper_delta_m": deltas, "opposite": opposite})
    return out
