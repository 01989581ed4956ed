"""The README's results table, written from a study's JSON (never typed by hand).

Reads PREFIX.json of `metrics.study.run` (Table II rows per VRU type with 95 % intervals, the computed
verdicts against the paper) and replaces the block between the markers

    <!-- results-table: begin -->
    <!-- results-table: end -->

in the README with a table of ADE per row and type (the mean over the row's training seeds), the
paired delta against the full RasterNet row averaged over the same seeds with its interval and its
verdict (recomputed from the stored interval by today's rounding rule, `metrics.study.paper`), and
a line stating the scale. tests/test_results_table.py
checks that the committed README holds exactly what this writes from the committed JSON.

    python -m metrics.study.results_table --study docs/results/study.json --readme README.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from metrics.study.labels import ukf_row_note
from sim.common.outputs import write_text_atomic

__all__ = ["BEGIN", "END", "table_markdown", "replace_block", "main"]

BEGIN, END = "<!-- results-table: begin -->", "<!-- results-table: end -->"
_TYPES = ("bicycle", "pedestrian")


class ResultsTableError(ValueError):
    """A study JSON or README that cannot be used (names the file and what is wrong)."""


def _main_rows(study: dict) -> list[str]:
    """Table II labels in the study's order, without the per-seed and per-scenario copies."""
    seen = []
    for r in study["table2"]:
        label = r["predictor"]
        if "[seed " in label or " @ " in label or label in seen:
            continue
        seen.append(label)
    return seen


def table_markdown(study: dict, source: str) -> str:
    """The block's markdown (without the markers) for one study JSON; `source` names it."""
    try:
        return _markdown(study, source)
    except (KeyError, TypeError) as e:
        raise ResultsTableError(f"{source}: not a metrics.study JSON (missing {e})") from None


def _mean_ade(rows: list[dict], actor_type: str, label: str) -> tuple[float, int] | None:
    """Mean ADE (m) over a row's training seeds (labels `label` and `label [seed N]`, each on
    the same samples) and the number of seeds; None when the row has no entry."""
    vals = [r["ade"] for r in rows if r["actor_type"] == actor_type and " @ " not in
            r["predictor"] and (r["predictor"] == label
                                or r["predictor"].startswith(label + " [seed "))]
    return (sum(vals) / len(vals), len(vals)) if vals else None


def _markdown(study: dict, source: str) -> str:
    from metrics.study.labels import display_label
    from metrics.study.verdict_pages import upgrade_row

    rows, cfg = study["table2"], study["config"]
    verdicts = [upgrade_row(v) for v in study["verdicts"]]
    verdict = {(v["actor_type"], v["row"]): v for v in verdicts if v["metric"] == "ade"}
    head = ["row"] + [f"{t} {c}" for t in _TYPES for c in (
        "ADE 6 s (m), mean over seeds", "delta ADE vs full (m), mean over seeds [95 %]",
        "verdict")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label in _main_rows(study):
        cells = [display_label(label, cfg.get("raster_size"))]
        for t in _TYPES:
            m = _mean_ade(rows, t, label)
            cells.append(f"{m[0]:.2f} ({m[1]} seed{'s' if m[1] > 1 else ''})" if m else "—")
            v = verdict.get((t, label))
            cells += ([f"{v['delta_m']:+.2f} [{v['delta_lo_m']:+.2f}, {v['delta_hi_m']:+.2f}]",
                       v["verdict"]] if v else ["", ""])
        lines.append("| " + " | ".join(cells) + " |")
    n = {t: next((r["n"] for r in rows if r["actor_type"] == t
                  and r["predictor"] == "constant velocity"), 0) for t in _TYPES}
    seeds = len(cfg.get("model_seeds", [0]))
    scale = (f"Scale: preset `{study.get('preset', '?')}`, {cfg['iterations']} iterations of batch "
             f"{cfg['batch']} per VRU row, {cfg.get('raster_size') or 300} px rasters (the 0.1 / "
             f"0.2 / 0.3 m presets keep their field of view, so their real resolution is the one "
             f"in the row label), {seeds} training seed(s) per RasterNet row, test samples: "
             f"{n['bicycle']} bicyclist, {n['pedestrian']} pedestrian (seeds {cfg['test_seeds']} "
             f"of {', '.join(cfg['scenarios'])}, plus {', '.join(cfg['heldout_scenarios'])} never "
             f"seen in training). Both numeric columns are means over the row's training seeds "
             f"on the same samples, so delta = ADE(row) - ADE(full RasterNet 0.2 m row) of this "
             f"table; its interval resamples actors and seeds. Verdict: `metrics.study.paper` "
             f"from that interval and the paper's Table II difference by the rounding rule "
             f"(docs/results/study_verdicts.md). Written from `{source}` by "
             f"`python -m metrics.study.results_table`. {ukf_row_note(study)}")
    return "\n".join(lines) + "\n\n" + scale + "\n"


def replace_block(text: str, block: str, source: str) -> str:
    """`text` with the block between BEGIN and END replaced by `block`."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ResultsTableError(f"{source}: needs exactly one {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return f"{head}{BEGIN}\n{block}{END}{tail}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--study", type=Path, default=Path("docs/results/study.json"),
                   help="PREFIX.json written by metrics.study.run")
    p.add_argument("--readme", type=Path, default=Path("README.md"))
    p.add_argument("--check", action="store_true",
                   help="do not write; exit 1 when the README's block differs")
    args = p.parse_args(argv)
    try:
        try:
            study = json.loads(args.study.read_text())
        except (OSError, ValueError) as e:
            raise ResultsTableError(f"{args.study}: {type(e).__name__}: {e}") from None
        try:
            text = args.readme.read_text()
        except OSError as e:
            raise ResultsTableError(f"{args.readme}: {e}") from None
        new = replace_block(text, table_markdown(study, args.study.as_posix()), str(args.readme))
    except ResultsTableError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.check:
        if new != text:
            print(f"{args.readme}: the results table differs from {args.study}; run "
                  f"python -m metrics.study.results_table --study {args.study} --readme {args.readme}",
                  file=sys.stderr)
            return 1
        return 0
    if new != text:
        write_text_atomic(args.readme, new)
    print(f"{args.readme}: results table from {args.study}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
