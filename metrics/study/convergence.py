"""Did every row of the study finish learning? Its training record: per run its iterations,
epochs, best validation ADE and plateau verdict (`predictor.plateau`), and the validation curves
of every row overlaid, one plot per actor type (`predictor.train_curves`).

`training_rows(plan, runs, social_lstm)` reads each run's own files (run.json, metrics.jsonl;
config.json for Social-LSTM); `curve_plots` writes PREFIX_val_curves_TYPE.png; `section` is the
study page's "Training" section.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from metrics.study.config import StudyRun

__all__ = ["training_rows", "curve_plots", "section", "CURVE_TYPES"]

CURVE_TYPES = ("bicycle", "pedestrian", "vehicle", "social_lstm")


def _run_row(name: str, actor_type: str, folder: Path) -> dict:
    from predictor.plateau import plateau_of
    from predictor.train_curves import run_curve, run_unit

    row = {"run": name, "actor_type": actor_type, "unit": "iteration", "length": None,
           "val_points": 0, "best_val_ade_m": None, "plateaued": False, "gain": None,
           "reason": "", "train_samples": None, "epochs": None, "batch": None}
    try:
        its, ade, total = run_curve(folder)
    except ValueError as e:  # no record: said in the row, never a silent "plateaued"
        return dict(row, reason=f"no training record ({e})")
    verdict = plateau_of(its, ade, iterations=total)
    row.update(unit=run_unit(folder), length=total, val_points=len(its),
               best_val_ade_m=min(ade) if ade else None, plateaued=verdict.plateaued,
               gain=verdict.as_json()["gain"], reason=verdict.reason)
    if row["unit"] == "epoch":  # Social-LSTM: its length is in epochs over a window subset
        cfg = json.loads((folder / "config.json").read_text())  # epochs run (early stopping)
        row.update(epochs=float(max(its, default=0)), train_samples=cfg.get("train_windows"))
    else:
        doc = json.loads((folder / "run.json").read_text())
        n, batch = (doc.get("samples") or {}).get("train"), doc["config"]["batch"]
        row.update(batch=batch, train_samples=n, epochs=total * batch / n if n else None)
    return row


def training_rows(plan: list[StudyRun], runs: Path, social_lstm: Path | None = None) -> list[dict]:
    """One dict per run of `plan` (and the Social-LSTM run folder, if given), in plan order."""
    rows = [_run_row(r.name, r.actor_type, runs / r.name) for r in plan]
    if social_lstm is not None:
        rows.append(_run_row("social_lstm", "social_lstm", social_lstm))
    return rows


def curve_plots(rows: list[dict], plan: list[StudyRun], runs: Path, results: Path,
                prefix: str, social_lstm: Path | None = None,
                first_seed: int = 0) -> dict[str, Path]:
    """PREFIX_val_curves_TYPE.png per actor type: the validation curve of every row's first
    training seed (`first_seed`) overlaid, each labelled with its plateau verdict; and one for
    Social-LSTM. `rows` (`training_rows` of the same runs) says which runs have a record.
    Returns {type: png path}."""
    from predictor.train_curves import plot_val_curves

    recorded = {r["run"] for r in rows if r["length"] is not None}
    out = {}
    for atype in CURVE_TYPES[:3]:
        folders = {r.name: runs / r.name for r in plan  # vehicles have one seed, whichever
                   if r.actor_type == atype and (atype == "vehicle" or r.seed == first_seed)
                   and r.name in recorded}
        if folders:
            out[atype] = results / f"{prefix}_val_curves_{atype}.png"
            plot_val_curves(folders, out[atype], title=f"{atype} rows: validation ADE "
                            f"(training seed {first_seed}; grey: start of the last quarter)")
    if social_lstm is not None and "social_lstm" in recorded:
        out["social_lstm"] = results / f"{prefix}_val_curves_social_lstm.png"
        plot_val_curves({"Social-LSTM": social_lstm}, out["social_lstm"],
                        title="Social-LSTM: validation ADE per epoch")
    return out


def _cell(v, fmt: str) -> str:
    return "—" if v is None else format(v, fmt)


def section(rows: list[dict], plots: dict[str, Path]) -> str:
    """The study page's "Training" section: a table of `training_rows` and the curve plots."""
    n_yes = sum(bool(r["plateaued"]) for r in rows)
    lines = ["## Training: iterations, epochs and plateau", "",
             f"Plateau rule (`predictor/plateau.py`): best validation ADE of the last quarter of a "
             f"run less than 2 % better than the best before it, with at least 4 validation "
             f"points in that quarter. **{n_yes} of {len(rows)} runs plateaued.** Epochs: "
             f"iterations x batch / training samples (Social-LSTM: the epochs it ran over its "
             f"window subset; its length is the configured epochs).", "",
             "| run | type | length | training samples | epochs | best val ADE (m) | "
             "last-quarter gain | plateaued |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        unit = "epochs" if r["unit"] == "epoch" else "it"
        gain = "—" if r["gain"] is None else f"{100 * r['gain']:+.2f} %"
        length = "no record" if r["length"] is None else f"{r['length']:,} {unit}"
        lines.append(f"| {r['run']} | {r['actor_type']} | {length} | "
                     f"{_cell(r['train_samples'], ',')} | {_cell(r['epochs'], '.1f')} | "
                     f"{_cell(r['best_val_ade_m'], '.3f')} | {gain} | "
                     f"{'yes' if r['plateaued'] else 'no'} |")
    lines.append("")
    for atype, png in plots.items():
        lines += [f"![{atype} validation curves]({png.name})", ""]
    return "\n".join(lines)
