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

`--preset cpu` (default; estimated 2-3 h on 2 cores, docs/results/benchmarks.md "The cpu
study's budget"): 64 px rasters (each preset's field of view kept: 0.1 / 0.2 / 0.3 m become 30 / 60 /
90 m views at 0.47 / 0.94 / 1.41 m/px) with actor boxes drawn >= 2 px and traffic-light
markers >= 4 px across (`RasterConfig.min_box_px` / `min_tl_px`), 1000 iterations (vehicles 250)
of batch 32 at lr 1e-3, strided samples, training seeds 0-2 for every VRU RasterNet row, every
run reading its rasters from one shared raster cache (OUT/raster_cache, `predictor.raster_cache`;
each row's preset and the train / val split has its own cache folder inside, shared by its
seeds), and Social-LSTM on every training window for at most 3 epochs (best validation epoch
kept; early stopping with patience 3 cannot act within 3, so the cap ends it). The work folder defaults to ~/.cache/vru-harness/study-PRESET (outside the checkout), so
a later run on the same machine resumes it. `--preset paper` runs the
paper's settings (300 px, 0.2 m, batch 64, Adam 1e-4 x0.9 / 20k, 100k iterations) on a GPU.

Length: a little over 400 lines, because the run plan, the training driver and `run_study`'s one
evaluation pass per actor type (which feeds every table, verdict and the MTP section) read best
together; the MTP section's tables are in `metrics.study.modal`.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import subprocess
import sys
import time
from pathlib import Path

from metrics.study.modal import MTP_MODES, MTP_ROW
from sim.common.outputs import write_text_atomic

__all__ = ["PRESETS", "StudyConfig", "StudyRun", "study_runs", "train_config", "main"]


@dataclasses.dataclass(frozen=True)
class StudyConfig:
    """Scale of the study. Seeds split the shards: train / val / test; `heldout_scenarios` get
    only the test seed, so their maps are never seen in training: `campus` (a generated random
    street net) and `bad_hersfeld` (a real town centre imported from OpenStreetMap, not made by
    netgenerate; scenarios/nets/README.md)."""

    scenarios: tuple[str, ...] = ("urban_grid", "midblock", "spider")
    heldout_scenarios: tuple[str, ...] = ("campus", "bad_hersfeld")
    train_seeds: tuple[int, ...] = (0, 1)
    val_seeds: tuple[int, ...] = (2,)
    test_seeds: tuple[int, ...] = (3,)
    duration_s: float = 300.0
    raster_size: int | None = 64
    raster_min_box_px: float = 0.0  # actor boxes drawn at least this many px (RasterConfig)
    raster_min_tl_px: float = 0.0  # traffic-light markers drawn at least this many px across
    iterations: int = 200
    vehicle_iterations: int = 250
    batch: int = 32
    lr: float = 1e-3
    lr_decay_every: int = 20_000
    stride: int = 5
    max_samples: int | None = 20_000
    val_every: int = 125
    val_max_samples: int = 256
    eval_stride: int = 30  # every 3 s: all VRUs of a frame share one predictor call
    eval_max_samples: int | None = None
    social_lstm_epochs: int = 30  # at most: stops after `social_lstm_patience` epochs without
    social_lstm_patience: int = 3  # a better validation ADE, and keeps the best epoch
    social_lstm_windows: int | None = None  # None: every training window
    workers: int = 1
    seed: int = 0
    model_seeds: tuple[int, ...] = (0,)  # training seeds of every VRU RasterNet row
    highway_env: str | None = "intersection-v1"  # second vehicle source for pre-training

    def __post_init__(self):
        overlap = set(self.train_seeds) & (set(self.val_seeds) | set(self.test_seeds))
        if overlap or set(self.val_seeds) & set(self.test_seeds):
            raise ValueError(f"study seeds overlap between splits: {sorted(overlap)}")
        if self.iterations < 1 or self.batch < 1:
            raise ValueError("iterations and batch must be >= 1")
        if not self.model_seeds or len(set(self.model_seeds)) != len(self.model_seeds):
            raise ValueError(f"model_seeds must be distinct and non-empty: {self.model_seeds}")
        from sim.common.seeds import MAX_SEED

        for name in ("train_seeds", "val_seeds", "test_seeds", "model_seeds"):
            bad = [s for s in getattr(self, name) if not 0 <= s <= MAX_SEED]
            if bad:
                raise ValueError(f"{name}: seeds must be in 0..{MAX_SEED}, got {bad[0]}")


PRESETS = {
    # Social-LSTM: every training window (215k), capped at 3 epochs (~12 min each on one core)
    "cpu": StudyConfig(model_seeds=(0, 1, 2), iterations=1000, raster_min_box_px=2.0,
                       raster_min_tl_px=4.0, social_lstm_epochs=3),
    "tiny": StudyConfig(scenarios=("urban_grid",), heldout_scenarios=("midblock",), duration_s=60,
                        highway_env=None,
                        raster_size=64, iterations=20, vehicle_iterations=20, batch=8,
                        val_every=10, val_max_samples=64, eval_max_samples=100,
                        social_lstm_epochs=8, social_lstm_windows=2000, social_lstm_patience=2,
                        max_samples=2000, workers=0),
    "paper": StudyConfig(duration_s=600.0, raster_size=None, iterations=100_000,
                         vehicle_iterations=100_000, batch=64, lr=1e-4, stride=1, max_samples=None,
                         val_every=2000, val_max_samples=4096, eval_stride=1,
                         eval_max_samples=None, social_lstm_epochs=30,
                         social_lstm_windows=1_000_000, workers=8),
}


@dataclasses.dataclass(frozen=True)
class StudyRun:
    """One training run of the study."""

    name: str
    actor_type: str
    raster: str = "paper"
    arch: str = "fmnet"
    fusion: str = "spatial"
    init: str | None = None  # name of the run whose best.pt starts this one
    source: str = "sumo"  # training data: "sumo" (SUMO shards) or "highway" (highway-env shards)
    seed: int = 0  # training seed
    modes: int = 1  # trajectory modes: 1 the paper's head, > 1 an MTP head (TrainConfig.modes)


ABLATIONS = (("RasterNet 0.2 m (paper)", "paper"), ("RasterNet 0.1 m", "res_0_1"),
             ("RasterNet 0.3 m", "res_0_3"), ("no rotation", "no_rotation"),
             ("no traffic lights", "no_traffic_lights"), ("no lane heading", "no_lane_heading"),
             ("learned colours", "learned_colors"))
ARCHS = (("AlexNet", "alexnet", "concat"), ("ResNet18", "resnet18", "concat"),
         ("MobileNetV2-0.5", "mobilenet_v2_0.5", "concat"), ("MnasNet-0.5", "mnasnet_0.5", "concat"),
         ("FMNet concat", "fmnet", "concat"), ("FMNet spatial", "fmnet", "spatial"))


def study_runs(cfg: StudyConfig) -> list[StudyRun]:
    """Every training run, vehicle runs first (the fine-tuning rows depend on them)."""
    runs = [StudyRun(f"vehicle_{arch}_{fusion}", "vehicle", arch=arch, fusion=fusion)
            for _, arch, fusion in ARCHS]
    if cfg.highway_env:
        runs.append(StudyRun("vehicle_highway_fmnet_spatial", "vehicle", source="highway"))
    for s in cfg.model_seeds:
        tag = seed_suffix(cfg, s)
        for atype in ("bicycle", "pedestrian"):
            runs += [StudyRun(f"{atype}_{preset}{tag}", atype, raster=preset, seed=s)
                     for _, preset in ABLATIONS]
            runs.append(StudyRun(f"{atype}_mtp{MTP_MODES}{tag}", atype, modes=MTP_MODES, seed=s))
            runs.append(StudyRun(f"{atype}_finetuned{tag}", atype, init="vehicle_fmnet_spatial",
                                 seed=s))
            if cfg.highway_env:
                runs.append(StudyRun(f"{atype}_finetuned_highway{tag}", atype,
                                     init="vehicle_highway_fmnet_spatial", seed=s))
    return runs


def seed_suffix(cfg: StudyConfig, seed: int) -> str:
    """Run-name suffix of a training seed: "" for the first of `model_seeds`, else "_seedN"."""
    return "" if seed == cfg.model_seeds[0] else f"_seed{seed}"


def _run(cmd: list[str], log: Path) -> None:
    """Run a child command, its output appended to `log`; raise RuntimeError on failure."""
    import os

    # One OpenMP thread per child: the DataLoader worker takes the other core, and torch threads
    # spinning against busy cores slow training by up to 10x on a shared 2-core machine.
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    with open(log, "a") as f:
        f.write(f"\n$ {' '.join(cmd)}\n")
        f.flush()
        r = subprocess.run(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
    if r.returncode:
        tail = log.read_text().splitlines()[-5:]
        raise RuntimeError(f"{cmd[2]} failed (exit {r.returncode}); see {log}: " + " | ".join(tail))


def ensure_data(cfg: StudyConfig, data: Path, log: Path) -> None:
    py = sys.executable
    for scen in cfg.scenarios:
        seeds = [*cfg.train_seeds, *cfg.val_seeds, *cfg.test_seeds]
        _run([py, "-m", "sim.generate", "--scenario", scen, "--seeds", *map(str, seeds),
              "--duration", str(cfg.duration_s), "--out", str(data), "--workers", "2",
              "--no-progress"], log)
    for scen in cfg.heldout_scenarios:
        _run([py, "-m", "sim.generate", "--scenario", scen, "--seeds",
              *map(str, cfg.test_seeds), "--duration", str(cfg.duration_s), "--out", str(data),
              "--no-progress"], log)
    if cfg.highway_env:
        _run([py, "-m", "sim.generate", "--backend", "highway-env", "--scenario", cfg.highway_env,
              "--seeds", *map(str, [*cfg.train_seeds, *cfg.val_seeds]), "--duration",
              str(cfg.duration_s), "--out", str(data.parent / "data_highway"), "--workers", "2",
              "--no-progress"], log)


def train_config(cfg: StudyConfig, spec: StudyRun, data: Path, runs: Path,
                 raster_cache: Path | None = None):
    """The `predictor.train.TrainConfig` of one study run (the study's scale, the run's model);
    `raster_cache`: the raster cache root every run shares (None: rasterize on the fly)."""
    from predictor.train import TrainConfig

    return TrainConfig(
        data_dir=str(data.parent / "data_highway" if spec.source == "highway" else data),
        out_dir=str(runs / spec.name), actor_type=spec.actor_type, arch=spec.arch,
        fusion=spec.fusion, raster=spec.raster, raster_size=cfg.raster_size or None,
        init=str(runs / spec.init / "best.pt") if spec.init else None,
        iterations=cfg.vehicle_iterations if spec.actor_type == "vehicle" else cfg.iterations,
        batch=cfg.batch, lr=cfg.lr, lr_decay_every=cfg.lr_decay_every, val_seeds=cfg.val_seeds,
        test_seeds=cfg.test_seeds, test_scenarios=cfg.heldout_scenarios, stride=cfg.stride,
        val_every=cfg.val_every, val_max_samples=cfg.val_max_samples, workers=cfg.workers,
        seed=spec.seed, max_samples=cfg.max_samples or None, modes=spec.modes,
        raster_min_box_px=cfg.raster_min_box_px, raster_min_tl_px=cfg.raster_min_tl_px,
        raster_cache=str(raster_cache) if raster_cache else None)


def _started(run: Path) -> bool:
    """A run folder that an interrupted training left (a log, but no finished model)."""
    return any((run / f).exists() for f in ("metrics.jsonl", "run.json", "config.json"))


# TrainConfig fields that do not change what a finished run learned
_NOT_IN_RESULT = frozenset({"raster_cache", "workers", "log_every"})


def _check_done(done_json: Path, config: dict) -> None:
    """A finished run is reused only when it was trained with `config` (ignoring
    _NOT_IN_RESULT); otherwise ValueError naming the first field that differs: a study rerun
    with another preset, --iterations or code default must not mix old runs into its tables."""
    try:
        old = json.loads(done_json.read_text())["config"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{done_json} is not readable ({type(e).__name__}: {e}); remove the run "
                         f"folder to retrain it") from None
    for k in sorted((set(old) | set(config)) - _NOT_IN_RESULT):
        if old.get(k) != config.get(k):
            raise ValueError(f"{done_json.parent} was trained with {k}={old.get(k)!r}, this study "
                             f"wants {config.get(k)!r}; use another --out (or remove the folder)")


def train_run(cfg: StudyConfig, spec: StudyRun, data: Path, runs: Path, log: Path,
              raster_cache: Path | None = None) -> Path:
    """Train one run unless done; resume an interrupted one. Returns the run folder.

    The run's TrainConfig goes whole to a `predictor.train --config` child process (its JSON
    beside the run, train_config.json): a fresh process per run, one OpenMP thread (`_run`), its
    output in the study log."""
    tcfg = train_config(cfg, spec, data, runs, raster_cache)
    out = Path(tcfg.out_dir)
    if (out / "done.json").is_file():
        _check_done(out / "done.json", tcfg.as_json())
        return out
    out.mkdir(parents=True, exist_ok=True)
    config_json = out / "train_config.json"
    config_json.write_text(json.dumps(tcfg.as_json(), indent=2) + "\n")
    cmd = [sys.executable, "-m", "predictor.train", "--config", str(config_json), "--no-progress"]
    if (out / "last.pt").is_file():
        cmd.append("--resume")
    elif _started(out):  # killed before its first checkpoint: the study owns it, start afresh
        cmd.append("--overwrite")
    start = time.perf_counter()
    _run(cmd, log)
    write_text_atomic(out / "done.json", json.dumps({"wall_s": time.perf_counter() - start,
                                                     "command": cmd[1:], "config": tcfg.as_json()},
                                                    indent=2) + "\n")
    return out


def train_social_lstm(cfg: StudyConfig, data: Path, runs: Path, log: Path) -> Path:
    out = runs / "social_lstm"
    cmd = [sys.executable, "-m", "predictor.baselines.social_lstm", "--data", str(data),
          "--train-seeds", *map(str, cfg.train_seeds), "--val-seeds", *map(str, cfg.val_seeds),
          "--keep-best", "--patience", str(cfg.social_lstm_patience), "--bucket",
          "--lr-schedule", "plateau",
          *(["--test-scenarios", *cfg.heldout_scenarios] if cfg.heldout_scenarios else []),
          "--out", str(out), "--epochs", str(cfg.social_lstm_epochs), "--stride", str(cfg.stride),
          "--max-windows", str(cfg.social_lstm_windows or 10 ** 9),
          "--seed", str(cfg.seed)]
    made_by = out / "study_command.json"  # what trained model.pt, to refuse it under other settings
    if (out / "model.pt").is_file():
        old = json.loads(made_by.read_text()) if made_by.is_file() else None
        if old != cmd[1:]:
            raise ValueError(f"{out} holds a Social-LSTM trained by {old or 'an unrecorded command'}"
                             f", not by {cmd[1:]}; use another --out (or remove the folder)")
        return out
    _run(cmd + (["--overwrite"] if _started(out) else []), log)
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(made_by, json.dumps(cmd[1:]) + "\n")
    return out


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
    from predictor.registry import make_predictor
    from metrics.evaluate import _json_rows, summarize_errors
    from metrics.study import context_subsets
    from metrics.study import modal as study_modal
    from metrics.study.paper import FULL_ROW, VERDICT_NOTE, verdict_rows, verdict_table
    from metrics.study.plots import bar_plot, learning_curve

    data, runs = out / "data", out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    log = out / "study.log"
    print(f"[study] data -> {data} (log: {log})", flush=True)
    ensure_data(cfg, data, log)
    specs = study_runs(cfg)
    from tqdm import tqdm

    for spec in tqdm(specs, desc="study runs", unit="run"):
        train_run(cfg, spec, data, runs, log, raster_cache)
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
    verdicts, scale = [], (f"{cfg.iterations} it x batch {cfg.batch}, "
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
        table2 += summarize_errors(res, seed=cfg.seed)
        mtp_labels = seeds_of_row.pop(MTP_ROW)  # its own section, not a paper verdict
        verdicts += verdict_rows(res, atype, seeds_of_row, seed=cfg.seed, scale=scale)
        modal += study_modal.table_rows(res, [*preds, *seeds_of_row[FULL_ROW], *mtp_labels],
                                        seed=cfg.seed)
        modal_paired += study_modal.paired_rows(res, atype, mtp_labels, seeds_of_row[FULL_ROW],
                                                seed=cfg.seed, scale=scale, full_row=FULL_ROW)
        in_subset = context_subsets.label_result(res, data, rules)
        for subset in context_subsets.SUBSETS:  # every row, and its verdict, on each subset
            sub = context_subsets.take_rows(res, in_subset[subset])
            if sub["valid"].all(axis=1).any():  # a sample with its whole 6 s future
                subset_rows += [dict(r, subset=subset) for r in summarize_errors(sub, seed=cfg.seed)]
                subset_verdicts += [dict(r, subset=subset) for r in verdict_rows(
                    sub, atype, seeds_of_row, seed=cfg.seed, scale=scale)]
        seen = summarize_errors(res, seed=cfg.seed, group="scenario")
        table2 += [dict(r, predictor=f"{r['predictor']} @ {r['scenario']}") for r in seen]
    # Table I: architectures on vehicles
    arch_preds = {label: make_predictor(f"fmnet={runs / f'vehicle_{arch}_{fusion}'}")
                  for label, arch, fusion in ARCHS}
    arch_preds["constant velocity"] = make_predictor("cv")
    _, res1 = _evaluate(cfg, data, arch_preds, ["vehicle"], split_from)
    table1 = summarize_errors(res1, seed=cfg.seed)
    results.mkdir(parents=True, exist_ok=True)
    types = ["bicycle", "pedestrian"]
    scen = sorted({r["scenario"] for r in table2 if "scenario" in r})
    md = [f"# Study: Table II (VRUs) and Table I ADE (vehicles), preset `{preset}`", "",
          f"Command: `python -m metrics.study {' '.join(argv)}`", "",
          "Scale: " + ", ".join(f"{k}={v}" for k, v in dataclasses.asdict(cfg).items()), "",
          f"Test split: seeds {list(cfg.test_seeds)} of {list(cfg.scenarios)} plus the held-out "
          f"scenario(s) {list(cfg.heldout_scenarios)} (maps never seen in training). ADE in metres "
          "with the half-width of its 95 % bootstrap interval.", "",
          "## Verdicts: each row against the full RasterNet row, paired on the same test samples",
          "", VERDICT_NOTE, "", verdict_table(verdicts), "",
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
    text = "\n".join(md)
    (results / f"{prefix}.md").write_text(text)
    (results / f"{prefix}_verdicts.md").write_text(
        f"# Computed verdicts, preset `{preset}`\n\nCommand: `python -m metrics.study "
        f"{' '.join(argv)}`\n\n{VERDICT_NOTE}\n\n{verdict_table(verdicts)}\n"
        f"{context_subsets.verdict_section(subset_verdicts)}\n")
    (results / f"{prefix}.json").write_text(json.dumps({"argv": argv, "preset": preset,
                                                       "config": dataclasses.asdict(cfg),
                                                       "verdicts": verdicts, "table2": table2,
                                                       "multimodal": _json_rows(modal),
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
    p.add_argument("--iterations", type=int, default=None, help="override the preset's")
    from sim.common.seeds import SeedsAction

    p.add_argument("--model-seeds", action=SeedsAction, nargs="+", default=None,
                   help="training seeds of every VRU RasterNet row (override the preset's)")
    p.add_argument("--prefix", default="study",
                   help="output file names in --results: PREFIX.md, PREFIX_verdicts.md, ...")
    args = p.parse_args(argv)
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
        if args.iterations is not None:
            cfg = dataclasses.replace(cfg, iterations=args.iterations,
                                      vehicle_iterations=args.iterations)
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
