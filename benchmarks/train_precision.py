"""Validation ADE after a fixed budget, bf16 autocast / channels-last against fp32 NCHW, paired by
training seed; and the training loop's own samples/s of the same runs.

    PYTHONPATH=$PWD .venv/bin/python benchmarks/train_precision.py --data DIR --out RUNS \
        [--seeds 0 1 2] [--iterations 1000] [--variants fp32 bf16-cl fp32-cl] [--val-seeds 2]

DIR holds shards made by `python -m sim.generate` (e.g. urban_grid seeds 0 1 2): the shards of
`--val-seeds` are validation, every other one is training. Variants: fp32 (NCHW, today's path,
the reference, always run), fp32-cl (channels-last: the same arithmetic in another order, a
control for how far a run drifts from float rounding alone), bf16 (autocast to bfloat16, NCHW),
bf16-cl (bf16 + channels-last).

Every run is `python -m predictor.train --config ... --device cpu` (one OpenMP thread, no loader
worker) of the `cpu` study's pedestrian FMNet-spatial row (`metrics.study.training.train_config`
of `PRESETS["cpu"]`: PAPER raster at 64 px with 2 px boxes and 4 px lights, batch 32, lr 1e-3,
stride 5, at most a 20,000-sample train subset, the raster cache) on the shards under DIR, with
`--val-seeds` held out, validation on `--val-max-samples` of them every iterations / 4, and
only the precision / memory layout changed. For one seed the runs of every variant start from
the same weights, see the same batches in the same order and are validated on the same samples
(the subsets are drawn from the seed), and they train side by side in the same minutes, so their
samples/s (the loop's metrics.jsonl, validation excluded) are paired under one load too.

A finished run (its last metrics row at `--iterations` with a val ADE, trained with the same
config) is reused. Prints per seed the final val ADE (m) of each variant and its difference from
fp32 NCHW, the median samples/s and its ratio, then one computed verdict per variant: the mean
paired difference with a 95 % t-interval over the seeds, the per-seed signs, the fp32 seed-to-
seed spread for scale, and "not worse" when the interval's upper end is below `--margin` (a
share of fp32's mean ADE), "worse" when its lower end is above 0, else "inconclusive"; and a
"keep" line: a variant is kept when it is "not worse" and its training loop was faster than
fp32 NCHW's for every seed. Every printed line names its scale (seeds, iterations, batch,
samples).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

VARIANTS = {"fp32": ("fp32", False), "fp32-cl": ("fp32", True), "bf16": ("bf16", False),
            "bf16-cl": ("bf16", True)}
REFERENCE = "fp32"
MAX_SEED = 2**31 - 1


def _name(variant: str) -> str:
    precision, cl = VARIANTS[variant]
    return f"{precision} {'channels-last' if cl else 'NCHW'}"


def run_config(a: argparse.Namespace, variant: str, seed: int):
    """The TrainConfig of one run: the cpu study's pedestrian row, this variant and seed."""
    from metrics.study.run import PRESETS, StudyRun
    from metrics.study.training import train_config

    study = dataclasses.replace(PRESETS["cpu"], train_seeds=(), val_seeds=tuple(a.val_seeds),
                                test_seeds=(), heldout_scenarios=())
    cfg = train_config(study, StudyRun("pedestrian_paper", "pedestrian", seed=seed), a.data,
                       a.out, a.out / "raster_cache")
    precision, cl = VARIANTS[variant]
    return dataclasses.replace(cfg, out_dir=str(a.out / f"{variant}_seed{seed}"),
                               iterations=a.iterations, val_every=max(a.iterations // 4, 1),
                               val_max_samples=a.val_max_samples, workers=0,
                               precision=precision, channels_last=cl)


def _rows(run: Path) -> list[dict]:
    path = run / "metrics.jsonl"
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _finished(cfg) -> bool:
    """The run folder holds this config's run to its last iteration, validated."""
    run = Path(cfg.out_dir)
    try:
        old = json.loads((run / "run.json").read_text())["config"]
    except (OSError, ValueError, KeyError):
        return False
    rows = _rows(run)
    return (old == cfg.as_json() and bool(rows) and rows[-1].get("iteration") == cfg.iterations
            and rows[-1].get("val_ade") is not None)


def _build_cache(cfg) -> tuple[int, int]:
    """Render the config's train / val rasters, before runs side by side read them; returns
    (train samples, val samples). Raises TrainError (bad data, no val shard)."""
    from predictor.train import _datasets, make_splits, raster_config_for

    train_ds, val_ds = _datasets(cfg, make_splits(cfg), raster_config_for(cfg), progress=False)
    if val_ds is None:
        from predictor.train_config import TrainError

        raise TrainError(f"--val-seeds: no validation shard under {cfg.data_dir}")
    return len(train_ds), len(val_ds)


def train_side_by_side(cfgs: list, log: Path) -> None:
    """One `predictor.train` process per unfinished config, all at once, one thread each; their
    output is appended to `log`. Raises RuntimeError naming the first run that failed."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = []
    with open(log, "a") as out:
        for cfg in cfgs:
            if _finished(cfg):
                continue
            run = Path(cfg.out_dir)
            run.mkdir(parents=True, exist_ok=True)
            (run / "train_config.json").write_text(json.dumps(cfg.as_json(), indent=2) + "\n")
            cmd = [sys.executable, "-m", "predictor.train", "--config",
                   str(run / "train_config.json"), "--device", "cpu", "--no-progress",
                   "--overwrite"]
            procs.append((cmd, subprocess.Popen(cmd, stdout=out, stderr=subprocess.STDOUT,
                                                env=env)))
        failed = [(cmd, p.returncode) for cmd, p in procs if p.wait()]
    if failed:
        cmd, rc = failed[0]
        raise RuntimeError(f"{' '.join(cmd)} failed (exit {rc}); see {log}")


def _result(cfg) -> dict:
    rows = _rows(Path(cfg.out_dir))
    rates = [r["samples_per_s"] for r in rows if "samples_per_s" in r]
    return {"val_ade": rows[-1]["val_ade"], "samples_per_s": statistics.median(rates),
            "val_samples": rows[-1]["val_samples"], "elapsed_s": rows[-1]["elapsed_s"]}


def verdict(variant: str, diffs: list[float], ref_ades: list[float], margin: float
            ) -> tuple[str, str]:
    """(word, sentence): the verdict ('not worse' / 'worse' / 'inconclusive', by the rule of the
    module docstring) and one sentence with the mean paired ADE difference (variant - fp32 NCHW,
    m), its 95 % t-interval over the seeds, the signs and the fp32 seed-to-seed spread."""
    from scipy.stats import t

    n, mean = len(diffs), statistics.fmean(diffs)
    half = t.ppf(0.975, n - 1) * statistics.stdev(diffs) / math.sqrt(n) if n > 1 else math.inf
    lo, hi = mean - half, mean + half
    bound = margin * statistics.fmean(ref_ades)
    if hi < bound:
        word, why = "not worse", f"upper end below the {margin:.0%} margin, {bound:.4f} m"
    elif lo > 0:
        word, why = "worse", "the interval lies above 0 and reaches past the margin"
    else:
        word, why = "inconclusive", (f"the interval holds 0 and reaches past the {margin:.0%} "
                                     f"margin, {bound:.4f} m")
    spread = statistics.stdev(ref_ades) if n > 1 else math.nan
    signs = " ".join("+" if d > 0 else "-" if d < 0 else "0" for d in diffs)
    return word, (f"{_name(variant)} - fp32 NCHW, final val ADE: mean {mean:+.4f} m "
                  f"({mean / statistics.fmean(ref_ades):+.1%}), 95 % t-interval "
                  f"[{lo:+.4f}, {hi:+.4f}] m over {n} seeds, per-seed signs {signs}; fp32 NCHW's "
                  f"seed-to-seed SD {spread:.4f} m (mean {statistics.fmean(ref_ades):.4f} m): "
                  f"**{word}** ({why}).")


def report(a: argparse.Namespace, results: dict, scale: str) -> list[str]:
    """Markdown table (one row per seed), one verdict line and one keep line per non-reference
    variant; `scale` (seeds x iterations x batch, samples) is repeated in every verdict line."""
    others = [v for v in a.variants if v != REFERENCE]
    head = ["seed", "fp32 NCHW val ADE (m)", "samples/s"]
    for v in others:
        head += [f"{_name(v)} val ADE (m)", "diff (m)", "samples/s (ratio)"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for s in a.seeds:
        ref = results[(REFERENCE, s)]
        cells = [str(s), f"{ref['val_ade']:.4f}", f"{ref['samples_per_s']:.0f}"]
        for v in others:
            r = results[(v, s)]
            cells += [f"{r['val_ade']:.4f}", f"{r['val_ade'] - ref['val_ade']:+.4f}",
                      f"{r['samples_per_s']:.0f} "
                      f"({r['samples_per_s'] / ref['samples_per_s']:.2f}x)"]
        lines.append("| " + " | ".join(cells) + " |")
    ref_ades = [results[(REFERENCE, s)]["val_ade"] for s in a.seeds]
    lines.append("")
    for v in others:
        diffs = [results[(v, s)]["val_ade"] - results[(REFERENCE, s)]["val_ade"] for s in a.seeds]
        ratios = [results[(v, s)]["samples_per_s"] / results[(REFERENCE, s)]["samples_per_s"]
                  for s in a.seeds]
        word, sentence = verdict(v, diffs, ref_ades, a.margin)
        faster = all(r > 1 for r in ratios)
        keep = "yes" if word == "not worse" and faster else "no"
        lines.append(f"- verdict ({scale}): {sentence} Training-loop samples/s "
                     f"{statistics.median(ratios):.2f}x fp32 NCHW's (median of the seeds' "
                     f"ratios, {min(ratios):.2f}-{max(ratios):.2f}).")
        lines.append(f"- keep {_name(v)}: **{keep}** (accuracy {word}; training loop "
                     f"{'faster' if faster else 'not faster'} than fp32 NCHW for "
                     f"{'every' if faster else 'not every'} seed).")
    return lines


def _int_at_least(low: int):
    """argparse type: an integer >= `low`."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: not an integer") from None
        if not low <= value <= MAX_SEED:
            raise argparse.ArgumentTypeError(f"{text}: must be in {low}..{MAX_SEED}")
        return value
    return parse


def _share(text: str) -> float:
    """argparse type: a share in (0, 1)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: not a number") from None
    if not 0 < value < 1:
        raise argparse.ArgumentTypeError(f"{text}: a share in (0, 1), e.g. 0.02 for 2 %")
    return value


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="benchmarks/train_precision.py", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    seed = _int_at_least(0)
    p.add_argument("--data", type=Path, required=True, help="folder of shards (sim.generate --out)")
    p.add_argument("--out", type=Path, required=True,
                   help="folder of the runs, one subfolder VARIANT_seedS each, the shared raster "
                        "cache and train.log; finished runs of the same config are reused")
    p.add_argument("--seeds", type=seed, nargs="+", default=[0, 1, 2],
                   help="training seeds (weights, subsets, batch order), at least 2, distinct")
    p.add_argument("--val-seeds", type=seed, nargs="+", default=[2],
                   help="shard seeds held out for validation")
    p.add_argument("--iterations", type=_int_at_least(4), default=1000,
                   help="the fixed budget in batches of 32 (validated every iterations / 4)")
    p.add_argument("--val-max-samples", type=_int_at_least(1), default=4096,
                   help="validation samples (a seeded subset of the val shards' samples)")
    p.add_argument("--variants", nargs="+", default=["fp32", "bf16-cl", "fp32-cl"],
                   choices=sorted(VARIANTS), help="fp32 (NCHW) is the reference, always run")
    p.add_argument("--margin", type=_share, default=0.02,
                   help="'not worse' margin, a share of fp32 NCHW's mean val ADE")
    return p


def main(argv=None) -> int:
    p = _parser()
    a = p.parse_args(argv)
    from predictor.train_config import TrainError
    from sim.dataset import ShardError

    a.variants = [REFERENCE] + [v for v in dict.fromkeys(a.variants) if v != REFERENCE]
    if len(a.seeds) < 2 or len(set(a.seeds)) != len(a.seeds):
        p.error(f"--seeds {' '.join(map(str, a.seeds))}: at least 2 distinct seeds for an interval")
    if len(a.variants) < 2:
        p.error("--variants: name at least one variant besides fp32")
    if not a.data.is_dir():
        p.error(f"--data {a.data}: not a directory")
    try:
        a.out.mkdir(parents=True, exist_ok=True)
        cfgs = {(v, s): run_config(a, v, s) for s in a.seeds for v in a.variants}
        sizes = {}
        for s in a.seeds:  # the subsets are the seed's: render its rows before its runs start
            sizes[s] = _build_cache(cfgs[(REFERENCE, s)])
            train_side_by_side([cfgs[(v, s)] for v in a.variants], a.out / "train.log")
        results = {k: _result(c) for k, c in cfgs.items()}
    except (TrainError, ShardError, ValueError, OSError) as e:
        p.exit(2, f"train_precision.py: error: {e}\n")
    except RuntimeError as e:
        p.exit(1, f"train_precision.py: error: {e}\n")
    n_train, n_val = sizes[a.seeds[0]]
    batch = cfgs[(REFERENCE, a.seeds[0])].batch
    seen = a.iterations * batch
    scale = (f"{len(a.seeds)} seeds x {a.iterations} iterations x batch {batch} = {seen:,} "
             f"samples a run, {seen / n_train:.1f} passes over {n_train:,} train samples; val "
             f"ADE on {n_val:,} samples")
    print(f"\npedestrian FMNet spatial, the cpu study's row at 64 px, val seed(s) "
          f"{' '.join(map(str, a.val_seeds))}; per training seed the variants "
          f"({', '.join(_name(v) for v in a.variants)}) trained side by side, one thread each, "
          f"{os.cpu_count()} CPUs, 1-min load {os.getloadavg()[0]:.1f} at the end\n"
          f"scale: {scale} (train / val samples of seed {a.seeds[0]}; "
          f"{', '.join(f'seed {s}: {t:,} / {v:,}' for s, (t, v) in sizes.items())})\n")
    print("\n".join(report(a, results, scale)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
