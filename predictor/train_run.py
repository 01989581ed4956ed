"""The folder of a training run and its exact resume: what a run folder holds (`RUN_FILES`,
run.json), the claim on it (no silent overwrite), the checkpoints (last.pt / best.pt: model,
optimizer, scheduler, grad scaler, iteration, RNG states) and the checks that a `--resume` or an
`--init` fits the run. The training loop itself is predictor/train.py.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from pathlib import Path

import torch

from predictor.distributed import Dist
from predictor.models.checkpoint import git_revision
from predictor.train_config import TrainConfig, TrainError
from sim.common.outputs import check_run_dir, write_text_atomic
from sim.dataset import Splits

__all__ = ["RESUME_KEYS", "RUN_FILES", "TrainRun", "check_resume", "claim_run_dir", "init_weights",
           "load_run_checkpoint", "save_run", "truncate_metrics", "unwrap", "write_run_json"]


# Fields that must agree between a run and its --resume (iterations may grow, workers may change).
RESUME_KEYS = ("actor_type", "arch", "fusion", "raster", "raster_size", "raster_min_box_px",
               "raster_min_tl_px", "batch", "lr", "lr_decay", "lr_decay_every", "val_seeds",
               "test_seeds", "test_scenarios", "seed", "max_samples", "val_max_samples",
               "val_every", "stride", "init", "modes", "spread", "mode_loss_weight", "mode_relax",
               "head_form", "precision", "channels_last", "lr_decays_per_run")
RUN_FILES = ("last.pt", "best.pt", "run.json", "metrics.jsonl", "loss_curve.png")  # of one run


@dataclasses.dataclass
class TrainRun:
    """The mutable pieces of one training process."""

    model: torch.nn.Module
    opt: torch.optim.Optimizer
    sched: torch.optim.lr_scheduler.StepLR
    scaler: torch.amp.GradScaler
    iteration: int = 0
    best_val_ade: float = math.inf
    elapsed_s: float = 0.0

    def state(self) -> dict:
        rng = {"torch": torch.get_rng_state()}
        if torch.cuda.is_available():
            rng["cuda"] = torch.cuda.get_rng_state_all()
        return {"scheduler": self.sched.state_dict(),
                "scaler": self.scaler.state_dict(), "iteration": self.iteration,
                "best_val_ade": self.best_val_ade, "elapsed_s": self.elapsed_s, "rng": rng}

    def restore(self, st: dict, optimizer_state: dict) -> None:
        self.opt.load_state_dict(optimizer_state)
        self.sched.load_state_dict(st["scheduler"])
        self.scaler.load_state_dict(st["scaler"])
        self.iteration, self.best_val_ade = int(st["iteration"]), float(st["best_val_ade"])
        self.elapsed_s = float(st["elapsed_s"])
        torch.set_rng_state(st["rng"]["torch"])
        if "cuda" in st["rng"] and torch.cuda.is_available():
            torch.cuda.set_rng_state_all(st["rng"]["cuda"])


def save_run(path: Path, run: TrainRun, cfg: TrainConfig) -> None:
    """A checkpoint of `run` (model, optimizer, train state, config) at `path`."""
    from predictor.models.checkpoint import save_checkpoint

    save_checkpoint(path, unwrap(run.model), optimizer=run.opt,
                    extra={"train_state": run.state(), "config": cfg.as_json()})


def load_run_checkpoint(path: Path, what: str):
    """LoadedCheckpoint of `path`; CheckpointError becomes a TrainError naming the option."""
    from predictor.models.checkpoint import CheckpointError, load_checkpoint

    try:
        return load_checkpoint(path)
    except CheckpointError as e:
        raise TrainError(f"{what}: {e}") from None


def unwrap(model):
    """The module inside a DistributedDataParallel wrapper (or `model` itself)."""
    return model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model


def init_weights(model, cfg: TrainConfig) -> None:
    """--init: copy a checkpoint's weights into `model`; the arch (and shapes) must match."""
    path = Path(cfg.init)
    if not path.is_file():
        raise TrainError(f"--init: {path} not found")
    ckpt = load_run_checkpoint(path, "--init")
    arch = ckpt.config.get("arch")
    if arch != cfg.arch:
        raise TrainError(f"--init {path}: checkpoint arch {arch!r} differs from --arch {cfg.arch!r}")
    if ckpt.config.get("head_form") != cfg.head_form:
        raise TrainError(f"--init {path}: checkpoint head_form {ckpt.config.get('head_form')!r} "
                         f"differs from --head-form {cfg.head_form!r}")
    try:
        model.load_state_dict(ckpt.model.state_dict())
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0]
        raise TrainError(f"--init {path}: weights do not fit this model ({first}); "
                         f"checkpoint config {ckpt.config}") from None


def check_resume(run_json: Path, cfg: TrainConfig) -> None:
    """Raise TrainError unless `cfg` agrees with the run's run.json on every RESUME_KEYS field."""
    try:
        old = json.loads(run_json.read_text())["config"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise TrainError(f"--resume: {run_json} is not a readable run.json "
                         f"({type(e).__name__}: {e})") from None
    new = cfg.as_json()
    # the head options are missing from a run.json written before them: they had the defaults,
    # and the head form was the legacy one (the paper form came later and is the new default)
    head_defaults = {f.name: f.default for f in dataclasses.fields(TrainConfig)
                     if f.name in ("modes", "spread", "mode_loss_weight", "mode_relax",
                                   "raster_min_box_px", "raster_min_tl_px")}
    head_defaults["head_form"] = "legacy"
    if isinstance(old, dict):
        old = head_defaults | old
    diff = [k for k in RESUME_KEYS if old.get(k) != new.get(k)]
    if diff:
        k = diff[0]
        raise TrainError(f"--resume: {k} was {old.get(k)!r} in {run_json}, now {new.get(k)!r}")
    if cfg.lr_decays_per_run is not None and old.get("iterations") != cfg.iterations:
        raise TrainError(f"--resume: iterations was {old.get('iterations')!r} in {run_json}, now "
                         f"{cfg.iterations}: with --lr-decays-per-run the lr schedule follows "
                         f"the iterations, so they may not change")


def write_run_json(out: Path, cfg: TrainConfig, splits: Splits, raster_cfg, size_px: int,
                   model, dist: Dist, samples: dict[str, int] | None = None) -> None:
    """OUT/run.json: config, splits, git revision, raster and model configs, the command and
    `samples` (split -> number of samples the run drew from, for its epochs)."""
    doc = {"config": cfg.as_json(), "splits": splits.as_json(), "git_revision": git_revision(),
           "samples": dict(samples or {}),
           "data_dir": str(Path(cfg.data_dir).resolve()), "raster_size_px": size_px,
           "model_config": unwrap(model).config(), "world_size": dist.world_size,
           "raster_config": _jsonable(raster_cfg), "command": sys.argv}
    write_text_atomic(out / "run.json", json.dumps(doc, indent=2, default=str) + "\n")


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj if isinstance(obj, (int, float, str, bool, type(None))) else str(obj)


def truncate_metrics(path: Path, iteration: int) -> None:
    """Drop log rows past `iteration` (written after the last checkpoint of a stopped run)."""
    if path.exists():
        rows = [r for r in map(_json_row, path.read_text().splitlines())
                if r is not None and r.get("iteration", math.inf) <= iteration]
        write_text_atomic(path, "".join(json.dumps(r) + "\n" for r in rows))


def _json_row(line: str) -> dict | None:
    """One metrics.jsonl row, or None for a blank line or one cut short by a kill."""
    try:
        row = json.loads(line)
    except json.JSONDecodeError:
        return None
    return row if isinstance(row, dict) else None


def claim_run_dir(out: Path, *, resume: bool, overwrite: bool) -> None:
    """No silent overwrite: an existing run in `out` needs --resume or --overwrite (which
    removes its files first); the folder must be writable. Raises OutputError (one line)."""
    check_run_dir(out, resume=resume, overwrite=overwrite, markers=RUN_FILES + ("model.pt",))
    if overwrite:
        for name in RUN_FILES:
            (out / name).unlink(missing_ok=True)
