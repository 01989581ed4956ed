"""The outputs of `python -m metrics.evaluate` from an `EvalResult`: results.md (the unimodal
table per actor type and predictor, per scenario when there are several, the multimodal table
when a predictor gave modes or a spread, median latencies), errors.parquet (one row per sample
and predictor, per-step errors; the metric columns NaN where their mask does not count the
sample), error_vs_horizon.png and eval.json (command, config, shards, summary rows).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np

from metrics.scoring.displacement import (MODAL_METRICS, ade_from_errors, complete,
                                          de_at_from_errors, fde_from_errors)
from metrics.scoring.eval_result import EvalResult, ModalScores
from sim.common.outputs import atomic_path, write_text_atomic
from sim.types import DT_S, HORIZON, ActorType

__all__ = ["write_outputs", "plot_horizon", "markdown_table", "modal_markdown_table", "json_rows"]


def markdown_table(rows: list[dict], title: str, group: str | None = None) -> str:
    head = ["actor type", *([group] if group else []), "predictor", "n", "ADE 6 s (m)",
            "DE @1 s", "DE @5 s", "FDE @6 s"]
    lines = [f"### {title}", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["actor_type"], *([r[group]] if group else []), r["predictor"], str(r["n"])]
        cells += [f"{r[k]:.3f} [{r[k + '_lo']:.3f}, {r[k + '_hi']:.3f}]"
                  for k in ("ade", "de1", "de5", "fde6")]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def modal_markdown_table(rows: list[dict]) -> str:
    head = ["actor type", "predictor", "n", "M", "ADE most likely (m)", "minADE_M (m)",
            "minFDE_M (m)", "miss rate @2 m", "Brier-minFDE", "NLL (nats/pt)", "ECE"]
    lines = ["### Multimodal scores", "",
             "Per sample the best of M modes (minADE_M, minFDE_M), a miss when no mode ends "
             "within 2 m, Brier-minFDE = minFDE_M + (1 - p)^2 of that mode, NLL of the true "
             "trajectory under the predicted mixture where a spread exists, and the expected "
             "calibration error of the mode probabilities (10 bins). The main table scores the "
             "most likely mode.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [r["actor_type"], r["predictor"], str(r["n"]), str(r["modes"])]
        for k in ("ade", *MODAL_METRICS):
            cells.append("-" if not np.isfinite(r[k]) else
                         f"{r[k]:.3f} [{r[k + '_lo']:.3f}, {r[k + '_hi']:.3f}]")
        cells.append("-" if not np.isfinite(r["ece"]) else f"{r['ece']:.3f}")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot_horizon(res: EvalResult, path: Path) -> None:
    """Mean displacement error against horizon, one panel per actor type, a line per predictor."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    atype = np.array(res.actor_type, dtype=object)
    pred = np.array(res.predictor, dtype=object)
    full = res.complete
    types = sorted(set(atype), key=lambda s: ActorType.from_label(s))
    fig, axes = plt.subplots(1, len(types), figsize=(5.5 * len(types), 4), squeeze=False)
    t = np.arange(1, HORIZON + 1) * DT_S
    for ax, typ in zip(axes[0], types):
        for p in dict.fromkeys(pred):
            m = (atype == typ) & (pred == p) & full
            if m.any():
                ax.plot(t, res.err_m[m].mean(axis=0), label=f"{p} (n={int(m.sum())})")
        ax.set(title=typ, xlabel="horizon (s)", ylabel="mean displacement error (m)")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110, format="png")
    plt.close(fig)


def write_outputs(res: EvalResult, out: Path, cfg, argv: list[str]) -> str:
    """Write results.md, errors.parquet, error_vs_horizon.png, eval.json into `out` (results.md
    last, atomically each); return the markdown. cfg: the `metrics.evaluate.EvalConfig` (split,
    stride, seed and the config recorded in eval.json). Raises OSError where `out` cannot be
    written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out.mkdir(parents=True, exist_ok=True)
    rows = res.summary_rows(seed=cfg.seed)
    md = [f"# Offline evaluation ({cfg.split} split)", "",
          f"Command: `python -m metrics.evaluate {' '.join(argv)}`", "",
          f"Shards: {', '.join(res.shards)}; frame stride {cfg.stride}; "
          f"95 % bootstrap intervals resampling actors (seed {cfg.seed}).", "",
          markdown_table(rows, "All shards" if cfg.split == "all" else f"All {cfg.split} shards")]
    if len(set(res.scenario)) > 1:
        md.append(markdown_table(res.summary_rows(seed=cfg.seed, group="scenario"),
                                 "Per scenario (a held-out scenario is a map never seen in "
                                 "training)", group="scenario"))
    modal_rows = res.modal_rows(seed=cfg.seed) if res.is_multimodal else None
    if modal_rows is not None:
        md.append(modal_markdown_table(modal_rows))
    lat = {k: float(np.median(v)) * 1e3 for k, v in res.latency_s.items() if v}
    md.append("Median predictor latency per frame call (ms): "
              + ", ".join(f"{k} {v:.2f}" for k, v in lat.items()) + "\n")
    text = "\n".join(md)
    cols = {k: list(getattr(res, k)) for k in ("shard", "scenario", "frame", "actor_id",
                                               "actor_type", "predictor")}
    cols |= _error_columns(res.err_m, res.valid)
    if modal_rows is not None:
        cols |= _modal_columns(res.modal)
    table = pa.table(cols)
    with atomic_path(out / "errors.parquet") as tmp:
        pq.write_table(table, tmp, compression="zstd")
    with atomic_path(out / "error_vs_horizon.png") as tmp:
        plot_horizon(res, tmp)
    write_text_atomic(out / "eval.json", json.dumps({
        "argv": argv, "config": {k: str(v) if isinstance(v, Path) else v
                                 for k, v in dataclasses.asdict(cfg).items()},
        "shards": list(res.shards), "summary": rows, "latency_ms": lat}
        | ({"multimodal": json_rows(modal_rows)} if modal_rows is not None else {}),
        indent=2) + "\n")
    write_text_atomic(out / "results.md", text)  # last: its presence means every file is whole
    return text


def json_rows(rows: list[dict]) -> list[dict]:
    """Rows with NaN (a metric the row has no sample for, e.g. NLL without spread) as null."""
    return [{k: (None if isinstance(v, float) and not np.isfinite(v) else v)
             for k, v in r.items()} for r in rows]


def _error_columns(err_m: np.ndarray, valid: np.ndarray) -> dict:
    """errors.parquet's error columns (float32 metres, NaN where the metric's mask is False):
    ade, de_1s, de_5s, fde_6s, complete, err_per_step (M x 60)."""
    import pyarrow as pa

    err = err_m.astype(np.float32)
    cols = {"ade": ade_from_errors(err, valid), "de_1s": de_at_from_errors(err, valid, 1.0),
            "de_5s": de_at_from_errors(err, valid, 5.0), "fde_6s": fde_from_errors(err, valid)}
    out = {k: np.where(v, x, np.nan) for k, (x, v) in cols.items()}
    per_step = np.where(valid, err, np.nan).reshape(-1)
    return out | {"complete": complete(valid),
                  "err_per_step": pa.FixedSizeListArray.from_arrays(per_step, HORIZON)}


def _modal_columns(modal: ModalScores) -> dict:
    """errors.parquet's multimodal columns (float32, NaN where not counted): num_modes, min_ade,
    min_fde, miss, brier_min_fde, nll, closest_mode (-1 where not counted)."""
    out = {"num_modes": modal.num_modes.astype(np.int32)}
    for key in MODAL_METRICS:
        v, ok = modal.metrics[key]
        out[key] = np.where(ok, v, np.nan).astype(np.float32)
    c, ok = modal.metrics["closest"]
    out["closest_mode"] = np.where(ok, c, -1).astype(np.int32)
    return out
