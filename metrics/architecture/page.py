"""The results page of `python -m metrics.architecture`: Table I's paper values beside ours in
every column, the ratios the paper's argument rests on, computed orderings against the paper's,
the cost detail (fusion heads' own share) and the CSV.

The paper's values come from `metrics.study.paper_record.TABLE1` (Table I); ours are measured
(`metrics.architecture.measure`) on this machine, on the CPU unless a CUDA device was timed.
"""

from __future__ import annotations

import csv
import os
import platform
from pathlib import Path

import torch

from metrics.architecture.measure import RATIO_DEN, RATIO_NUM, ArchRow, BenchConfig, RunLoad, \
    ratio
from metrics.study import paper_record as rec
from predictor.models.heads import HEAD_FORMS

__all__ = ["CPU_RATIO_TARGET", "render_markdown", "fusion_comparison", "orderings",
           "write_results"]

# The project's own goal for the CPU latency ratio, not the paper's (its GPU ratio: 10.4 / 21.3)
CPU_RATIO_TARGET = 0.4
_PAPER_RATIO = rec.TABLE1[RATIO_NUM].latency_ms / rec.TABLE1[RATIO_DEN].latency_ms
PARAM_RULE = (
    "Parameters, one rule for every architecture (Table I: \"parameters exclude the fusion "
    "layers\"): the input adapter and the convolutional feature extractor up to its pooled "
    "feature vector; every fully connected layer after it belongs to the fusion head and is left "
    "out (`params total` adds it back). torchvision puts AlexNet's fc6 / fc7 in the classifier "
    "that the fusion head replaces, so our AlexNet count is its five conv layers; the paper's "
    "70.3M evidently counts AlexNet's fully connected layers too, so that cell differs by what "
    "is counted, not by the rule.")
MAC_RULE = (
    "MAC: Table I defines it as the sum of the tensor sizes of all graph nodes; ours is that sum "
    "over the torch.fx graph at batch 1, float32: the inputs, every parameter and buffer (graph "
    "constants, as a TensorFlow graph holds its variables) and every op output (`act (MB)`: the "
    "op outputs alone). Ops: op nodes of the torch.fx graph; the paper counts operations of a "
    "TensorFlow graph, a finer-grained graph, so only orderings and ratios compare. FLOPs: "
    "torch.utils.flop_counter, a multiply-add counts 2 (MACs = FLOPs / 2).")


def _environment(cfg: BenchConfig) -> str:
    cpu = platform.processor() or platform.machine()
    parts = [f"torch {torch.__version__}",
             f"CPU {cpu} ({os.cpu_count()} cores), {cfg.threads} threads"]
    if "cuda" in cfg.devices:
        parts.append(f"GPU {torch.cuda.get_device_name(0)}")
    return "; ".join(parts)


def _latency_keys(cfg: BenchConfig) -> list[str]:
    """Latency columns: the torch devices, then "onnx" (onnxruntime, CPU) when timed."""
    return list(cfg.devices) + (["onnx"] if cfg.onnx else [])


def _runtime(cfg: BenchConfig, key: str) -> str:
    """Words for a latency key: runtime, device and layout."""
    if key == "onnx":
        return "onnxruntime CPU"
    return f"torch {key.upper() if key == 'cuda' else 'CPU'} {cfg.layout_name(key)}"


def _si(x: float) -> str:
    for div, unit in ((1e9, "G"), (1e6, "M"), (1e3, "K")):
        if abs(x) >= div:
            return f"{x / div:.3g}{unit}"
    return f"{x:.3g}"


def _fmt_ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _side_by_side(rows: list[ArchRow], cfg: BenchConfig, ade: dict) -> list[str]:
    keys = _latency_keys(cfg)
    head = ["arch", "ADE paper (m)", "ADE ours (m)", "latency paper (ms)"]
    head += [f"latency ours {_runtime(cfg, k)} (ms)" for k in keys]
    head += ["FLOPS paper", "FLOPs ours", "params paper", "params ours", "MAC paper (MB)",
             "MAC ours (MB)", "ops paper", "ops ours"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        p = rec.TABLE1.get(r.label)
        a = ade.get(r.label)
        cells = [r.label, f"{p.ade_m:.2f}" if p else "—", f"{a['ade']:.2f}" if a else "—",
                 f"{p.latency_ms:.1f}" if p else "—"]
        cells += [_fmt_ms(r.median_ms(k)) for k in keys]
        cells += [_si(p.flops) if p else "—", _si(r.flops), _si(p.params) if p else "—",
                  _si(r.params), f"{p.mac_mb:.0f}" if p else "—", f"{r.mac_mb:.1f}",
                  str(p.ops) if p else "—", str(r.ops)]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _ratio_lines(rows: list[ArchRow], cfg: BenchConfig) -> list[str]:
    by = {r.label: r for r in rows}
    num, den, pn, pd = by.get(RATIO_NUM), by.get(RATIO_DEN), rec.TABLE1[RATIO_NUM], \
        rec.TABLE1[RATIO_DEN]
    if num is None or den is None:
        return ["(needs both rows)"]
    lines = ["| quantity | paper (Table I) | ours |", "|---|---|---|"]
    for k in _latency_keys(cfg):
        rt = ratio(rows, k)
        lines.append(f"| latency, ours {_runtime(cfg, k)} (paired median) | "
                     f"{pn.latency_ms} / {pd.latency_ms} = {_PAPER_RATIO:.2f} (GPU) | "
                     f"{'-' if rt is None else f'{rt:.3f}'} |")
    for name, pa, pb, a, b in (("MAC", pn.mac_mb, pd.mac_mb, num.mac_mb, den.mac_mb),
                               ("ops", pn.ops, pd.ops, num.ops, den.ops),
                               ("FLOPs", pn.flops, pd.flops, num.flops, den.flops),
                               ("params", pn.params, pd.params, num.params, den.params)):
        lines.append(f"| {name} | {pa / pb:.2f} | {a / b:.2f} |")
    return lines


def _ours(r: ArchRow, column: str, cfg: BenchConfig, ade: dict) -> float | None:
    if column == "latency":
        return r.median_ms(cfg.devices[0])
    if column == "ade":
        return ade.get(r.label, {}).get("ade")
    return {"flops": r.flops, "params": r.params, "mac_mb": r.mac_mb, "ops": r.ops}[column]


def _overlap(a: dict, b: dict) -> bool:
    return a["ade_lo"] <= b["ade_hi"] and b["ade_lo"] <= a["ade_hi"]


def orderings(rows: list[ArchRow], cfg: BenchConfig, ade: dict) -> list[str]:
    """Computed lines: per Table I column, the lowest and highest architecture in the paper and
    in ours (agrees / disagrees; a tie in ours agrees when it holds the paper's), and FMNet
    spatial against concat fusion in every column. ADE is compared by the two 95 % intervals of
    the study (inconclusive where they overlap)."""
    labels = [r.label for r in rows if r.label in rec.TABLE1]
    by = {r.label: r for r in rows}
    paper_col = {"ade": "ade_m", "latency": "latency_ms", "flops": "flops", "params": "params",
                 "mac_mb": "mac_mb", "ops": "ops"}
    out = []
    for col, attr in paper_col.items():
        ours = {k: _ours(by[k], col, cfg, ade) for k in labels}
        if len(labels) < 2 or any(v is None for v in ours.values()):
            continue
        paper = {k: getattr(rec.TABLE1[k], attr) for k in labels}
        for word, pick in (("lowest", min), ("highest", max)):
            p, best = pick(paper, key=paper.get), pick(ours.values())
            tied = [k for k in labels if ours[k] == best]  # ours may tie (FMNet's two backbones)
            verdict = "agrees" if p in tied else "disagrees"
            if col == "ade" and verdict == "disagrees" and _overlap(ade[p], ade[tied[0]]):
                verdict = "inconclusive"  # the two 95 % intervals overlap
            out.append(f"- {col} {word}: paper {p}, ours {' = '.join(tied)}: **{verdict}**")
    if {"fmnet_spatial", "fmnet_concat"} <= set(labels):
        sp, cc = by["fmnet_spatial"], by["fmnet_concat"]
        for col, attr in paper_col.items():
            a, b = _ours(sp, col, cfg, ade), _ours(cc, col, cfg, ade)
            if a is None or b is None:
                continue
            p = getattr(rec.TABLE1["fmnet_spatial"], attr) - getattr(rec.TABLE1["fmnet_concat"], attr)
            if col == "ade":
                lo = ade["fmnet_spatial"]["ade_lo"] - ade["fmnet_concat"]["ade_hi"]
                hi = ade["fmnet_spatial"]["ade_hi"] - ade["fmnet_concat"]["ade_lo"]
                side = 1 if lo > 0 else -1 if hi < 0 else 0
            else:
                side = (a > b) - (a < b)
            want = (p > 0) - (p < 0)
            word = "inconclusive" if side == 0 and col == "ade" else (
                "agrees" if side == want else "disagrees")
            fmt = _si if col in ("flops", "params") else (lambda x: f"{x:.4g}")
            word += " (equal)" if side == 0 and col != "ade" else ""
            out.append(f"- fmnet_spatial vs fmnet_concat, {col}: paper "
                       f"{'lower' if want < 0 else 'higher' if want > 0 else 'equal'}, ours "
                       f"{fmt(a)} vs {fmt(b)}: **{word}**")
    return out


def _times(a: float, b: float) -> str:
    return f"{a / b:.3f}x" if b else "—"


def fusion_comparison(rows: list[ArchRow]) -> str | None:
    """One computed line: FMNet's spatial against its concat fusion head (params, FLOPs, MAC, ops)
    and whether spatial is cheaper in params and FLOPs; None without both FMNet rows."""
    by = {r.label: r for r in rows}
    sp, cc = by.get("fmnet_spatial"), by.get("fmnet_concat")
    if sp is None or cc is None:
        return None
    cheaper = sp.head_params < cc.head_params and sp.head_flops < cc.head_flops
    return (f"{sp.head_form} heads, fmnet_spatial vs fmnet_concat fusion head: params "
            f"{sp.head_params:,} vs {cc.head_params:,} ({_times(sp.head_params, cc.head_params)}), "
            f"FLOPs {sp.head_flops / 1e6:.2f}M vs {cc.head_flops / 1e6:.2f}M "
            f"({_times(sp.head_flops, cc.head_flops)}), MAC {sp.head_mac_mb:.2f} vs "
            f"{cc.head_mac_mb:.2f} MB, ops {sp.head_ops} vs {cc.head_ops}; whole model FLOPs "
            f"{sp.flops / 1e6:.1f}M vs {cc.flops / 1e6:.1f}M: spatial cheaper in params and FLOPs: "
            f"{'yes' if cheaper else 'no'}")


_STATIC_HEAD = ["arch", "params (excl. fusion)", "head params", "params total", "FLOPs (M)",
                "head FLOPs (M)", "MACs (M)", "MAC (MB)", "act (MB)", "head MAC (MB)", "ops",
                "head ops"]


def _static_cells(r: ArchRow) -> list[str]:
    return [r.label, f"{r.params:,}", f"{r.head_params:,}", f"{r.params_total:,}",
            f"{r.flops / 1e6:.1f}", f"{r.head_flops / 1e6:.2f}", f"{r.macs / 1e6:.1f}",
            f"{r.mac_mb:.1f}", f"{r.act_mb:.1f}", f"{r.head_mac_mb:.2f}", str(r.ops),
            str(r.head_ops)]


def _headline(rows: list[ArchRow], cfg: BenchConfig) -> str:
    key = cfg.devices[0]
    rt = ratio(rows, key)
    val = "not measured" if rt is None else f"**{rt:.3f}**"
    return (f"Headline: {RATIO_NUM} / {RATIO_DEN} latency = {val}, measured with "
            f"{_runtime(cfg, key)} ({cfg.threads} threads, batch {cfg.batch}, "
            f"{cfg.input_size} px), the layout the project runs; the paper's is "
            f"{_PAPER_RATIO:.2f} on a GTX 1080Ti with TensorFlow.")


def render_markdown(rows: list[ArchRow], cfg: BenchConfig, command: str,
                    forms: list[ArchRow] | None = None, load: RunLoad | None = None,
                    ade: dict | None = None, ade_source: str = "") -> str:
    """The results page. forms: `head_form_rows`; load: the machine load line; ade: case label ->
    {"ade", "ade_lo", "ade_hi"} (m) of our study's vehicle models (`ade_source` names it)."""
    ade = ade or {}
    devs = _latency_keys(cfg)
    ours_where = "on the CPU" if "cuda" not in cfg.devices else "on the CPU and GPU named above"
    lines = ["# Architecture cost: Chou et al. 2020, Table I, the paper's values beside ours", "",
             f"Generated by `{command}`.", "", _headline(rows, cfg), "",
             f"Environment: {_environment(cfg)}. Input {cfg.input_size}x{cfg.input_size}x3, "
             f"state_dim {cfg.state_dim}; latency = median of {cfg.repeats} round-robin rounds "
             f"after {cfg.warmup} warm-up rounds, every model in the same layout"
             f"{'; onnx = onnxruntime CPU with the same threads' if cfg.onnx else ''}.",
             *([load.line()] if load is not None else []),
             f"Fusion heads in the {cfg.head_form!r} form (predictor.models.heads).", "",
             "## Table I side by side", "",
             f"Paper: {rec.TABLE1_DEFINITIONS} Ours: measured {ours_where} (latency is not "
             "comparable in absolute terms: another device and runtime); ADE ours: "
             + (f"our study's vehicle models ({ade_source})." if ade else "not given (--study)."),
             "", *_side_by_side(rows, cfg, ade), "", PARAM_RULE, "", MAC_RULE, "",
             f"## Ratios the paper's argument rests on: {RATIO_NUM} / {RATIO_DEN}", "",
             *_ratio_lines(rows, cfg), "",
             "## Orderings: the paper's against ours (computed)", "", rec.TABLE1_FINDINGS, "",
             *orderings(rows, cfg, ade), "", "## Cost detail (ours)", "",
             "head columns = the fusion head's own cost: the whole model minus its backbone "
             "alone (state join + trajectory head); FLOPs, MAC and ops are whole-model totals.", "",
             "| " + " | ".join(_STATIC_HEAD + [f"{d} b{cfg.batch} {s} (ms)" for d in devs
                                             for s in ("median", "min")]) + " |",
             "|" + "---|" * (len(_STATIC_HEAD) + 2 * len(devs))]
    for r in rows:
        cells = _static_cells(r) + [_fmt_ms(f(d)) for d in devs for f in (r.median_ms, r.min_ms)]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "## Fusion heads", ""]
    if (line := fusion_comparison(rows)) is not None:
        lines += [f"- {line}"]
    if forms:
        lines += ["", "FMNet in each head form (batch 1, same counters; no latency):", "",
                  "| head form | " + " | ".join(_STATIC_HEAD) + " |",
                  "|" + "---|" * (len(_STATIC_HEAD) + 1)]
        lines += ["| " + " | ".join([r.head_form] + _static_cells(r)) + " |" for r in forms]
        lines += [""] + [f"- {line}" for form in HEAD_FORMS
                         if (line := fusion_comparison([r for r in forms if r.head_form == form]))]
    lines += _fmnet_lines(rows, cfg)
    return "\n".join(lines) + "\n"


def _fmnet_lines(rows: list[ArchRow], cfg: BenchConfig) -> list[str]:
    by = {r.label: r for r in rows}
    lines = ["", "## FMNet against the paper", ""]
    fm = by.get("fmnet_spatial") or by.get("fmnet_concat")
    if fm is not None and cfg.input_size == 300:
        p = rec.TABLE1[fm.label]
        lines += [
            f"- params {fm.params:,} vs paper {_si(p.params)} ({100 * (fm.params / p.params - 1):+.1f}%)",
            f"- FLOPs ({fm.label}, whole model) {fm.flops / 1e6:.1f}M vs paper {_si(p.flops)} "
            f"({100 * (fm.flops / p.flops - 1):+.1f}%); as multiply-adds {fm.macs / 1e6:.1f}M "
            f"({100 * (fm.macs / p.flops - 1):+.1f}%), so the paper's figure reads as 2 x "
            f"multiply-adds",
            f"- MAC {fm.mac_mb:.1f} MB vs paper {p.mac_mb:.0f} MB, both the sum of the tensor "
            f"sizes of all graph nodes (ours: {fm.act_mb:.1f} MB of it are op outputs)"]
    lines += ["", f"## Latency ratio {RATIO_NUM} / {RATIO_DEN} per runtime", "",
              f"The paper's ratio is {rec.TABLE1[RATIO_NUM].latency_ms} / "
              f"{rec.TABLE1[RATIO_DEN].latency_ms} = {_PAPER_RATIO:.2f} (GPU, TensorFlow). The "
              f"CPU target <= {CPU_RATIO_TARGET} is this project's own goal, not the paper's.", ""]
    for d in _latency_keys(cfg):
        rt = ratio(rows, d)
        if rt is None or RATIO_NUM not in by or RATIO_DEN not in by:
            continue
        of_min = by[RATIO_NUM].min_ms(d) / by[RATIO_DEN].min_ms(d)
        goal = (f"paper {_PAPER_RATIO:.2f}" if d == "cuda" else
                f"our target <= {CPU_RATIO_TARGET}: {'met' if rt <= CPU_RATIO_TARGET else 'missed'}")
        lines.append(f"- {d} ({_runtime(cfg, d)}): {rt:.3f} paired median over rounds, "
                     f"{of_min:.3f} of the fastest rounds ({goal})")
    return lines


def write_results(rows: list[ArchRow], cfg: BenchConfig, out_dir: Path, command: str,
                  forms: list[ArchRow] | None = None, load: RunLoad | None = None,
                  ade: dict | None = None, ade_source: str = "") -> tuple[Path, Path]:
    """Write architecture.md and architecture.csv under `out_dir`; returns both paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    md, csv_path = out_dir / "architecture.md", out_dir / "architecture.csv"
    md.write_text(render_markdown(rows, cfg, command, forms, load, ade, ade_source))
    with csv_path.open("w", newline="") as f:
        w = csv.writer(f)
        lat_cols = [f"latency_{d}_{s}_ms" for d in _latency_keys(cfg) for s in ("median", "min")]
        w.writerow(["arch", "head_form", "layout", "params", "head_params", "params_total",
                    "flops", "head_flops", "macs", "mac_mb", "act_mb", "head_mac_mb", "ops",
                    "head_ops", "batch"] + lat_cols)
        for r in rows:
            lat = [f"{f(d):.3f}" if f(d) is not None else "" for d in _latency_keys(cfg)
                   for f in (r.median_ms, r.min_ms)]
            w.writerow([r.label, r.head_form, cfg.layout_name(cfg.devices[0]), r.params,
                        r.head_params, r.params_total, r.flops, r.head_flops, r.macs,
                        f"{r.mac_mb:.3f}", f"{r.act_mb:.3f}", f"{r.head_mac_mb:.3f}", r.ops,
                        r.head_ops, cfg.batch] + lat)
    return md, csv_path
