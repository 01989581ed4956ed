"""The study's verdict pages: tables of computed verdicts, the rounding rule's tie check, the
paper's internal conflicts, and the readers of an older study JSON's verdicts (`upgrade_row`,
`unpaired_rows`; `metrics.study.rewrite` puts them together for `--from-json`).

Every cell is computed from verdict rows (`metrics.study.paper.verdict_rows` / `claim_rows`)
and the paper's record (`metrics.study.paper_record`); nothing is typed.
"""

from __future__ import annotations

from metrics.study import paper_record as rec
from metrics.study.labels import relabel_markdown
from metrics.study.paper import FULL_ROW, tie_margin_m, verdict
from metrics.study.paper_record import paper_conflicts, paper_reading

__all__ = ["VERDICT_NOTE", "verdict_table", "tie_section", "conflict_section", "verdict_page",
           "upgrade_row", "unpaired_rows", "verdict_section", "replace_section",
           "VERDICT_HEADING"]

VERDICT_NOTE = (
    "delta = error(row) - error(reference row) on the same test samples (samples with their whole "
    "6 s ground truth), per Table II column (avg = ADE over 6 s, @1s, @5s); mean and 95 % interval "
    "from a bootstrap resampling actors and (with several) training seeds "
    "(`metrics.study.paper.paired_delta`). The paper's difference of the same two Table II cells "
    "is read by the rounding rule (`metrics.study.paper.verdict`; the table prints two decimals, "
    "one step = 0.01 m): two steps or more (*directional*): **agrees** if our interval lies on the "
    "paper's side of 0, **disagrees** if on the other, else **inconclusive**; one step "
    "(*rounding*): **within the paper's rounding**, no direction can be read (our delta and "
    "interval are still shown); zero (*tie*): **agrees** if our interval lies within ±margin (the "
    "0.01 m step scaled from the paper's reference cell to ours), **disagrees** if wholly outside, "
    "else **inconclusive**. The Sec. IV-B text claim is shown beside each row; the paper's values "
    "and sources: `metrics.study.paper_record` (Table I, Table II, Sec. IV-A/B).")
_SIGN = {None: "", 1: "worse", -1: "better", 0: "no change / close"}
VERDICT_HEADING = "## Verdicts: each row against the full RasterNet row, paired on the same test samples"


def _f(x, fmt: str = ".2f") -> str:
    return "—" if x is None else format(x, fmt)


def verdict_table(rows: list[dict]) -> str:
    """Markdown table of verdict rows (`verdict_rows` / `claim_rows` / `upgrade_row` output)."""
    head = ["actor type", "row", "vs", "column", "ours row / ref (m)", "delta (m) [95 %]",
            "paper row / ref (delta)", "reading", "verdict", "Sec. IV-B claim",
            "samples / actors / seeds"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        unpaired = r.get("pairing") == "unpaired bound"
        delta = f"{r['delta_m']:+.3f} [{r['delta_lo_m']:+.3f}, {r['delta_hi_m']:+.3f}]"
        paper = (f"{_f(r['paper_row_m'])} / {_f(r['paper_ref_m'])} ({r['paper_delta_m']:+.2f})"
                 if r["paper_delta_m"] is not None else "not in the paper")
        reading = r["reading"] + (f" (±{r['margin_m']:.3f})" if r["reading"] == "tie" else "")
        claim = r.get("claim") or ""
        if claim and r.get("claim_sign") is not None:
            claim += f" ({_SIGN[r['claim_sign']]})"
        lines.append("| " + " | ".join([
            r["actor_type"], r["row"], r["ref"], rec.METRIC_TITLES[r["metric"]],
            f"{r['row_m']:.3f} / {r['ref_m']:.3f}",
            delta + (" unpaired bound" if unpaired else ""), paper, reading,
            f"**{r['verdict']}**", claim,
            f"{r['n']} / {r['actors']} / {r['seeds_row']} vs {r['seeds_ref']}"]) + " |")
    return "\n".join(lines) + "\n"


def tie_section(rows: list[dict]) -> str:
    """Markdown: for every tie cell, how narrow our interval must be to ever agree (2 x margin)
    and whether it is."""
    ties = [r for r in rows if r["reading"] == "tie"]
    if not ties:
        return ""
    lines = ["| actor type | row | vs | column | tie band ±margin (m) | interval width needed (m) "
             "| ours (m) | reached |", "|---|---|---|---|---|---|---|---|"]
    for r in ties:
        width = r["delta_hi_m"] - r["delta_lo_m"]
        lines.append(f"| {r['actor_type']} | {r['row']} | {r['ref']} | "
                     f"{rec.METRIC_TITLES[r['metric']]} | {r['margin_m']:.4f} | "
                     f"<= {r['tie_width_m']:.4f} | {width:.4f} | "
                     f"{'yes' if width <= r['tie_width_m'] else 'no'} |")
    reached = sum(r["delta_hi_m"] - r["delta_lo_m"] <= r["tie_width_m"] for r in ties)
    return ("A tie in Table II (equal printed values) means the paper's true difference lies "
            "within ±0.01 m. Our interval can only *agree* with a tie when it fits inside the band "
            f"±margin, so its width must be at most 2 x margin. Reached in {reached} of "
            f"{len(ties)} tie cells:\n\n" + "\n".join(lines) + "\n")


def conflict_section() -> str:
    """Markdown: the paper's Sec. IV-B claims that its own Table II contradicts (listed, not
    resolved: the verdicts follow the table by the rounding rule)."""
    out = []
    for c in paper_conflicts():
        cells = ", ".join(f"{rec.METRIC_TITLES[m]} {d:+.2f}" for m, d in c["paper_delta_m"].items())
        out.append(f"- {c['actor_type']}, {c['row']}: the text says \"{c['claim']}\" "
                   f"({_SIGN[c['claim_sign']]}); Table II against the base row: {cells} m"
                   + (f" (the {', '.join(rec.METRIC_TITLES[m] for m in c['opposite'])} column "
                      "moves the other way)" if c["opposite"] else "") + ".")
    return "\n".join(out) + "\n" if out else "None.\n"


def verdict_page(title: str, command: str, verdicts: list[dict], claims: list[dict],
                 subset_md: str = "", note: str = "", raster_size: int | None = None) -> str:
    """The whole PREFIX_verdicts.md: rule, verdicts against the base row, the claims between
    rows, the tie check, the paper's conflicts and (optional) the subset section."""
    md = [f"# {title}", "", f"Command: `{command}`", "", *([note, ""] if note else []),
          VERDICT_NOTE, "", "## Each row against the full RasterNet 0.2 m row", "",
          verdict_table(verdicts),
          "## Claims between rows (Sec. IV-B findings 1, 2 and 9)", "",
          verdict_table(claims) if claims else "None computed.\n",
          "## Ties: can our interval agree with them?", "", tie_section(verdicts + claims),
          "## Where the paper's text and its Table II disagree", "",
          "Listed, not resolved: the verdicts above read the table.", "", conflict_section(),
          rec.TABLE2_NOTE, ""]
    if subset_md:
        md += [subset_md, ""]
    return relabel_markdown("\n".join(md), raster_size)


def verdict_section(verdicts: list[dict], claims: list[dict], note: str = "") -> str:
    """The verdict section of PREFIX.md (heading included): the rule, the rows against the base
    row, and the claims between rows."""
    return "\n".join([VERDICT_HEADING, "", *([note, ""] if note else []), VERDICT_NOTE, "",
                      verdict_table(verdicts), "### Claims between rows (Sec. IV-B findings 1, 2 "
                      "and 9)", "", verdict_table(claims) if claims else "None computed.\n"])


def replace_section(text: str, heading_start: str, new: str) -> str:
    """`text` with the section whose heading line starts with `heading_start` (up to the next
    heading of the same or a higher level) replaced by `new`. Raises ValueError if absent."""
    lines = text.split("\n")
    start = next((i for i, ln in enumerate(lines) if ln.startswith(heading_start)), None)
    if start is None:
        raise ValueError(f"no section {heading_start!r}")
    level = len(heading_start) - len(heading_start.lstrip("#"))
    end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("#")
                and len(lines[i]) - len(lines[i].lstrip("#")) <= level), len(lines))
    return "\n".join(lines[:start] + new.rstrip("\n").split("\n") + [""] + lines[end:])


def upgrade_row(r: dict) -> dict:
    """A verdict row of an older study JSON (ADE against the base row: full_ade_m, row_ade_m,
    seeds_full, the old sign rule) in today's form, its reading and verdict recomputed from its
    stored interval by the rounding rule. Rows already in today's form come back unchanged."""
    if "metric" in r:
        return r
    row, atype = r["row"], r["actor_type"]
    p_delta = rec.paper_delta_m(row, FULL_ROW, atype, "ade")
    p_ref = rec.paper_value(FULL_ROW, atype, "ade")
    margin = tie_margin_m(r["full_ade_m"], p_ref)
    claim = rec.CLAIMS.get((row, atype))
    out = {k: r[k] for k in ("actor_type", "row", "n", "actors", "seeds_row", "delta_m",
                             "delta_lo_m", "delta_hi_m", "scale") if k in r}
    out |= {"ref": FULL_ROW, "metric": "ade", "seeds_ref": r["seeds_full"], "ref_m": r["full_ade_m"],
            "row_m": r["row_ade_m"], "paper_row_m": rec.paper_value(row, atype, "ade"),
            "paper_ref_m": p_ref, "paper_delta_m": p_delta, "reading": paper_reading(p_delta),
            "margin_m": margin, "tie_width_m": 2 * margin,
            "verdict": verdict(r["delta_lo_m"], r["delta_hi_m"], p_delta, margin),
            "claim": claim.text if claim else "", "claim_sign": claim.sign if claim else None,
            "source": "not in the paper (our row)" if row in rec.NOT_IN_PAPER else
            "Table II" + (f", {claim.source}" if claim else ""), "pairing": "paired"}
    if "subset" in r:
        out["subset"] = r["subset"]
    return out


def unpaired_rows(table2: list[dict], pairs: list[tuple[str, str, str]],
                  metrics: tuple[str, ...]) -> list[dict]:
    """Verdicts from a study JSON's summary rows where its per-sample errors are missing: for
    each (row, ref, actor type) and metric, our interval of row - ref is the conservative bound
    [row_lo - ref_hi, row_hi - ref_lo] of the two 95 % intervals (training seed 0's models, not
    paired, so it is wider than a paired interval); rows missing from `table2` are skipped."""
    by = {(r["actor_type"], r["predictor"]): r for r in table2}
    out = []
    for row, ref, atype in pairs:
        a, b = by.get((atype, row)), by.get((atype, ref))
        if a is None or b is None:
            continue
        claim = next((c for c in rec.BETWEEN_CLAIMS if (c.row, c.ref, c.actor_type)
                      == (row, ref, atype)), None) or rec.CLAIMS.get((row, atype))
        for m in metrics:
            p_delta, p_ref = (rec.paper_delta_m(row, ref, atype, m),
                              rec.paper_value(ref, atype, m))
            lo, hi = a[f"{m}_lo"] - b[f"{m}_hi"], a[f"{m}_hi"] - b[f"{m}_lo"]
            margin = tie_margin_m(b[m], p_ref)
            out.append({"actor_type": atype, "row": row, "ref": ref, "metric": m,
                        "n": min(a["n"], b["n"]), "actors": "—", "seeds_row": 1, "seeds_ref": 1,
                        "ref_m": b[m], "row_m": a[m], "delta_m": a[m] - b[m], "delta_lo_m": lo,
                        "delta_hi_m": hi, "paper_row_m": rec.paper_value(row, atype, m),
                        "paper_ref_m": p_ref, "paper_delta_m": p_delta,
                        "reading": paper_reading(p_delta), "margin_m": margin,
                        "tie_width_m": 2 * margin, "verdict": verdict(lo, hi, p_delta, margin),
                        "claim": claim.text if claim else "",
                        "claim_sign": claim.sign if claim else None,
                        "finding": getattr(claim, "finding", None), "pairing": "unpaired bound"})
    return out
