"""Has a run stopped learning? The plateau criterion of a training run's validation curve, and
the learning-rate step scaled to the run.

Criterion (issue 23): a run of T iterations has *plateaued* when its best validation ADE in the
last quarter of its iterations (validation points at iterations > 3T/4) is less than 2 % better
than its best validation ADE before that quarter (points at iterations <= 3T/4), and the quarter
holds at least 4 validation points (so a 2 % change is resolved by more than one noisy point).
A run with too few points, or none before the quarter, is not plateaued (the verdict says why).
Taking the best point on each side makes one lucky point in the quarter count as progress: the
criterion errs toward "still learning".

Schedule: `--lr-decays-per-run K` decays the learning rate x lr_decay every T // K iterations
(StepLR), so K decays happen within the run whatever its length; without it the step is
`--lr-decay-every` (the paper's 20,000, which never fires in a 1,000-iteration run).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path
from typing import Sequence

__all__ = ["PLATEAU_GAIN", "PLATEAU_MIN_POINTS", "Plateau", "lr_step_size", "plateau_of",
           "read_val_curve", "record_plateau"]

PLATEAU_GAIN = 0.02  # relative val ADE gain over the last quarter below which a run has plateaued
PLATEAU_MIN_POINTS = 4  # validation points needed in the last quarter


@dataclasses.dataclass(frozen=True)
class Plateau:
    """The plateau verdict of one validation curve.

    plateaued: the criterion holds (see the module docstring).
    iterations: T, the run's iterations; quarter_start_iteration: 3T/4 (points after it are in
    the last quarter). points_in_quarter: validation points there. before_best_val_ade_m /
    before_best_iteration: best val ADE (m) at iterations <= 3T/4 and where (nan / -1: none).
    quarter_best_val_ade_m: best val ADE (m) in the quarter (nan: none). gain: (before -
    quarter) / before, relative (nan where either is missing). threshold: the gain limit.
    reason: one line saying why the verdict is what it is.
    """

    plateaued: bool
    iterations: int
    quarter_start_iteration: float
    points_in_quarter: int
    before_best_val_ade_m: float
    before_best_iteration: int
    quarter_best_val_ade_m: float
    gain: float
    threshold: float
    reason: str

    def as_json(self) -> dict:
        """A JSON-safe dict (nan -> None)."""
        return {k: (None if isinstance(v, float) and math.isnan(v) else v)
                for k, v in dataclasses.asdict(self).items()}


def plateau_of(curve_iterations: Sequence[int], val_ade_m: Sequence[float], *, iterations: int,
               gain: float = PLATEAU_GAIN, min_points: int = PLATEAU_MIN_POINTS) -> Plateau:
    """The plateau verdict of the validation curve (val ADE in m at each iteration) of a run of
    `iterations` iterations. Raises ValueError for curves of unequal length, iterations < 1, or a
    point past `iterations`."""
    its, ade = [int(i) for i in curve_iterations], [float(a) for a in val_ade_m]
    if len(its) != len(ade):
        raise ValueError(f"curve: {len(its)} iterations but {len(ade)} val ADE values")
    if iterations < 1 or any(i > iterations for i in its):
        raise ValueError(f"curve: points past iterations={iterations} ({max(its, default=0)})")
    start = 0.75 * iterations
    before = [(a, i) for i, a in zip(its, ade) if i <= start and math.isfinite(a)]
    inside = [a for i, a in zip(its, ade) if i > start and math.isfinite(a)]
    b_ade, b_it = min(before) if before else (math.nan, -1)
    q_ade = min(inside) if inside else math.nan
    g = (b_ade - q_ade) / b_ade if before and inside and b_ade > 0 else math.nan
    if len(inside) < min_points:
        ok, why = False, (f"{len(inside)} validation point(s) in the last quarter "
                          f"(iterations > {start:g}), {min_points} needed")
    elif not before:
        ok, why = False, f"no validation point at or before iteration {start:g}"
    else:
        ok = g < gain
        why = (f"best val ADE {q_ade:.4f} m in the last quarter vs {b_ade:.4f} m before: "
               f"{100 * g:+.2f} % ({'<' if ok else '>='} {100 * gain:g} %)")
    return Plateau(ok, int(iterations), start, len(inside), b_ade, int(b_it), q_ade, g, gain, why)


def read_val_curve(metrics_jsonl: Path, *, x_key: str = "iteration", ade_key: str = "val_ade"
                   ) -> tuple[list[int], list[float]]:
    """(iterations, val ADE in m) of the rows of a run's metrics.jsonl that hold a val_ade;
    blank or cut-short lines are skipped. `x_key` / `ade_key` name the columns (a Social-LSTM
    run: "epoch" / "val_ade_m"). Raises OSError if the file cannot be read."""
    its, ade = [], []
    for line in Path(metrics_jsonl).read_text().splitlines():
        try:
            row = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(row, dict) and row.get(ade_key) is not None:
            its.append(int(row[x_key]))
            ade.append(float(row[ade_key]))
    return its, ade


def record_plateau(run_dir: Path, *, iterations: int) -> Plateau:
    """Judge RUN/metrics.jsonl and write the verdict into RUN/run.json as "plateau" (the other
    keys kept). Returns the verdict. Raises OSError / ValueError for an unreadable run.json."""
    from sim.common.outputs import write_text_atomic

    run_dir = Path(run_dir)
    its, ade = read_val_curve(run_dir / "metrics.jsonl")
    verdict = plateau_of(its, ade, iterations=iterations)
    doc = json.loads((run_dir / "run.json").read_text())
    doc["plateau"] = verdict.as_json()
    write_text_atomic(run_dir / "run.json", json.dumps(doc, indent=2, default=str) + "\n")
    return verdict


def lr_step_size(iterations: int, lr_decay_every: int, lr_decays_per_run: int | None) -> int:
    """StepLR's step in iterations: iterations // lr_decays_per_run (at least 1) when that is
    set, else lr_decay_every."""
    if lr_decays_per_run is None:
        return int(lr_decay_every)
    return max(1, int(iterations) // int(lr_decays_per_run))
