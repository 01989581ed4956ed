"""`python -m metrics.study --from-json STUDY_JSON`: a committed study's verdict pages rewritten
from its JSON, without retraining or evaluating (`from_json`)."""

from __future__ import annotations

import json
from pathlib import Path

from metrics.study import paper_record as rec
from metrics.study.labels import relabel_markdown, ukf_row_note
from metrics.study.paper import FULL_ROW
from metrics.study.verdict_pages import VERDICT_HEADING, replace_section, unpaired_rows, \
    upgrade_row, verdict_page, verdict_section
from sim.common.outputs import write_text_atomic

__all__ = ["from_json"]


def from_json(study_json: Path, results: Path, prefix: str, command: str) -> Path:
    """Rewrite PREFIX_verdicts.md in `results` from a committed study JSON without retraining:
    its stored paired ADE verdicts re-read by the rounding rule (`upgrade_row`), and where the
    JSON has no paired DE@1s / DE@5s or between-row verdicts (older studies kept no per-sample
    errors), unpaired bounds from its summary rows (`unpaired_rows`), said so on the page.
    When the JSON is PREFIX.json in `results`, its `verdicts` and `subset_verdicts` are rewritten in
today's form too (the measured numbers kept, the paper's fields and the verdict recomputed), and
PREFIX.md's verdict sections and row labels are redone; the rest of both files is left as it was.
Returns the page's path. Raises ValueError naming the file for a JSON that is not a study's."""
    try:
        study = json.loads(Path(study_json).read_text())
        verdicts = [upgrade_row(r) for r in study["verdicts"]]
        subsets = [upgrade_row(r) for r in study.get("subset_verdicts", [])]
        table2, cfg = study["table2"], study["config"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{study_json}: not a metrics.study JSON ({type(e).__name__}: {e})") \
            from None
    note = ""
    claims = [upgrade_row(r) for r in study.get("claims", [])]
    if not any(r["metric"] != "ade" for r in verdicts):
        base = {(r["row"], r["actor_type"]) for r in verdicts}
        verdicts += unpaired_rows(table2, [(row, FULL_ROW, t) for row, t in sorted(base)],
                                  ("de1", "de5"))
        note = (f"Rewritten from `{study_json}` by `{command}`: that JSON holds the paired ADE "
                "verdicts with their intervals but no per-sample errors, so the DE@1s / DE@5s "
                "rows and the claims between rows are *unpaired bounds* from its summary rows "
                "(training seed 0 only; wider than a paired interval). A fresh `python -m "
                "metrics.study` run writes all of them paired.")
    note = f"{note} {ukf_row_note(study)}".strip()
    order = list(dict.fromkeys(r["row"] for r in verdicts))
    verdicts.sort(key=lambda r: (r["actor_type"], order.index(r["row"]),
                                 rec.METRICS.index(r["metric"])))
    if not claims:
        claims = unpaired_rows(table2, [(c.row, c.ref, c.actor_type) for c in rec.BETWEEN_CLAIMS],
                               rec.METRICS)
    from metrics.study import context_subsets

    subset_md = context_subsets.verdict_section(subsets) if subsets else ""
    argv = " ".join(study.get("argv", []))
    page = verdict_page(f"Computed verdicts, preset `{study.get('preset', '?')}`",
                        f"python -m metrics.study {argv}".strip(),
                        verdicts, claims, subset_md, note, cfg.get("raster_size"))
    out = Path(results) / f"{prefix}_verdicts.md"
    write_text_atomic(out, page)
    # the JSON's verdict records re-read the same way: measured fields kept, paper fields redone
    study_out = Path(results) / f"{prefix}.json"
    if study_out.resolve() == Path(study_json).resolve():
        study["verdicts"] = [r for r in verdicts if r.get("pairing") == "paired"]
        study["subset_verdicts"] = subsets
        write_text_atomic(study_out, json.dumps(study, indent=2) + "\n")
    md_path = Path(results) / f"{prefix}.md"
    if md_path.is_file():  # its verdict sections and its labels; the rest is left as it was
        md = replace_section(md_path.read_text(), VERDICT_HEADING[:12],
                             verdict_section(verdicts, claims, note))
        if subsets:
            md = replace_section(md, "### Verdicts of ",
                                 context_subsets.verdict_section(subsets, "###"))
        write_text_atomic(md_path, relabel_markdown(md, cfg.get("raster_size")))
    return out
