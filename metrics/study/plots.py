"""Figures of `metrics.study.run`: the ADE bar chart of a table and the Social-LSTM learning curve."""

from __future__ import annotations

import json
from pathlib import Path

__all__ = ["bar_plot", "learning_curve"]


def bar_plot(rows: list[dict], order: list[str], types: list[str], path: Path, title: str) -> None:
    """ADE with its 95 % interval per label of `order` (bars) and actor type (colours)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    by = {(r["predictor"], r["actor_type"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(order)), 4))
    width = 0.8 / len(types)
    for k, t in enumerate(types):
        vals = [by[(o, t)]["ade"] if (o, t) in by else np.nan for o in order]
        err = [[by[(o, t)]["ade"] - by[(o, t)]["ade_lo"] if (o, t) in by else 0 for o in order],
               [by[(o, t)]["ade_hi"] - by[(o, t)]["ade"] if (o, t) in by else 0 for o in order]]
        ax.bar(np.arange(len(order)) + k * width, vals, width, yerr=err, label=t, capsize=2)
    ax.set_xticks(np.arange(len(order)) + width * (len(types) - 1) / 2, order, rotation=35,
                  ha="right")
    ax.set(ylabel="ADE over 6 s (m)", title=title)
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def learning_curve(metrics_jsonl: Path, path: Path) -> bool:
    """Training NLL and validation ADE per epoch of a Social-LSTM run (its metrics.jsonl), the
    kept (best) epoch marked. Returns False (and writes nothing) when the log has no epochs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    logs = [json.loads(line) for line in Path(metrics_jsonl).read_text().splitlines()
            if line.strip().startswith("{")]
    logs = [r for r in logs if "epoch" in r and "nll" in r]
    if not logs:
        return False
    ep = [r["epoch"] for r in logs]
    fig, ax = plt.subplots(figsize=(6, 3.6))
    ax.plot(ep, [r["nll"] for r in logs], "o-", label="training NLL")
    ax.set(xlabel="epoch", ylabel="training NLL", title="Social-LSTM learning curve")
    val = [(r["epoch"], r["val_ade_m"]) for r in logs if "val_ade_m" in r]
    if val:
        ax2 = ax.twinx()
        ax2.plot(*zip(*val), "s-", color="C1", label="validation ADE (m)")
        best = min(val, key=lambda v: v[1])
        ax2.plot(*best, "*", color="C3", markersize=14, label=f"kept: epoch {best[0]}")
        ax2.set_ylabel("validation ADE over 6 s (m)")
        ax2.legend(loc="upper right", fontsize=8)
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True
