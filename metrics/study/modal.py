"""The multimodal rows of `metrics.study.run`: RasterNet MTP (M = 3) beside the unimodal RasterNet.

The study trains, per VRU type and training seed, the full `paper` raster RasterNet (FMNet +
spatial fusion) once more with an MTP head of `MTP_MODES` modes (`predictor.train --modes 3`;
run `{type}_mtp3[_seedN]`) and scores it in the same `metrics.evaluate` pass as every Table II
row, so it sees the same test samples. Two outputs per actor type, every number computed here
from that pass:

- `table_rows`: the multimodal table of `EvalResult.modal_rows` (most likely mode's
  ADE, minADE_M, minFDE_M, miss rate at 2 m, Brier-minFDE, mode calibration) for the chosen
  labels; a unimodal row is M = 1 (minADE_1 = its ADE, a miss = FDE > 2 m);
- `paired_rows`: MTP minus the full unimodal RasterNet row on the same samples, for the most
  likely mode's ADE, minADE_M, minFDE_M and the miss rate, mean and 95 % interval from
  `metrics.study.paper.paired_delta` (resampling actors and, with several, both rows' training seeds);
  the reading ("MTP lower" / "MTP higher" / "no difference at 95 %") is the interval's side of 0.
"""

from __future__ import annotations

import numpy as np

from metrics.scoring.displacement import interval_reading

__all__ = ["MTP_ROW", "MTP_MODES", "PAIRED_METRICS", "table_rows", "paired_rows",
           "paired_markdown", "modal_markdown", "section"]

MTP_MODES = 3
MTP_ROW = f"RasterNet MTP (M = {MTP_MODES})"
# (key, label): "ade" is the most likely mode's ADE (the main table's column); the others are the
# per-sample columns of `metrics.scoring.displacement.modal_metrics`.
PAIRED_METRICS = (("ade", "ADE most likely (m)"), ("min_ade", "minADE_M (m)"),
                  ("min_fde", "minFDE_M (m)"), ("miss", "miss rate @2 m"))


def table_rows(res, labels, *, seed: int = 0) -> list[dict]:
    """`EvalResult.modal_rows` of an `evaluate` result, only those of `labels` (in the result's
    order)."""
    keep = set(labels)
    return [r for r in res.modal_rows(seed=seed) if r["predictor"] in keep]


def _per_sample(res) -> dict:
    """{key of PAIRED_METRICS: ((N,) values, (N,) counted)} over every row of `res`."""
    from metrics.scoring.displacement import ade_from_errors

    out = {"ade": ade_from_errors(res.err_m, res.valid)}
    for key, _ in PAIRED_METRICS[1:]:
        v, ok = res.modal.metrics[key]
        out[key] = (np.asarray(v, np.float64), np.asarray(ok, bool))
    return out


def paired_rows(res, actor_type: str, mtp_labels, full_labels, *, seed: int = 0,
                scale: str = "", row: str = MTP_ROW, full_row: str = "full RasterNet") -> list[dict]:
    """MTP minus the full unimodal row, paired on the same samples of one actor type.

    res: an `EvalResult` (`metrics.evaluate.evaluate`) holding every label of `mtp_labels` and
    `full_labels` (one per training seed), each scored on the same samples in the same order
    (checked). A sample counts where its 6 s ground truth is complete (every metric's mask).
    Returns one dict per PAIRED_METRICS key: actor_type, row, full_row, metric, label, n, actors,
    seeds_row, seeds_full, row_mean, full_mean, delta, lo, hi (95 %), reading, scale; [] when the
    type has no sample. Raises ValueError if two labels were scored on different samples."""
    from metrics.study.paper import paired_delta

    pred = np.asarray(res.predictor, dtype=object)
    sel_type = np.asarray(res.actor_type, dtype=object) == actor_type
    key, actor = res.sample_keys, res.actor_keys
    metrics = _per_sample(res)
    ref = sel_type & (pred == full_labels[0])
    ref_key, ref_ok = key[ref], metrics["ade"][1][ref]
    if not ref_ok.any():
        return []
    clusters = actor[ref][ref_ok]

    def stack(labels, name):
        out = []
        for label in labels:
            m = sel_type & (pred == label)
            v, ok = metrics[name][0][m], metrics[name][1][m]
            if not np.array_equal(key[m], ref_key) or not np.array_equal(ok, ref_ok):
                raise ValueError(f"paired_rows: {label!r} was not scored on the samples of "
                                 f"{full_labels[0]!r}")
            out.append(v[ref_ok])
        return np.stack(out)

    rows = []
    for name, label in PAIRED_METRICS:
        a, b = stack(mtp_labels, name), stack(full_labels, name)
        mean, lo, hi = paired_delta(a, b, clusters, seed=seed)
        reading = interval_reading(lo, hi, "MTP")
        rows.append({"actor_type": actor_type, "row": row, "full_row": full_row, "metric": name,
                     "label": label, "n": int(ref_ok.sum()),
                     "actors": int(np.unique(clusters).size), "seeds_row": len(mtp_labels),
                     "seeds_full": len(full_labels), "row_mean": float(a.mean()),
                     "full_mean": float(b.mean()), "delta": mean, "lo": lo, "hi": hi,
                     "reading": reading, "scale": scale})
    return rows


def paired_markdown(rows: list[dict]) -> str:
    """Markdown table of `paired_rows` output (every cell computed)."""
    head = ["actor type", "metric", "full RasterNet", "MTP", "MTP - full [95 %]", "reading",
            "samples / actors / seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        lines.append("| " + " | ".join([
            r["actor_type"], r["label"], f"{r['full_mean']:.3f}", f"{r['row_mean']:.3f}",
            f"{r['delta']:+.3f} [{r['lo']:+.3f}, {r['hi']:+.3f}]", f"**{r['reading']}**",
            f"{r['n']} / {r['actors']} / {r['seeds_row']} vs {r['seeds_full']}"]) + " |")
    return "\n".join(lines) + "\n"


def modal_markdown(rows: list[dict], order) -> str:
    """The multimodal table of `metrics.evaluate` (its writer) for the labels of `order`, per
    actor type in the rows' order."""
    from metrics.scoring.eval_report import modal_markdown_table

    rank = {label: i for i, label in enumerate(order)}
    types = list(dict.fromkeys(r["actor_type"] for r in rows))
    chosen = sorted((r for r in rows if r["predictor"] in rank),
                    key=lambda r: (types.index(r["actor_type"]), rank[r["predictor"]]))
    return modal_markdown_table(chosen)


def section(modal: list[dict], paired: list[dict], order) -> str:
    """The study's markdown section of the MTP row: the paired table, then the multimodal table
    of the labels of `order`."""
    from metrics.study.paper import FULL_ROW

    return "\n".join([
        f"## {MTP_ROW} beside the unimodal RasterNet", "",
        f"The full RasterNet ({FULL_ROW}) trained again with an MTP head of {MTP_MODES} modes "
        f"(`predictor.train --modes {MTP_MODES}`), scored on the same test samples. Paired: MTP "
        "- RasterNet per sample, mean and 95 % interval resampling actors and training seeds "
        "(`metrics.study.paper.paired_delta`); the reading is the interval's side of 0. For a "
        "unimodal row minADE_1 = ADE and a miss is FDE > 2 m.", "",
        paired_markdown(paired), "", modal_markdown(modal, order)])
