"""`python -m metrics.study`: the paper's study (Table II rows, Table I ADE) on simulated data.

Resumable: the dataset is generated only where shards are missing, a finished training run
(RUN/done.json) is never retrained, an interrupted one resumes from its last.pt, and the
evaluation is recomputed from the checkpoints at the end.

Rows (Table II, for bicyclists and pedestrians): UKF, constant velocity, Social-LSTM, RasterNet
(FMNet + spatial fusion) at 0.1 / 0.2 / 0.3 m, without rotation, without traffic lights, without
lane headings, with learned colours, the vehicle model without / with fine-tuning, and RasterNet
MTP (M = 3): the full RasterNet with a 3-mode MTP head (`predictor.train --modes 3`). Table I ADE:
every architecture trained on vehicles. Each row is compared with the full RasterNet row on the
same test samples (`metrics.study.paper`: paired delta-ADE, 95 % interval resampling actors and
training seeds, a verdict computed against the paper's finding): PREFIX_verdicts.md. The MTP row
gets its own section (`metrics.study.modal`): the multimodal table (minADE_M, minFDE_M, miss rate
at 2 m, most likely mode's ADE) beside the unimodal RasterNet, and MTP - RasterNet paired on the
same samples with 95 % intervals.

`--preset cpu` (default; about 6 h on 2 cores, docs/results/benchmarks.md "The cpu study's
budget"; it may run in several sittings, resuming): every row trained toward a validation plateau
(issue 23). 64 px rasters (each preset's field of view kept: 0.1 / 0.2 / 0.3 m become 30 / 60 /
90 m views at 0.47 / 0.94 / 1.41 m/px) with actor boxes drawn >= 2 px and traffic-light markers
>= 4 px across (`RasterConfig.min_box_px` / `min_tl_px`); every training sample (stride 5); 8,000
iterations (vehicles 1,000) of batch 32 at lr 1e-3, x0.3 at 1/3 and 2/3 of the run; validation 20
times a run on 4,096 samples (vehicles 1,024), so the plateau rule (`predictor.plateau`) has 5
points in the last quarter; training seeds 0-1 for every VRU RasterNet row; two one-thread
training children side by side (`StudyConfig.parallel`), every run reading its rasters from one
shared raster cache (OUT/raster_cache, `predictor.raster_cache`; each row's preset and the
train / val split has its own cache folder inside, shared by its seeds), each child's output in
OUT/runs/logs/NAME.log; and Social-LSTM for 30 epochs over a 10,000-window subset, lr x0.3 after
epochs 10 and 20, validated on 8,000 windows (best epoch kept). The page's "Training" section
(`metrics.study.convergence`) states every run's iterations, epochs and plateau verdict, beside
the validation curves of each actor type's rows overlaid (PREFIX_val_curves_TYPE.png). The work
folder defaults to ~/.cache/vru-harness/study-PRESET (outside the checkout), so a later run on
the same machine resumes it. `--preset paper` runs the paper's settings (300 px, 0.2 m, batch
64, Adam 1e-4 x0.9 / 20k, 100k iterations) on a GPU.

The training driver (data, one `predictor.train` child per run, Social-LSTM) is
`metrics.study.training`; the MTP section's tables are in `metrics.study.modal`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

from metrics.study.config import ABLATIONS, ARCHS, PRESETS, StudyConfig, StudyRun, seed_suffix, \
    study_runs
from metrics.study.modal import MTP_MODES, MTP_ROW
from predictor.baselines.ukf_rollout import decay_record
from metrics.study.training import ensure_data, model_fields, train_config, train_runs, \
    train_social_lstm

__all__ = ["PRESETS", "StudyConfig", "StudyRun", "study_runs", "train_config", "main"]


def _evaluate(cfg: StudyConfig, data: Path, predictors: dict, actor_types, split_from: Path):
    from metrics.evaluate import EvalConfig, evaluate

    ecfg = EvalConfig(data, "test", split_from, actor_types=tuple(actor_types),
                      stride=cfg.eval_stride, max_samples=cfg.eval_max_samples, seed=cfg.seed)
    return ecfg, evaluate(ecfg, predictors, progress=False)


def _table(rows: list[dict], order: list[str], types: list[str], group: str | None = None) -> str:
    """Markdown: one line per predictor label, ADE / DE@1s / DE@5s per actor type."""
    head = ["model"] + [f"{t} {m}" for t in types for m in ("ADE", "DE@1s", "DE@5s", "n")]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    by = {(r["predictor"], r["actor_type"]): r for r in rows}
    for label in order:
        cells = [label]
        for t in types:
            r = by.get((label, t))
            cells += ([f"{r['ade']:.3f} ±{(r['ade_hi'] - r['ade_lo']) / 2:.3f}", f"{r['de1']:.3f}",
                       f"{r['de5']:.3f}", str(r["n"])] if r else ["—"] * 4)
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def run_study(cfg: StudyConfig, out: Path, results: Path, argv: list[str], preset: str,
              prefix: str = "study", raster_cache: Path | None = None) -> str:
    """Train what is missing, evaluate everything, write PREFIX.md / .json / _table*.png and
    PREFIX_verdicts.md into `results`; returns the markdown."""
    from predictor.predictors import make_predictor
    from metrics.scoring.eval_report import json_rows
    from metrics.study import context_subsets
    from metrics.study import modal as study_modal
    from metrics.study.labels import relabel_markdown, ukf_row_note
    from metrics.study.paper import FULL_ROW, claim_rows, verdict_rows
    from metrics.study.verdict_pages import verdict_page, verdict_section
    from metrics.study.plots import bar_plot, learning_curve

    data, runs = out / "data", out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    log = out / "study.log"
    print(f"[study] data -> {data} (log: {log})", flush=True)
    ensure_data(cfg, data, log)
    plan = study_runs(cfg)
    train_runs(cfg, plan, data, runs, log, raster_cache)
    slstm = train_social_lstm(cfg, data, runs, log)
    import torch

    torch.set_num_threads(1)  # spinning OpenMP threads stall on a shared 2-core machine
    split_from = runs / "pedestrian_paper"
    # Table II: VRU rows
    labels = {"UKF": "ukf", "constant velocity": "cv", "Social-LSTM": f"social_lstm={slstm}"}
    preds = {k: make_predictor(v) for k, v in labels.items()}
    hw = ["highway-env vehicle model fine-tuned"] if cfg.highway_env else []
    table2, order2 = [], list(preds) + [a for a, _ in ABLATIONS] + [
        "vehicle model, no fine-tuning", "vehicle model fine-tuned", *hw, MTP_ROW]
    modal, modal_paired, mtp_run = [], [], f"mtp{MTP_MODES}"
    subset_rows, subset_verdicts, rules = [], [], context_subsets.SubsetRules()
    verdicts, claims, scale = [], [], (f"{cfg.iterations} it x batch {cfg.batch}, "
                           f"{cfg.raster_size or 'paper'} px, {len(cfg.model_seeds)} seed(s)")
    for atype in ("bicycle", "pedestrian"):
        typed, seeds_of_row = dict(preds), {}
        per_seed = [(label, f"{atype}_{preset_name}") for label, preset_name in ABLATIONS]
        per_seed += [("vehicle model fine-tuned", f"{atype}_finetuned")]
        per_seed += [(hw[0], f"{atype}_finetuned_highway")] if hw else []
        per_seed += [(MTP_ROW, f"{atype}_{mtp_run}")]
        for label, run in per_seed:  # every training seed of a RasterNet row is scored
            for s in cfg.model_seeds:
                name = label if s == cfg.model_seeds[0] else f"{label} [seed {s}]"
                typed[name] = make_predictor(f"fmnet={runs / (run + seed_suffix(cfg, s))}")
                seeds_of_row.setdefault(label, []).append(name)
        typed["vehicle model, no fine-tuning"] = make_predictor(
            f"fmnet={runs / 'vehicle_fmnet_spatial'}")
        seeds_of_row["vehicle model, no fine-tuning"] = ["vehicle model, no fine-tuning"]
        _, res = _evaluate(cfg, data, typed, [atype], split_from)
        table2 += res.summary_rows(seed=cfg.seed)
        mtp_labels = seeds_of_row.pop(MTP_ROW)  # its own section, not a paper verdict
        verdicts += verdict_rows(res, atype, seeds_of_row, seed=cfg.seed, scale=scale)
        claims += claim_rows(res, atype, seeds_of_row, seed=cfg.seed, scale=scale)
        modal += study_modal.table_rows(res, [*preds, *seeds_of_row[FULL_ROW], *mtp_labels],
                                        seed=cfg.seed)
        modal_paired += study_modal.paired_rows(res, atype, mtp_labels, seeds_of_row[FULL_ROW],
                                                seed=cfg.seed, scale=scale, full_row=FULL_ROW)
        in_subset = context_subsets.label_result(res, data, rules)
        for subset in context_subsets.SUBSETS:  # every row, and its verdict, on each subset
            sub = res.take(in_subset[subset])
            if sub.complete.any():  # a sample with its whole 6 s future
                subset_rows += [dict(r, subset=subset) for r in sub.summary_rows(seed=cfg.seed)]
                subset_verdicts += [dict(r, subset=subset) for r in verdict_rows(
                    sub, atype, seeds_of_row, seed=cfg.seed, scale=scale, metrics=("ade",))]
        seen = res.summary_rows(seed=cfg.seed, group="scenario")
        table2 += [dict(r, predictor=f"{r['predictor']} @ {r['scenario']}") for r in seen]
    # Table I: architectures on vehicles
    arch_preds = {label: make_predictor(f"fmnet={runs / f'vehicle_{arch}_{fusion}'}")
                  for label, arch, fusion in ARCHS}
    arch_preds["constant velocity"] = make_predictor("cv")
    _, res1 = _evaluate(cfg, data, arch_preds, ["vehicle"], split_from)
    table1 = res1.summary_rows(seed=cfg.seed)
    results.mkdir(parents=True, exist_ok=True)
    training, training_md = _training_record(cfg, plan, runs, slstm, results, prefix)
    types = ["bicycle", "pedestrian"]
    scen = sorted({r["scenario"] for r in table2 if "scenario" in r})
    md = [f"# Study: Table II (VRUs) and Table I ADE (vehicles), preset `{preset}`", "",
          f"Command: `python -m metrics.study {' '.join(argv)}`", "",
          "Scale: " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(cfg).items()), "",
          f"Test split: seeds {list(cfg.test_seeds)} of {list(cfg.scenarios)} plus the held-out "
          f"scenario(s) {list(cfg.heldout_scenarios)} (maps never seen in training). ADE in metres "
          "with the half-width of its 95 % bootstrap interval.", "",
          verdict_section(verdicts, claims), "", training_md, "",
          "## Table II: all test shards", "",
          f"RasterNet rows show training seed {cfg.model_seeds[0]}; the JSON holds every seed "
          "(labels `[seed N]`).", "", _table(table2, order2, types), ""]
    md += [study_modal.section(modal, modal_paired, [*preds, FULL_ROW, MTP_ROW]), ""]
    md += [context_subsets.section(subset_rows, subset_verdicts, order2, types, rules,
                                   _table), ""]
    for s in scen:
        md += [f"## Table II: scenario `{s}`" + (" (held out: unseen map)"
                                                 if s in cfg.heldout_scenarios else ""), "",
               _table(table2, [f"{o} @ {s}" for o in order2], types), ""]
    md += ["## Table I ADE: architectures trained on vehicles", "",
           _table(table1, [a for a, _, _ in ARCHS] + ["constant velocity"], ["vehicle"]), "",
           "Training wall times: " + ", ".join(
               f"{p.parent.name} {json.loads(p.read_text())['wall_s']:.0f} s"
               for p in sorted(runs.glob("*/done.json"))), ""]
    text = relabel_markdown("\n".join(md), cfg.raster_size)
    (results / f"{prefix}.md").write_text(text)
    ukf_rollout = {"decay_tau_s": decay_record()}  # the UKF row's rollout, in the JSON and its note
    (results / f"{prefix}_verdicts.md").write_text(verdict_page(
        f"Computed verdicts, preset `{preset}`", f"python -m metrics.study {' '.join(argv)}",
        verdicts, claims, context_subsets.verdict_section(subset_verdicts),
        note=ukf_row_note({"ukf_rollout": ukf_rollout}),
        raster_size=cfg.raster_size))
    models = model_fields(cfg, plan, data, runs)  # what each run trained as: head form, ...
    (results / f"{prefix}.json").write_text(json.dumps({"argv": argv, "preset": preset,
                                                       "config": dataclasses.asdict(cfg),
                                                       "models": models,
                                                       "training": training,
                                                       "ukf_rollout": ukf_rollout,
                                                       "verdicts": verdicts, "claims": claims,
                                                       "table2": table2,
                                                       "multimodal": json_rows(modal),
                                                       "multimodal_paired": modal_paired,
                                                       "subset_rules": dataclasses.asdict(rules),
                                                       "subsets": subset_rows,
                                                       "subset_verdicts": subset_verdicts,
                                                       "table1": table1}, indent=2) + "\n")
    bar_plot(table2, order2, types, results / f"{prefix}_table2.png", "Table II on simulated data")
    bar_plot(table1, [a for a, _, _ in ARCHS] + ["constant velocity"], ["vehicle"],
             results / f"{prefix}_table1_ade.png", "Table I ADE (vehicles)")
    learning_curve(slstm / "metrics.jsonl", results / f"{prefix}_social_lstm_curve.png")
    return text


def _training_record(cfg: StudyConfig, plan: list, runs: Path, slstm: Path, results: Path,
                     prefix: str) -> tuple[list[dict], str]:
    """Every run's iterations, epochs and plateau verdict, and the curve plots (`convergence`)."""
    from metrics.study import convergence

    rows = convergence.training_rows(plan, runs, slstm)
    plots = convergence.curve_plots(rows, plan, runs, results, prefix, slstm, cfg.model_seeds[0])
    return rows, convergence.section(rows, plots)


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m metrics.study", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="cpu")
    p.add_argument("--out", type=Path, default=None,
                   help="work folder: data/, runs/, raster_cache/, study.log; default "
                        "$XDG_CACHE_HOME (or ~/.cache)/vru-harness/study-PRESET, outside the "
                        "checkout, so a later run on the same machine resumes it")
    p.add_argument("--raster-cache", type=Path, default=None,
                   help="raster cache root shared by every run (default OUT/raster_cache)")
    p.add_argument("--no-raster-cache", action="store_true",
                   help="rasterize on the fly in every run (slower; same results)")
    p.add_argument("--results", type=Path, default=Path("docs/results"),
                   help="where the tables and plots go")
    p.add_argument("--iterations", type=int, default=None,
                   help="override the preset's (VRU and vehicle rows alike; validation every "
                        "iterations // 20)")
    from sim.common.seeds import SeedsAction

    p.add_argument("--model-seeds", action=SeedsAction, nargs="+", default=None,
                   help="training seeds of every VRU RasterNet row (override the preset's)")
    p.add_argument("--prefix", default="study",
                   help="output file names in --results: PREFIX.md, PREFIX_verdicts.md, ...")
    p.add_argument("--from-json", type=Path, default=None, metavar="STUDY_JSON",
                   help="no training or evaluation: rewrite PREFIX_verdicts.md and the verdict "
                        "sections and labels of PREFIX.md in --results from this study JSON")
    args = p.parse_args(argv)
    if args.from_json is not None:
        from metrics.study.rewrite import from_json

        try:
            page = from_json(args.from_json, args.results, args.prefix,
                             "python -m metrics.study " + " ".join(argv))
        except (ValueError, OSError) as e:
            print(f"metrics.study: {e}", file=sys.stderr)
            return 1
        print(f"wrote {page}")
        return 0
    cfg = PRESETS[args.preset]
    if args.out is None:
        import os

        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
        args.out = base / "vru-harness" / f"study-{args.preset}"
    cache = None if args.no_raster_cache else (args.raster_cache or args.out / "raster_cache")
    from sim.common.outputs import OutputError, check_out_dir

    try:
        check_out_dir(args.out)  # both places checked before hours of work
        check_out_dir(args.results, "--results")
    except OutputError as e:
        print(f"metrics.study: {e}", file=sys.stderr)
        return 2
    try:
        if args.iterations is not None:  # validation keeps its 20 points a run
            cfg = dataclasses.replace(cfg, iterations=args.iterations,
                                      vehicle_iterations=args.iterations,
                                      val_every=max(1, args.iterations // 20),
                                      vehicle_val_every=max(1, args.iterations // 20))
        if args.model_seeds is not None:
            cfg = dataclasses.replace(cfg, model_seeds=tuple(args.model_seeds))
        if not args.prefix or not args.prefix.replace("_", "").replace("-", "").isalnum():
            raise ValueError(f"--prefix {args.prefix!r}: letters, digits, _ and - only")
        text = run_study(cfg, args.out, args.results, argv, args.preset, args.prefix, cache)
    except (RuntimeError, ValueError, OSError) as e:
        print(f"metrics.study: {e}", file=sys.stderr)
        return 1
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
