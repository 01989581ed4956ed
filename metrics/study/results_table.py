"""The README's results table, written from a study's JSON (never typed by hand).

Reads PREFIX.json of `metrics.study.run` (Table II rows per VRU type with 95 % intervals, the computed
verdicts against the paper) and replaces the block between the markers

    <!-- results-table: begin -->
    <!-- results-table: end -->

in the README with a table of ADE per row and type (training seed 0's row, as the study's main
table), the paired delta against the full RasterNet row averaged over training seeds with its
interval and its computed verdict, and a line stating the scale. tests/test_results_table.py
checks that the committed README holds exactly what this writes from the committed JSON.

    python -m metrics.study.results_table --study docs/results/study.json --readme README.md
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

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


def _markdown(study: dict, source: str) -> str:
    rows, cfg, verdicts = study["table2"], study["config"], study["verdicts"]
    by = {(r["actor_type"], r["predictor"]): r for r in rows}
    verdict = {(v["actor_type"], v["row"]): v for v in verdicts}
    head = ["row"] + [f"{t} {c}" for t in _TYPES for c in ("ADE 6 s (m)", "delta vs full (m)",
                                                          "verdict")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for label in _main_rows(study):
        cells = [label]
        for t in _TYPES:
            r = by.get((t, label))
            cells.append(f"{r['ade']:.2f} [{r['ade_lo']:.2f}, {r['ade_hi']:.2f}]" if r else "—")
            v = verdict.get((t, label))
            cells += ([f"{v['delta_m']:+.2f} [{v['delta_lo_m']:+.2f}, {v['delta_hi_m']:+.2f}]",
                       v["verdict"]] if v else ["", ""])
        lines.append("| " + " | ".join(cells) + " |")
    n = {t: next((r["n"] for r in rows if r["actor_type"] == t
                  and r["predictor"] == "constant velocity"), 0) for t in _TYPES}
    seeds = len(cfg.get("model_seeds", [0]))
    scale = (f"Scale: preset `{study.get('preset', '?')}`, {cfg['iterations']} iterations of batch "
             f"{cfg['batch']} per VRU row, {cfg.get('raster_size') or 300} px rasters, {seeds} "
             f"training seed(s) per RasterNet row, test samples: {n['bicycle']} bicyclist, "
             f"{n['pedestrian']} pedestrian (seeds {cfg['test_seeds']} of "
             f"{', '.join(cfg['scenarios'])}, plus {', '.join(cfg['heldout_scenarios'])} never "
             f"seen in training). ADE of the training-seed-0 model with its 95 % interval resampling "
             f"actors; delta = ADE(row) - "
             f"ADE(full RasterNet 0.2 m row) on the same samples, mean over training seeds, "
             f"interval resampling actors and seeds; verdict computed by `metrics.study.paper` from that "
             f"interval and the sign of the paper's effect. Written from `{source}` by "
             f"`python -m metrics.study.results_table`.")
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
