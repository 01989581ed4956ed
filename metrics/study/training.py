"""The training driver of `python -m metrics.study` (`metrics.study.run`): the dataset the study
needs (`ensure_data`), one `predictor.train` child process per run (`train_config`,
`train_run`: a finished run is reused only when it was trained with the same config, an
interrupted one resumes), `cfg.parallel` such children at a time (`train_runs`: each child's
output in RUNS/logs/NAME.log, a start / done / failed line per run in the study log), the model
each run trained as (`model_fields`, into the study JSON) and the Social-LSTM baseline
(`train_social_lstm`, its output in the study log). Every child runs with one OpenMP thread.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING

from sim.common.outputs import write_text_atomic

if TYPE_CHECKING:
    from metrics.study.config import StudyConfig, StudyRun

__all__ = ["ensure_data", "train_config", "train_run", "train_runs", "model_fields",
           "MODEL_FIELDS", "train_social_lstm"]


_CHILDREN: set[subprocess.Popen] = set()  # children in flight (`train_runs` stops them)
_CHILDREN_LOCK = threading.Lock()


def _run(cmd: list[str], log: Path) -> None:
    """Run a child command, its output appended to `log`; raise RuntimeError on failure."""
    import os

    # One OpenMP thread per child: the other core is a second child's (`cfg.parallel`) or the
    # DataLoader worker's, and torch threads spinning against busy cores slow training by up to
    # 10x on a shared 2-core machine.
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    with open(log, "a") as f:
        f.write(f"\n$ {' '.join(cmd)}\n")
        f.flush()
        r = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, env=env)
        with _CHILDREN_LOCK:
            _CHILDREN.add(r)
        try:
            r.wait()
        finally:
            with _CHILDREN_LOCK:
                _CHILDREN.discard(r)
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


def train_config(cfg: StudyConfig, study_run: StudyRun, data: Path, runs: Path,
                 raster_cache: Path | None = None):
    """The `predictor.train.TrainConfig` of one study run (the study's scale, the run's model);
    `raster_cache`: the raster cache root every run shares (None: rasterize on the fly)."""
    from predictor.train import TrainConfig

    vehicle = study_run.actor_type == "vehicle"
    return TrainConfig(
        data_dir=str(data.parent / "data_highway" if study_run.source == "highway" else data),
        out_dir=str(runs / study_run.name), actor_type=study_run.actor_type, arch=study_run.arch,
        fusion=study_run.fusion, raster=study_run.raster, raster_size=cfg.raster_size or None,
        init=str(runs / study_run.init / "best.pt") if study_run.init else None,
        iterations=cfg.vehicle_iterations if vehicle else cfg.iterations,
        batch=cfg.batch, lr=cfg.lr, lr_decay=cfg.lr_decay, lr_decay_every=cfg.lr_decay_every,
        lr_decays_per_run=cfg.lr_decays_per_run, val_seeds=cfg.val_seeds,
        test_seeds=cfg.test_seeds, test_scenarios=cfg.heldout_scenarios, stride=cfg.stride,
        val_every=(cfg.vehicle_val_every or cfg.val_every) if vehicle else cfg.val_every,
        val_max_samples=(cfg.vehicle_val_max_samples or cfg.val_max_samples) if vehicle
        else cfg.val_max_samples, workers=cfg.workers,
        seed=study_run.seed, max_samples=cfg.max_samples or None, modes=study_run.modes,
        raster_min_box_px=cfg.raster_min_box_px, raster_min_tl_px=cfg.raster_min_tl_px,
        raster_cache=str(raster_cache) if raster_cache else None)


def _started(run: Path) -> bool:
    """A run folder that an interrupted training left (a log, but no finished model)."""
    return any((run / f).exists() for f in ("metrics.jsonl", "run.json", "config.json"))


# TrainConfig fields that do not change what a finished run learned
_NOT_IN_RESULT = frozenset({"raster_cache", "workers", "log_every"})
# TrainConfig fields added after runs were committed: a done.json without one was trained with
# the default (float32 NCHW, the --lr-decay-every schedule), so its absence matches the default
_ADDED_LATER = {"precision": "fp32", "channels_last": False, "lr_decays_per_run": None}


def _check_done(done_json: Path, config: dict) -> None:
    """A finished run is reused only when it was trained with `config` (ignoring
    _NOT_IN_RESULT); otherwise ValueError naming the first field that differs: a study rerun
    with another preset, --iterations or code default must not mix old runs into its tables."""
    try:
        old = _ADDED_LATER | json.loads(done_json.read_text())["config"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ValueError(f"{done_json} is not readable ({type(e).__name__}: {e}); remove the run "
                         f"folder to retrain it") from None
    config = _ADDED_LATER | config
    for k in sorted((set(old) | set(config)) - _NOT_IN_RESULT):
        if old.get(k) != config.get(k):
            raise ValueError(f"{done_json.parent} was trained with {k}={old.get(k)!r}, this study "
                             f"wants {config.get(k)!r}; use another --out (or remove the folder)")


def train_runs(cfg: StudyConfig, plan: list[StudyRun], data: Path, runs: Path, log: Path,
               raster_cache: Path | None = None, progress: bool = True) -> None:
    """Train every run of `plan` that is not done, `cfg.parallel` children at a time, each
    child's output in RUNS/logs/NAME.log (a start / done / failed line per run in the study log).
    A run that starts from another's best.pt (`StudyRun.init`) waits for it. The first failure
    stops new starts; the runs in flight finish (each failure is logged), then the first is
    raised. An interrupt (Ctrl-C, SIGINT to this process) terminates the children in flight; an
    interrupted run resumes from its last.pt next time."""
    from concurrent.futures import ThreadPoolExecutor

    from tqdm import tqdm

    (runs / "logs").mkdir(parents=True, exist_ok=True)
    bar = tqdm(total=len(plan), desc="study runs", unit="run", disable=not progress)
    try:
        with ThreadPoolExecutor(max_workers=cfg.parallel) as pool:
            try:
                failed = _schedule(pool, cfg, plan, data, runs, log, raster_cache, bar)
            except BaseException:  # an interrupt: stop the children, whose threads then return
                with _CHILDREN_LOCK:
                    for child in _CHILDREN:
                        child.terminate()
                raise
    finally:
        bar.close()
    if failed is not None:
        raise failed


def _schedule(pool, cfg: StudyConfig, plan: list[StudyRun], data: Path, runs: Path, log: Path,
              raster_cache: Path | None, bar) -> Exception | None:
    """`train_runs`' loop: start what is ready, wait for one to end; returns the first failure."""
    from concurrent.futures import FIRST_COMPLETED, wait

    pending, running, done, failed = list(plan), {}, set(), None
    while pending or running:
        ready = [r for r in pending if r.init is None or r.init in done]
        while failed is None and ready and len(running) < cfg.parallel:
            r = ready.pop(0)
            pending.remove(r)
            running[pool.submit(train_run, cfg, r, data, runs, runs / "logs" / f"{r.name}.log",
                                raster_cache, log)] = r
        if not running:  # nothing can start: a failure, or an init no run of the plan makes
            return failed or RuntimeError(f"runs {[r.name for r in pending]} wait for runs that "
                                          f"are not in the study's plan")
        finished, _ = wait(running, return_when=FIRST_COMPLETED)
        for fut in finished:
            r = running.pop(fut)
            try:
                fut.result()
                done.add(r.name)
                bar.update()
            except Exception as e:  # every failure logged; the first one raised
                _note(log, f"failed {r.name}: {type(e).__name__}: {e}")
                failed = failed or e
    return failed


def train_run(cfg: StudyConfig, study_run: StudyRun, data: Path, runs: Path, log: Path,
              raster_cache: Path | None = None, study_log: Path | None = None) -> Path:
    """Train one run unless done; resume an interrupted one. Returns the run folder.

    The run's TrainConfig goes whole to a `predictor.train --config` child process (its JSON
    beside the run, train_config.json): a fresh process per run, one OpenMP thread (`_run`), its
    output appended to `log`; `study_log`, if given, gets a line when it starts and ends."""
    tcfg = train_config(cfg, study_run, data, runs, raster_cache)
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
    _note(study_log, f"start {study_run.name} (log: {log})")
    _run(cmd, log)
    wall_s, plateau = time.perf_counter() - start, _plateau(out)
    _note(study_log, f"done {study_run.name} in {wall_s:.0f} s, plateaued: "
                     f"{(plateau or {}).get('plateaued')}")
    write_text_atomic(out / "done.json", json.dumps({"wall_s": wall_s,
                                                     "command": cmd[1:], "config": tcfg.as_json(),
                                                     "plateau": plateau}, indent=2) + "\n")
    return out


_NOTE_LOCK = threading.Lock()


def _note(log: Path | None, line: str) -> None:
    """One time-stamped line appended to the study log (whole lines: runs end in threads)."""
    if log is not None:
        with _NOTE_LOCK, open(log, "a") as f:
            f.write(f"[{time.strftime('%Y-%m-%d %H:%M:%S')}] {line}\n")


MODEL_FIELDS = ("arch", "fusion", "head_form", "modes", "spread", "raster")


def model_fields(cfg: StudyConfig, plan: list[StudyRun], data: Path, runs: Path) -> dict:
    """Run name -> the `MODEL_FIELDS` of its TrainConfig (the head form included): the model every
    RasterNet row was trained as (`train_run` reuses a finished run only with this config)."""
    return {r.name: {k: getattr(train_config(cfg, r, data, runs), k) for k in MODEL_FIELDS}
            for r in plan}


def _plateau(run: Path) -> dict | None:
    """The plateau verdict predictor.train wrote into RUN/run.json (predictor.plateau), if any."""
    try:
        return json.loads((run / "run.json").read_text()).get("plateau")
    except (OSError, ValueError, AttributeError):
        return None


def train_social_lstm(cfg: StudyConfig, data: Path, runs: Path, log: Path) -> Path:
    out = runs / "social_lstm"
    cmd = [sys.executable, "-m", "predictor.baselines.social_lstm", "--data", str(data),
          "--train-seeds", *map(str, cfg.train_seeds), "--val-seeds", *map(str, cfg.val_seeds),
          "--keep-best", "--patience", str(cfg.social_lstm_patience), "--bucket",
          "--lr-schedule", cfg.social_lstm_lr_schedule,
          *(["--test-scenarios", *cfg.heldout_scenarios] if cfg.heldout_scenarios else []),
          "--out", str(out), "--epochs", str(cfg.social_lstm_epochs), "--stride", str(cfg.stride),
          "--max-windows", str(cfg.social_lstm_windows or 10 ** 9),
          *(["--val-max-windows", str(cfg.social_lstm_val_windows)]
            if cfg.social_lstm_val_windows else []),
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
