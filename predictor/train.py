"""Train a raster motion-prediction model (FMNet or a torchvision backbone) on dataset shards.

    python -m predictor.train --data DIR --actor-type pedestrian --arch fmnet --fusion spatial \
        --raster paper --out runs/ped_fmnet --val-seeds 8 --test-seeds 9

Defaults follow the paper: Adam, lr 1e-4 decayed by 0.9 every 20,000 iterations (StepLR stepped per
iteration), batch 64. The loss is the masked average displacement error (metres) over the 60-step
horizon. A run directory holds run.json (config, splits, git revision), metrics.jsonl, loss_curve.png,
last.pt and best.pt (lowest val ADE). `--resume` continues from last.pt exactly: model, optimizer,
scheduler, grad scaler, iteration, torch RNG and the position in the seeded sample order. DDP runs
under torchrun (env RANK / WORLD_SIZE; nccl on cuda, gloo on cpu); only rank 0 writes.

Every `TrainConfig` field is one option (derived from the dataclass; help in field metadata);
`--config FILE` reads a whole TrainConfig JSON (`TrainConfig.as_json`, as `metrics.study` passes
each run), and options given as well override it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import sys
import time
import typing
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from predictor.data import (STATE_DIM, RasterSampleDataset, ResumableBatchSampler,
                            batch_to_device, constant_velocity_actor)
from predictor.models.checkpoint import CheckpointError, git_revision
from predictor.models.losses import ade_loss
from sim.cli import SeedListError, parse_seeds
from sim.dataset import ShardError, Splits, split_shards
from sim.types import HORIZON, ActorType

__all__ = ["TrainConfig", "TrainError", "Dist", "build_parser", "config_from_args", "load_config",
           "train", "evaluate", "main"]


class TrainError(ValueError):
    """Bad training input (config, data, checkpoint); the CLI prints it as one line."""


def _cli(help: str, **argparse_kw) -> dict:
    """Field metadata: the help text (and any argparse keywords, e.g. flag=, choices=) of the
    field's `predictor.train` option; `build_parser` derives the option from the field."""
    return {"help": help, "argparse": argparse_kw}


_field = dataclasses.field


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Everything a run depends on; stored in run.json. Defaults = the paper's training setup.
    Each field is one `python -m predictor.train` option (its metadata holds the help)."""

    data_dir: str = _field(metadata=_cli("dataset folder of shards (sim.generate --out)",
                                         flag="--data"))
    out_dir: str = _field(metadata=_cli("run directory to create (or resume)", flag="--out"))
    actor_type: str = _field(default="pedestrian", metadata=_cli(
        "actor type to predict", choices=["pedestrian", "bicycle", "vehicle"]))
    arch: str = _field(default="fmnet", metadata=_cli("model name (predictor.models.list_models())"))
    fusion: str = _field(default="spatial", metadata=_cli("state fusion",
                                                          choices=["spatial", "concat"]))
    raster: str = _field(default="paper", metadata=_cli("raster preset (predictor.raster)"))
    raster_size: int | None = _field(default=None, metadata=_cli(
        "raster side in px (60 m view kept); None: the preset's size (300 px)"))
    init: str | None = _field(default=None, metadata=_cli(
        "checkpoint to fine-tune from (same --arch)"))
    iterations: int = _field(default=100_000, metadata=_cli("training iterations (batches)"))
    batch: int = _field(default=64, metadata=_cli("batch size per process"))
    lr: float = _field(default=1e-4, metadata=_cli("Adam learning rate"))
    lr_decay: float = _field(default=0.9, metadata=_cli("StepLR factor"))
    lr_decay_every: int = _field(default=20_000, metadata=_cli("iterations between lr decays"))
    val_seeds: tuple[int, ...] = _field(default=(), metadata=_cli("e.g. '8 9' or 8,9 or 8..9"))
    test_seeds: tuple[int, ...] = _field(default=(), metadata=_cli("seeds held out for test"))
    test_scenarios: tuple[str, ...] = _field(default=(), metadata=_cli("scenarios held out whole"))
    workers: int = _field(default=2, metadata=_cli("DataLoader workers per process"))
    amp: bool = _field(default=False, metadata=_cli("mixed precision (cuda only)"))
    seed: int = _field(default=0, metadata=_cli("seed of the weights and the sample order"))
    max_samples: int | None = _field(default=None, metadata=_cli("seeded subset of train samples"))
    val_max_samples: int = _field(default=2048, metadata=_cli(
        "seeded subset of the val samples (fixed for the run)"))
    val_every: int = _field(default=1000, metadata=_cli("iterations between val+ckpt"))
    log_every: int = _field(default=50, metadata=_cli("iterations between metrics.jsonl rows"))
    stride: int = _field(default=1, metadata=_cli("frame stride of the sample index"))

    def __post_init__(self):
        try:
            ActorType.from_label(self.actor_type)
        except ValueError as e:
            raise TrainError(f"actor_type: {e}") from None
        if self.fusion not in ("spatial", "concat"):
            raise TrainError(f"fusion: {self.fusion!r} (valid: spatial, concat)")
        for name in ("iterations", "batch", "lr_decay_every", "val_every", "log_every", "stride",
                     "val_max_samples"):
            if getattr(self, name) < 1:
                raise TrainError(f"{name}: must be >= 1, got {getattr(self, name)}")
        if not (self.lr > 0 and 0 < self.lr_decay <= 1):
            raise TrainError(f"lr {self.lr} must be > 0 and lr_decay {self.lr_decay} in (0, 1]")
        if self.workers < 0 or (self.max_samples is not None and self.max_samples < 1):
            raise TrainError("workers must be >= 0 and max_samples >= 1")

    def as_json(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in dataclasses.asdict(self).items()}

    @classmethod
    def from_json(cls, doc: dict) -> "TrainConfig":
        """The config `as_json` wrote (lists back to tuples). Raises TrainError for a key that is
        not a field, a missing data_dir / out_dir, or a value __post_init__ refuses."""
        if not isinstance(doc, dict):
            raise TrainError(f"a TrainConfig JSON must be an object, got {type(doc).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(doc) - names)
        if unknown:
            raise TrainError(f"unknown TrainConfig field(s) {unknown} (valid: {sorted(names)})")
        try:
            return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()})
        except TypeError as e:
            raise TrainError(f"TrainConfig: {e}") from None


# Fields that must agree between a run and its --resume (iterations may grow, workers may change).
_RESUME_KEYS = ("actor_type", "arch", "fusion", "raster", "raster_size", "batch", "lr", "lr_decay",
                "lr_decay_every", "val_seeds", "test_seeds", "test_scenarios", "seed", "max_samples",
                "val_max_samples", "val_every", "stride", "init")


@dataclasses.dataclass(frozen=True)
class Dist:
    """This process's place in a (possibly 1-process) run."""

    rank: int = 0
    world_size: int = 1
    device: str = "cpu"

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device: str | None = None) -> Dist:
    """Read torchrun's env (RANK, WORLD_SIZE, LOCAL_RANK); init the process group when world > 1
    (nccl on cuda, gloo on cpu). device None = cuda if available, else cpu."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    if device is None:
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device cuda: no CUDA device available")
    if device == "cuda":
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = f"cuda:{local}"
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if device.startswith("cuda") else "gloo")
    return Dist(rank, world, device)


def raster_config_for(cfg: TrainConfig):
    """The run's predictor.raster config: the preset, rescaled to raster_size keeping 60 m of view."""
    from predictor.raster import get_preset, scaled

    try:
        rc = get_preset(cfg.raster)
    except (KeyError, ValueError) as e:
        raise TrainError(f"--raster: {e}") from None
    return scaled(rc, cfg.raster_size) if cfg.raster_size else rc


def make_splits(cfg: TrainConfig) -> Splits:
    """Seed / scenario splits of the shards under cfg.data_dir; raises TrainError if unusable."""
    from sim.dataset import list_shards

    if not Path(cfg.data_dir).is_dir():
        raise TrainError(f"--data: {cfg.data_dir} is not a directory")
    shards = list_shards(cfg.data_dir)
    if not shards:
        raise TrainError(f"--data: no shards under {cfg.data_dir}")
    try:
        return split_shards(shards, cfg.val_seeds, cfg.test_seeds, cfg.test_scenarios)
    except ValueError as e:
        raise TrainError(f"--data {cfg.data_dir}: {e}") from None


def build_run_model(cfg: TrainConfig, raster_cfg, size_px: int) -> torch.nn.Module:
    """The run's model from the registry, with the raster's channel count and size."""
    from predictor.models import build_model
    from predictor.raster import num_channels

    try:
        return build_model(cfg.arch, fusion=cfg.fusion, in_channels=num_channels(raster_cfg),
                           state_dim=STATE_DIM, horizon=HORIZON, input_size=size_px)
    except (KeyError, ValueError) as e:
        raise TrainError(f"--arch {cfg.arch} --fusion {cfg.fusion}: {e}") from None


@torch.no_grad()
def evaluate(model: torch.nn.Module, loader, device, *, amp: bool = False) -> dict:
    """ADE / FDE (m) of `model` and of constant velocity (tracked velocity, actor frame) on the
    loader's samples. Returns {"val_ade", "val_fde", "cv_ade", "cv_fde", "val_samples"}."""
    was_training = model.training
    model.eval()
    acc = torch.zeros(6, dtype=torch.float64)  # ade model, ade cv, n, fde model, fde cv, n_final
    for batch in loader:
        b = batch_to_device(batch, device)
        with torch.autocast(device_type=torch.device(device).type, enabled=amp):
            pred = model(b.raster, b.state).float()  # (B, 60, 2)
        v = b.target_valid
        for k, p in enumerate((pred, constant_velocity_actor(b.state))):
            d = torch.linalg.vector_norm(p - b.target_xy_m, dim=-1)  # (B, 60)
            acc[k] += float((d * v).sum())
            acc[3 + k] += float((d[:, -1] * v[:, -1]).sum())
        acc[2] += float(v.sum())
        acc[5] += float(v[:, -1].sum())
    model.train(was_training)
    n, nf = max(float(acc[2]), 1e-12), max(float(acc[5]), 1e-12)
    return {"val_ade": float(acc[0]) / n, "val_fde": float(acc[3]) / nf,
            "cv_ade": float(acc[1]) / n, "cv_fde": float(acc[4]) / nf,
            "val_samples": len(loader.dataset)}


def plot_loss_curve(metrics_path: Path, png_path: Path) -> None:
    """Train loss and val / CV ADE against iteration from metrics.jsonl, as a PNG (Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [json.loads(line) for line in metrics_path.read_text().splitlines() if line.strip()]
    fig, ax = plt.subplots(figsize=(7, 4))
    tr = [r for r in rows if r.get("loss") is not None]
    ax.plot([r["iteration"] for r in tr], [r["loss"] for r in tr], label="train loss (ADE, m)", lw=1)
    va = [r for r in rows if r.get("val_ade") is not None]
    if va:
        ax.plot([r["iteration"] for r in va], [r["val_ade"] for r in va], "o-", label="val ADE (m)")
        ax.plot([r["iteration"] for r in va], [r["cv_ade"] for r in va], "--", label="CV val ADE (m)")
    ax.set_xlabel("iteration")
    ax.set_ylabel("metres")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


# ----------------------------------------------------------------------------- checkpoints

def _save(path: Path, run: "_Run", cfg: TrainConfig) -> None:
    from predictor.models.checkpoint import save_checkpoint

    save_checkpoint(path, _unwrap(run.model), optimizer=run.opt,
                    extra={"train_state": run.state(), "config": cfg.as_json()})


def _load(path: Path, what: str):
    """LoadedCheckpoint of `path`; CheckpointError becomes a TrainError naming the option."""
    from predictor.models.checkpoint import CheckpointError, load_checkpoint

    try:
        return load_checkpoint(path)
    except CheckpointError as e:
        raise TrainError(f"{what}: {e}") from None


def _unwrap(model):
    return model.module if isinstance(model, torch.nn.parallel.DistributedDataParallel) else model


def _init_weights(model, cfg: TrainConfig) -> None:
    """--init: copy a checkpoint's weights into `model`; the arch (and shapes) must match."""
    path = Path(cfg.init)
    if not path.is_file():
        raise TrainError(f"--init: {path} not found")
    ckpt = _load(path, "--init")
    arch = ckpt.config.get("arch")
    if arch != cfg.arch:
        raise TrainError(f"--init {path}: checkpoint arch {arch!r} differs from --arch {cfg.arch!r}")
    try:
        model.load_state_dict(ckpt.model.state_dict())
    except RuntimeError as e:
        first = str(e).strip().splitlines()[0]
        raise TrainError(f"--init {path}: weights do not fit this model ({first}); "
                         f"checkpoint config {ckpt.config}") from None


def _check_resume(run_json: Path, cfg: TrainConfig) -> None:
    try:
        old = json.loads(run_json.read_text())["config"]
    except (OSError, json.JSONDecodeError, KeyError, TypeError) as e:
        raise TrainError(f"--resume: {run_json} is not a readable run.json "
                         f"({type(e).__name__}: {e})") from None
    new = cfg.as_json()
    diff = [k for k in _RESUME_KEYS if old.get(k) != new.get(k)]
    if diff:
        k = diff[0]
        raise TrainError(f"--resume: {k} was {old.get(k)!r} in {run_json}, now {new.get(k)!r}")


# ----------------------------------------------------------------------------- training

@dataclasses.dataclass
class _Run:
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


def _datasets(cfg: TrainConfig, splits: Splits, raster_cfg):
    atype = ActorType.from_label(cfg.actor_type)
    try:
        train_ds = RasterSampleDataset(splits.train, atype, raster_cfg, stride=cfg.stride,
                                       max_samples=cfg.max_samples, seed=cfg.seed)
    except ValueError as e:
        raise TrainError(f"--data {cfg.data_dir} (train split): {e}") from None
    val_ds = None
    if splits.val:
        try:
            val_ds = RasterSampleDataset(splits.val, atype, raster_cfg, stride=cfg.stride,
                                         max_samples=cfg.val_max_samples, seed=cfg.seed)
        except ValueError as e:
            raise TrainError(f"--data {cfg.data_dir} (val split): {e}") from None
    return train_ds, val_ds


def _write_run_json(out: Path, cfg: TrainConfig, splits: Splits, raster_cfg, size_px: int,
                    model, dist: Dist) -> None:
    doc = {"config": cfg.as_json(), "splits": splits.as_json(), "git_revision": git_revision(),
           "data_dir": str(Path(cfg.data_dir).resolve()), "raster_size_px": size_px,
           "model_config": _unwrap(model).config(), "world_size": dist.world_size,
           "raster_config": _jsonable(raster_cfg), "command": sys.argv}
    (out / "run.json").write_text(json.dumps(doc, indent=2, default=str) + "\n")


def _jsonable(obj):
    if dataclasses.is_dataclass(obj):
        return {f.name: _jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    return obj if isinstance(obj, (int, float, str, bool, type(None))) else str(obj)


def _truncate_metrics(path: Path, iteration: int) -> None:
    """Drop log rows past `iteration` (written after the last checkpoint of a stopped run)."""
    if path.exists():
        rows = [l for l in path.read_text().splitlines()
                if l.strip() and json.loads(l)["iteration"] <= iteration]
        path.write_text("".join(r + "\n" for r in rows))


def _setup(cfg: TrainConfig, dist: Dist, resume: bool):
    out = Path(cfg.out_dir)
    if resume and not (out / "last.pt").is_file():
        raise TrainError(f"--resume: {out / 'last.pt'} not found")
    if not resume and (out / "last.pt").exists():
        raise TrainError(f"--out: {out} already holds a run (use --resume or a new --out)")
    if resume:
        _check_resume(out / "run.json", cfg)
    splits = make_splits(cfg)
    raster_cfg = raster_config_for(cfg)
    train_ds, val_ds = _datasets(cfg, splits, raster_cfg)
    size_px = int(raster_cfg.size_px)
    torch.manual_seed(cfg.seed)
    model = build_run_model(cfg, raster_cfg, size_px).to(dist.device)
    if cfg.init and not resume:
        _init_weights(model, cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=cfg.lr_decay_every, gamma=cfg.lr_decay)
    use_amp = cfg.amp and dist.device.startswith("cuda")
    if dist.is_main and cfg.amp and not use_amp:
        print("predictor.train: note: --amp needs cuda; training in float32", file=sys.stderr)
    if dist.is_main and val_ds is None:
        print("predictor.train: note: no val shards (--val-seeds): no validation, best.pt = last.pt",
              file=sys.stderr)
    run = _Run(model, opt, sched, torch.amp.GradScaler("cuda", enabled=use_amp))
    if resume:
        ckpt = _load(out / "last.pt", "--resume")
        model.load_state_dict(ckpt.model.state_dict())
        run.restore(ckpt.extra["train_state"], ckpt.optimizer_state)
    if dist.world_size > 1:
        run.model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[int(dist.device.split(":")[1])] if dist.device.startswith("cuda") else None)
    if dist.is_main:
        out.mkdir(parents=True, exist_ok=True)
        _truncate_metrics(out / "metrics.jsonl", run.iteration)  # a fresh run starts a fresh log
        _write_run_json(out, cfg, splits, raster_cfg, size_px, run.model, dist)
    return out, run, train_ds, val_ds, use_amp


def _loaders(cfg: TrainConfig, dist: Dist, run: _Run, train_ds, val_ds):
    try:
        sampler = ResumableBatchSampler(len(train_ds), cfg.batch, rank=dist.rank,
                                        world_size=dist.world_size, seed=cfg.seed,
                                        start_batch=run.iteration)
    except ValueError as e:
        raise TrainError(f"--batch {cfg.batch}: {e}") from None
    pin = dist.device.startswith("cuda")
    train_dl = DataLoader(train_ds, batch_sampler=sampler, num_workers=cfg.workers, pin_memory=pin)
    val_dl = None
    if val_ds is not None and dist.is_main:
        val_dl = DataLoader(val_ds, batch_size=cfg.batch, shuffle=False, num_workers=cfg.workers,
                            pin_memory=pin, persistent_workers=cfg.workers > 0)
    return train_dl, val_dl


def _step(run: _Run, batch, device: str, use_amp: bool) -> torch.Tensor:
    b = batch_to_device(batch, device)
    with torch.autocast(device_type=torch.device(device).type, enabled=use_amp):
        pred = run.model(b.raster, b.state)  # (B, 60, 2)
    loss = ade_loss(pred.float(), b.target_xy_m, b.target_valid)
    run.opt.zero_grad(set_to_none=True)
    run.scaler.scale(loss).backward()
    run.scaler.step(run.opt)
    run.scaler.update()
    run.sched.step()
    return loss.detach()


def _mean_over_ranks(x: torch.Tensor, dist: Dist) -> float:
    if dist.world_size > 1:
        x = x.clone()
        torch.distributed.all_reduce(x)
        x /= dist.world_size
    return float(x)


def train(cfg: TrainConfig, *, resume: bool = False, device: str | None = None,
          progress: bool = True) -> dict:
    """Run (or resume) training as configured; returns this process's final model state_dict
    (CPU tensors) and the last metrics row: {"state_dict", "metrics"}. Raises TrainError on bad
    input. Under torchrun every rank calls this; only rank 0 writes the run directory."""
    from tqdm import tqdm

    dist = setup_distributed(device)
    out, run, train_ds, val_ds, use_amp = _setup(cfg, dist, resume)
    train_dl, val_dl = _loaders(cfg, dist, run, train_ds, val_ds)
    bar = tqdm(total=cfg.iterations, initial=run.iteration, disable=not (progress and dist.is_main),
               desc=f"train {cfg.arch}", dynamic_ncols=True)
    loss_sum, loss_n, t_log, row = torch.zeros((), device=dist.device), 0, time.perf_counter(), {}
    t_start, elapsed0 = time.perf_counter(), run.elapsed_s
    batches = iter(train_dl)
    while run.iteration < cfg.iterations:
        loss = _step(run, next(batches), dist.device, use_amp)
        run.iteration += 1
        loss_sum, loss_n = loss_sum + loss, loss_n + 1  # stays on the device: no per-step sync
        bar.update(1)
        is_val = run.iteration % cfg.val_every == 0 or run.iteration == cfg.iterations
        if run.iteration % cfg.log_every == 0 or is_val:
            now = time.perf_counter()
            run.elapsed_s = elapsed0 + now - t_start
            row = {"iteration": run.iteration, "loss": _mean_over_ranks(loss_sum / loss_n, dist),
                   "lr": run.sched.get_last_lr()[0], "elapsed_s": round(run.elapsed_s, 3),
                   "samples_per_s": loss_n * cfg.batch * dist.world_size / max(now - t_log, 1e-9)}
            loss_sum, loss_n = torch.zeros((), device=dist.device), 0
            if is_val:
                row.update(_validate_and_save(cfg, dist, out, run, val_dl, use_amp))
            if dist.is_main:
                with open(out / "metrics.jsonl", "a") as f:
                    f.write(json.dumps(row) + "\n")
                bar.set_postfix(loss=f"{row['loss']:.3f}",
                                **({"val_ade": f"{row['val_ade']:.3f}"} if row.get("val_ade") else {}))
            if is_val and dist.is_main:
                plot_loss_curve(out / "metrics.jsonl", out / "loss_curve.png")
            t_log = time.perf_counter()  # throughput excludes validation and logging
    bar.close()
    del batches
    if dist.world_size > 1:
        torch.distributed.barrier()
    state = {k: v.detach().cpu().clone() for k, v in _unwrap(run.model).state_dict().items()}
    return {"state_dict": state, "metrics": row}


def _validate_and_save(cfg: TrainConfig, dist: Dist, out: Path, run: _Run, val_dl, use_amp) -> dict:
    """Rank 0: validate, write last.pt and (on a new best val ADE, or without val) best.pt."""
    if not dist.is_main:
        return {}
    metrics = {}
    if val_dl is not None:
        metrics = evaluate(_unwrap(run.model), val_dl, dist.device, amp=use_amp)
    ade = metrics.get("val_ade", math.inf)
    improved = val_dl is None or ade < run.best_val_ade
    if val_dl is not None and improved:
        run.best_val_ade = ade
    _save(out / "last.pt", run, cfg)
    if improved:
        _save(out / "best.pt", run, cfg)
    return metrics


# ----------------------------------------------------------------------------- CLI


def _seeds(flag: str):
    """argparse type: one seed list (sim.cli.parse_seeds: "8 9", 8,9, 8..9) as a tuple."""
    def parse(text: str) -> tuple[int, ...]:
        try:
            return tuple(parse_seeds([text], flag=flag))
        except SeedListError as e:
            raise argparse.ArgumentTypeError(str(e)) from None
    return parse


def _field_option(p: argparse.ArgumentParser, f: dataclasses.Field, typ, base) -> None:
    """Add the option of TrainConfig field `f` (annotation `typ`); `base` gives the default
    (None: the field's default, and a field without one is a required option)."""
    kw = dict(f.metadata["argparse"])
    flag = kw.pop("flag", "--" + f.name.replace("_", "-"))
    if typ is not bool and "choices" not in kw:
        kw.setdefault("metavar", flag[2:].upper().replace("-", "_"))
    default = getattr(base, f.name) if base is not None else f.default
    if default is dataclasses.MISSING:
        kw["required"] = True
    else:
        kw["default"] = default
    args = typing.get_args(typ)
    if typ is bool:
        kw["action"] = "store_true"
    elif typing.get_origin(typ) is tuple and args[0] is int:
        kw["type"] = _seeds(flag)
    elif typing.get_origin(typ) is tuple:
        kw.update(nargs="*", type=args[0])
    else:
        kw["type"] = next((a for a in args if a is not type(None)), typ)
    p.add_argument(flag, dest=f.name, help=f.metadata["help"], **kw)


def build_parser(base: TrainConfig | None = None) -> argparse.ArgumentParser:
    """The CLI: one option per TrainConfig field (defaults from `base`, e.g. a --config file,
    else the field defaults), then the options of the run itself."""
    p = argparse.ArgumentParser(prog="python -m predictor.train", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    hints = typing.get_type_hints(TrainConfig)
    for f in dataclasses.fields(TrainConfig):
        _field_option(p, f, hints[f.name], base)
    p.add_argument("--config", type=Path, default=None,
                   help="TrainConfig JSON (run.json's 'config'); options given as well override it")
    p.add_argument("--resume", action="store_true", help="continue exactly from OUT/last.pt")
    p.add_argument("--device", default=None, choices=["cpu", "cuda"], help="default: cuda if available")
    p.add_argument("--no-progress", action="store_true", help="no tqdm bar")
    return p


def config_from_args(a: argparse.Namespace) -> TrainConfig:
    """The TrainConfig of parsed options (every field is one option)."""
    return TrainConfig(**{f.name: tuple(v) if isinstance(v := getattr(a, f.name), list) else v
                          for f in dataclasses.fields(TrainConfig)})


def load_config(path: Path) -> TrainConfig:
    """TrainConfig from a JSON file (`as_json`); raises TrainError naming the file."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise TrainError(f"--config {path}: {e}") from None
    try:
        return TrainConfig.from_json(doc)
    except TrainError as e:
        raise TrainError(f"--config {path}: {e}") from None


def _parse(argv) -> tuple[argparse.ArgumentParser, argparse.Namespace]:
    """Parse argv; with --config FILE the file's config gives the defaults of every option."""
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--config", type=Path, default=None)
    known, _ = pre.parse_known_args(argv)
    base = None
    if known.config is not None:
        try:
            base = load_config(known.config)
        except TrainError as e:
            build_parser().exit(2, f"predictor.train: error: {e}\n")
    parser = build_parser(base)
    return parser, parser.parse_args(argv)


def main(argv=None) -> int:
    parser, a = _parse(argv)
    try:
        cfg = config_from_args(a)
        result = train(cfg, resume=a.resume, device=a.device, progress=not a.no_progress)
    except (TrainError, ShardError, CheckpointError, OSError) as e:
        parser.exit(2, f"predictor.train: error: {e}\n")
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
    m = result["metrics"]
    if m.get("val_ade") is not None:
        print(f"val ADE {m['val_ade']:.3f} m (CV {m['cv_ade']:.3f} m) on {m['val_samples']} samples")
    return 0


if __name__ == "__main__":
    sys.exit(main())
