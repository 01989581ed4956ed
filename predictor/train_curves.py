"""Training curves as PNGs: one run's loss curve (loss_curve.png, written by predictor.train at
each validation) and several runs' validation curves overlaid, each labelled with its plateau
verdict (predictor/plateau.py) — one plot per actor type, as the study commits them.

A run folder is a `predictor.train` run (run.json + metrics.jsonl: validation points per
iteration) or a `predictor.baselines.social_lstm` run (config.json + metrics.jsonl: one validation
point per epoch; its unit is the epoch and its length the configured epochs, so the same plateau
criterion reads "the last quarter of its epochs").

    python -m predictor.train_curves --runs runs/ped_a runs/ped_b --out ped_curves.png \
        [--title "pedestrian"] [--labels a b]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Mapping

from predictor.plateau import plateau_of, read_val_curve

__all__ = ["plot_loss_curve", "plot_val_curves", "run_curve", "run_unit", "main"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_loss_curve(metrics_path: Path, png_path: Path) -> None:
    """Train loss and val / CV ADE against iteration from metrics.jsonl, as a PNG (Agg)."""
    plt = _pyplot()
    rows = [json.loads(line) for line in metrics_path.read_text().splitlines() if line.strip()]
    fig, ax = plt.subplots(figsize=(7, 4))
    tr = [r for r in rows if r.get("loss") is not None]
    ax.plot([r["iteration"] for r in tr], [r["loss"] for r in tr], label="train loss (ADE, m)", lw=1)
    va = [r for r in rows if r.get("val_ade") is not None]
    if va:
        ax.plot([r["iteration"] for r in va], [r["val_ade"] for r in va], "o-", label="val ADE (m)")
        ax.plot([r["iteration"] for r in va], [r["cv_ade"] for r in va], "--", label="CV val ADE (m)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("metres")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


def _social_lstm_curve(run_dir: Path) -> tuple[list[int], list[float], int]:
    """(epochs, val ADE in m, configured epochs) of a Social-LSTM run folder."""
    total = int(json.loads((run_dir / "config.json").read_text())["train"]["epochs"])
    eps, ade = read_val_curve(run_dir / "metrics.jsonl", x_key="epoch", ade_key="val_ade_m")
    return eps, ade, total


def run_unit(run_dir: Path) -> str:
    """'epoch' for a Social-LSTM run folder (config.json, no run.json), else 'iteration'."""
    run_dir = Path(run_dir)
    social = not (run_dir / "run.json").is_file() and (run_dir / "config.json").is_file()
    return "epoch" if social else "iteration"


def run_curve(run_dir: Path) -> tuple[list[int], list[float], int]:
    """(iterations, val ADE in m, the run's configured iterations) of a run folder (metrics.jsonl
    and run.json); for a Social-LSTM run folder epochs instead of iterations (`run_unit`).
    Raises ValueError naming the folder when a file is missing or unreadable."""
    run_dir = Path(run_dir)
    try:
        if run_unit(run_dir) == "epoch":
            return _social_lstm_curve(run_dir)
        total = int(json.loads((run_dir / "run.json").read_text())["config"]["iterations"])
        its, ade = read_val_curve(run_dir / "metrics.jsonl")
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{run_dir}: not a readable training run ({type(e).__name__}: {e})") from None
    return its, ade, total


def plot_val_curves(runs: Mapping[str, Path], png_path: Path, *, title: str = "") -> dict:
    """Validation ADE (m) against iteration (epoch for Social-LSTM runs, `run_unit`) of every run
    in `runs` (label -> run folder) on one axis, each label followed by its plateau verdict
    (for an epoch run the verdict's "iterations" are epochs); writes `png_path` (Agg). Returns
    {label: Plateau}. Raises ValueError for an empty `runs` or an unreadable run folder."""
    if not runs:
        raise ValueError("plot_val_curves: no runs given")
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    verdicts, units = {}, set()
    for label, run_dir in runs.items():
        its, ade, total = run_curve(run_dir)
        unit = run_unit(run_dir)
        units.add(unit)
        v = verdicts[label] = plateau_of(its, ade, iterations=total)
        tag = "plateaued" if v.plateaued else "not plateaued"
        short = "epochs" if unit == "epoch" else "it"
        ax.plot(its, ade, "o-", ms=3, lw=1, label=f"{label} ({tag}, {total} {short})")
        ax.axvline(v.quarter_start_iteration, color="0.85", lw=0.8, zorder=0)
    ax.set_xlabel(" / ".join(sorted(units)))
    ax.set_ylabel("validation ADE (m)")
    ax.set_title(title or "validation curves (grey: start of each run's last quarter)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)
    return verdicts


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m predictor.train_curves",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, nargs="+", required=True, help="run folders")
    p.add_argument("--labels", nargs="*", default=None, help="one per run (default: folder names)")
    p.add_argument("--out", type=Path, required=True, help="PNG to write")
    p.add_argument("--title", default="")
    a = p.parse_args(argv)
    labels = a.labels or [r.name for r in a.runs]
    if len(labels) != len(a.runs):
        p.exit(2, f"predictor.train_curves: error: --labels: {len(labels)} labels for "
                  f"{len(a.runs)} runs\n")
    try:
        verdicts = plot_val_curves(dict(zip(labels, a.runs)), a.out, title=a.title)
    except (ValueError, OSError) as e:
        p.exit(2, f"predictor.train_curves: error: {e}\n")
    for label, v in verdicts.items():
        print(f"{label}: plateaued {str(v.plateaued).lower()} ({v.reason})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
