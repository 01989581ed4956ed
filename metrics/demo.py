"""`python -m metrics.demo`: the whole pipeline on the built-in default scenario, in a few minutes.

Stages (each skipped when its output already exists from the same command, so a re-run resumes;
an output made by another command, e.g. before the shipped models changed, stops the demo with
one line naming it, instead of being reused or overwritten):
  1. generate a small dataset of the default scenario on fresh seeds (sim.generate);
  2. evaluate the predictors offline on it: the FMNet checkpoints shipped in models/, one per
     actor type (`fmnet=models`: each pedestrian goes to models/fmnet_pedestrian, each bicyclist
     to models/fmnet_bicycle; trained by this project's own commands on the default scenario, see
     models/README.md), UKF rollout, constant velocity, the shipped Social-LSTM, and the
     ground-truth oracle (metrics.evaluate);
  3. run closed-loop scenario batches with an ego vehicle planning on cv and on FMNet
     (metrics.closed_loop.batch);
  4. write a Rerun recording of the first shard with every predictor (metrics.replay);
  5. write out/demo/report.md linking everything.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

from sim.common.seeds import SeedsAction

__all__ = ["main", "SHIPPED_FMNET", "SHIPPED_FMNET_RUNS", "SHIPPED_SOCIAL_LSTM"]

ROOT = Path(__file__).resolve().parent.parent
SHIPPED_FMNET = ROOT / "models"  # a folder of runs: `fmnet=models` loads one model per type
SHIPPED_FMNET_RUNS = {t: SHIPPED_FMNET / f"fmnet_{t}" for t in ("pedestrian", "bicycle")}
SHIPPED_SOCIAL_LSTM = ROOT / "models" / "social_lstm"


def _stage(i: int, n: int, title: str) -> None:
    print(f"\n=== [{i}/{n}] {title}", flush=True)


def _run(module: str, *args) -> None:
    """Run `python -m module args...` in a child; raise SystemExit with its code on failure."""
    cmd = [sys.executable, "-m", module, *map(str, args)]
    print("$ " + " ".join(cmd[2:]), flush=True)
    rc = subprocess.run(cmd).returncode
    if rc:
        print(f"metrics.demo: stage {module} failed (exit {rc})", file=sys.stderr)
        raise SystemExit(rc)


class StageMismatch(RuntimeError):
    """A stage's output exists but was made by another command."""


def _done(marker: Path, key: str, *, output: Path) -> bool:
    """True when `output` exists and `marker` says it was made by `key` (the stage's command and
    models); False when it is absent (run the stage: a marker left by a failed try is
    rewritten). Raises StageMismatch when it exists from another
    command or without a marker."""
    if not output.exists():
        return False
    made_by = marker.read_text() if marker.is_file() else "an unrecorded command"
    if made_by != key:
        raise StageMismatch(f"{output} exists but was made by {made_by!r}, not by {key!r}; "
                            f"remove it or choose another --out")
    return True


def _models_digest() -> str:
    """sha256 (first 16 hex) of the shipped checkpoints: a stage made with other weights (after
    `make models`) is another stage."""
    import hashlib

    h = hashlib.sha256()
    for path in (*(r / "best.pt" for r in SHIPPED_FMNET_RUNS.values()),
                 SHIPPED_SOCIAL_LSTM / "model.pt"):
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _stage_run(marker: Path, output: Path, models: str, module: str, *args) -> None:
    """Run the stage unless `_done`. The marker (its command + `models`, the shipped models'
    digest from `_models_digest()`) is written before the stage runs, so a stage that wrote its
    output and then failed (a batch with a failed run exits 1 after its summary) is resumed by
    the next demo, not refused."""
    key = " ".join(map(str, [module, *args])) + f" [models {models}]"
    if _done(marker, key, output=output):
        print(f"(done before: {output})", flush=True)
        return
    marker.parent.mkdir(parents=True, exist_ok=True)
    marker.write_text(key)
    _run(module, *args)


def main(argv=None) -> int:
    from sim.scenario.spec import DEFAULT_SCENARIO

    p = argparse.ArgumentParser(prog="python -m metrics.demo", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument("--scenario", default=DEFAULT_SCENARIO)
    p.add_argument("--seeds", action=SeedsAction, nargs="+", default=(100, 101),
                   help="fresh seeds, never used to train the shipped models")
    p.add_argument("--duration", type=float, default=120.0, help="simulated seconds per shard")
    p.add_argument("--closed-loop-duration", type=float, default=90.0,
                   help="ego driving seconds per closed-loop run")
    p.add_argument("--workers", type=int, default=2)
    args = p.parse_args(argv)
    for path in (*(r / "best.pt" for r in SHIPPED_FMNET_RUNS.values()),
                 SHIPPED_SOCIAL_LSTM / "model.pt"):
        if not path.is_file():
            print(f"metrics.demo: shipped checkpoint {path} is missing", file=sys.stderr)
            return 2
    start = time.perf_counter()
    out, data = args.out, args.out / "data"
    fmnet, slstm = f"fmnet={SHIPPED_FMNET}", f"social_lstm={SHIPPED_SOCIAL_LSTM}"
    n = 5
    _stage(1, n, f"generate {args.scenario} seeds {args.seeds} ({args.duration:.0f} s each)")
    _run("sim.generate", "--scenario", args.scenario, "--seeds", *args.seeds, "--duration",
         args.duration, "--out", data, "--workers", args.workers)
    rrd = out / "demo.rrd"
    models = _models_digest()
    try:
        _stage(2, n, "offline evaluation of every predictor on the fresh seeds")
        _stage_run(out / "eval" / ".demo-command", out / "eval" / "results.md", models,
                   "metrics.evaluate", "--data", data, "--split", "all", "--predictors", fmnet,
                   "ukf", "cv", slstm, "oracle", "--stride", 10, "--out", out / "eval")
        _stage(3, n, "closed-loop batch: an ego vehicle planning on cv and on FMNet")
        _stage_run(out / "closed_loop" / ".demo-command", out / "closed_loop" / "summary.md",
                   models,
                   "metrics.closed_loop.batch", "--scenarios", args.scenario, "--seeds", args.seeds[0],
                   "--predictors", "cv", fmnet, "--duration", args.closed_loop_duration,
                   "--workers", 1, "--out", out / "closed_loop")
        _stage(4, n, "Rerun recording of the first shard")
        _stage_run(out / ".demo.rrd-command", rrd, models, "metrics.replay", "--data", data,
                   "--shard", f"{args.scenario}_s{args.seeds[0]:03d}", "--predictors", "cv",
                   "ukf", fmnet,
                   "oracle", "--frames", 300, "--every", 10, "--rrd", rrd)
    except StageMismatch as e:
        print(f"metrics.demo: {e}", file=sys.stderr)
        return 2
    _stage(5, n, "report")
    report = out / "report.md"
    parts = ["# Demo report", "", f"Scenario `{args.scenario}`, seeds {list(args.seeds)}, "
             f"{args.duration:.0f} s each; shipped FMNets (one per actor type): "
             + ", ".join(f"`{r.relative_to(ROOT)}`" for r in SHIPPED_FMNET_RUNS.values()) + ".",
             ""]
    for title, f in (("Offline evaluation", out / "eval" / "results.md"),
                     ("Closed loop", out / "closed_loop" / "summary.md")):
        parts += [f"## {title}", "", f.read_text(), ""]
    parts += ["## Files", "", f"- error vs horizon: `{out / 'eval' / 'error_vs_horizon.png'}`",
              f"- closed-loop plots: `{out / 'closed_loop'}`",
              f"- Rerun recording: `{rrd}` (open with `.venv/bin/rerun {rrd}`)", ""]
    report.write_text("\n".join(parts))
    print(f"\ndemo finished in {time.perf_counter() - start:.0f} s; report: {report}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
