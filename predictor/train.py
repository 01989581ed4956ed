"""Train a raster motion-prediction model (FMNet or a torchvision backbone) on dataset shards.

    python -m predictor.train --data DIR --actor-type pedestrian --arch fmnet --fusion spatial \
        --raster paper --out runs/ped_fmnet --val-seeds 8 --test-seeds 9

Defaults follow the paper: Adam, lr 1e-4 decayed by 0.9 every 20,000 iterations (StepLR stepped per
iteration), batch 64. The loss is the masked average displacement error (metres) over the 60-step
horizon. The fusion head is the paper's (`--head-form paper`; `legacy` = the 512-wide head of the
shipped models/fmnet_pedestrian), recorded in the checkpoint config. A run directory holds run.json (config, splits, git revision), metrics.jsonl, loss_curve.png,
last.pt and best.pt (lowest val ADE). `--resume` continues from last.pt exactly: model, optimizer,
scheduler, grad scaler, iteration, torch RNG and the position in the seeded sample order. DDP runs
under torchrun (env RANK / WORLD_SIZE; nccl on cuda, gloo on cpu); only rank 0 writes.

Every `TrainConfig` field is one option (derived from the dataclass; help in field metadata);
`--config FILE` reads a whole TrainConfig JSON (`TrainConfig.as_json`, as `metrics.study.run` passes
each run), and options given as well override it. The config and its options live in
predictor/train_config.py, the torchrun plumbing in predictor/distributed.py.

The run folder, its checkpoints and the checks of an exact resume live in predictor/train_run.py;
`--precision bf16` / `--channels-last` in predictor/train_speed.py; the plateau verdict written
into run.json at the end ("plateau": plateaued true/false with its numbers) and
`--lr-decays-per-run` in predictor/plateau.py; the curve plots in predictor/train_curves.py.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

from predictor.data import (STATE_DIM, RasterSampleDataset, ResumableBatchSampler,
                            batch_to_device, constant_velocity_actor)
from predictor.distributed import Dist, mean_over_ranks, setup_distributed
from predictor.models.checkpoint import CheckpointError
from predictor.models.losses import ade_loss, mtp_loss
from predictor.plateau import lr_step_size, record_plateau
from predictor.train_config import (TrainConfig, TrainError, config_from_args, config_parser,
                                    load_config)
from sim.dataset import ShardError, Splits, split_shards
from predictor.train_run import (TrainRun, check_resume, claim_run_dir, init_weights,
                                 load_run_checkpoint, save_run, truncate_metrics, unwrap,
                                 write_run_json)
from predictor.train_curves import plot_loss_curve
from predictor.train_speed import autocast, prepare_batch, prepare_model
from sim.common.outputs import OutputError
from sim.types import HORIZON, ActorType

__all__ = ["TrainConfig", "TrainError", "Dist", "build_parser", "config_from_args", "load_config",
           "train", "evaluate", "main"]


def raster_config_for(cfg: TrainConfig):
    """The run's predictor.raster config: the preset, rescaled to raster_size keeping 60 m of view."""
    from predictor.raster import training_config

    try:
        return training_config(cfg.raster, cfg.raster_size, min_box_px=cfg.raster_min_box_px,
                               min_tl_px=cfg.raster_min_tl_px)
    except (KeyError, ValueError) as e:
        raise TrainError(f"--raster: {e}") from None


def make_splits(cfg: TrainConfig) -> Splits:
    """Seed / scenario splits of the shards under cfg.data_dir; raises TrainError if unusable,
    also when a --val-seeds seed has no shard (outside the test split)."""
    from sim.dataset import list_shards, shard_meta

    if not Path(cfg.data_dir).is_dir():
        raise TrainError(f"--data: {cfg.data_dir} is not a directory")
    shards = list_shards(cfg.data_dir)
    if not shards:
        raise TrainError(f"--data: no shards under {cfg.data_dir}")
    try:
        splits = split_shards(shards, cfg.val_seeds, cfg.test_seeds, cfg.test_scenarios)
    except ValueError as e:
        raise TrainError(f"--data {cfg.data_dir}: {e}") from None
    found = {int(shard_meta(p)["seed"]) for p in splits.val}
    missing = sorted(set(cfg.val_seeds) - found)
    if missing:  # a typo must not silently train without validation
        seeds = sorted({int(shard_meta(p)["seed"]) for p in shards})
        raise TrainError(f"--val-seeds: no shard under {cfg.data_dir} outside the test split has "
                         f"seed {', '.join(map(str, missing))} (shard seeds: "
                         f"{', '.join(map(str, seeds))})")
    return splits


def build_run_model(cfg: TrainConfig, raster_cfg, size_px: int) -> torch.nn.Module:
    """The run's model from the registry, with the raster's channel count and size."""
    from predictor.models import build_model
    from predictor.raster import num_channels

    try:
        return build_model(cfg.arch, fusion=cfg.fusion, in_channels=num_channels(raster_cfg),
                           state_dim=STATE_DIM, horizon=HORIZON, input_size=size_px,
                           modes=cfg.modes, spread=cfg.spread, head_form=cfg.head_form)
    except (KeyError, ValueError) as e:
        raise TrainError(f"--arch {cfg.arch} --fusion {cfg.fusion} --modes {cfg.modes} "
                         f"--spread {cfg.spread} --head-form {cfg.head_form}: {e}") from None


def _is_modal(model) -> bool:
    return unwrap(model).is_modal


@torch.no_grad()
def evaluate(model: torch.nn.Module, loader, device, *, amp: bool = False) -> dict:
    """ADE / FDE (m) of `model` (its most likely mode) and of constant velocity (tracked velocity,
    actor frame) on the loader's samples. Returns {"val_ade", "val_fde", "cv_ade", "cv_fde",
    "val_samples"}, and for a multimodal model also "val_min_ade" / "val_min_fde" (best of M
    modes per sample, point-weighted like val_ade)."""
    was_training = model.training
    model.eval()
    modal = _is_modal(model)
    acc = torch.zeros(8, dtype=torch.float64)  # ade model, ade cv, n, fde model, fde cv, n_final,
    for batch in loader:                        # min ade, min fde
        b = batch_to_device(batch, device)
        with torch.autocast(device_type=torch.device(device).type, enabled=amp):
            if modal:
                out = unwrap(model).forward_modes(b.raster, b.state)
                xy = out.xy.float()  # (B, M, 60, 2)
                pred = xy[torch.arange(xy.shape[0], device=xy.device), out.logits.argmax(dim=1)]
            else:
                pred = model(b.raster, b.state).float()  # (B, 60, 2)
        v = b.target_valid
        for k, p in enumerate((pred, constant_velocity_actor(b.state))):
            d = torch.linalg.vector_norm(p - b.target_xy_m, dim=-1)  # (B, 60)
            acc[k] += float((d * v).sum())
            acc[3 + k] += float((d[:, -1] * v[:, -1]).sum())
        if modal:
            d = torch.linalg.vector_norm(xy - torch.nan_to_num(b.target_xy_m)[:, None], dim=-1)
            d = d * v[:, None]  # (B, M, 60)
            acc[6] += float(d.sum(dim=2).min(dim=1).values.sum())
            acc[7] += float(d[:, :, -1].min(dim=1).values.sum())
        acc[2] += float(v.sum())
        acc[5] += float(v[:, -1].sum())
    model.train(was_training)
    n, nf = max(float(acc[2]), 1e-12), max(float(acc[5]), 1e-12)
    out = {"val_ade": float(acc[0]) / n, "val_fde": float(acc[3]) / nf,
           "cv_ade": float(acc[1]) / n, "cv_fde": float(acc[4]) / nf,
           "val_samples": len(loader.dataset)}
    if modal:
        out.update(val_min_ade=float(acc[6]) / n, val_min_fde=float(acc[7]) / nf)
    return out


# ----------------------------------------------------------------------------- training

def _datasets(cfg: TrainConfig, splits: Splits, raster_cfg, progress: bool = True):
    """Train / val datasets: rasterized on the fly, or read from --raster-cache (built first
    where rows are missing; the same samples and bytes either way)."""
    atype = ActorType.from_label(cfg.actor_type)

    def make(shards, max_samples, split):
        try:
            if cfg.raster_cache:
                from predictor.raster_cache import CacheError, cached_dataset

                try:
                    return cached_dataset(cfg.raster_cache, shards, atype, raster_cfg,
                                          stride=cfg.stride, max_samples=max_samples,
                                          seed=cfg.seed, progress=progress)
                except (CacheError, OSError) as e:
                    raise TrainError(f"--raster-cache {cfg.raster_cache}: {e}") from None
            return RasterSampleDataset(shards, atype, raster_cfg, stride=cfg.stride,
                                       max_samples=max_samples, seed=cfg.seed)
        except ValueError as e:
            raise TrainError(f"--data {cfg.data_dir} ({split} split): {e}") from None

    train_ds = make(splits.train, cfg.max_samples, "train")
    val_ds = make(splits.val, cfg.val_max_samples, "val") if splits.val else None
    return train_ds, val_ds


def _setup(cfg: TrainConfig, dist: Dist, resume: bool, progress: bool = True):
    out = Path(cfg.out_dir)
    if resume and not (out / "last.pt").is_file():
        raise TrainError(f"--resume: {out / 'last.pt'} not found")
    if not resume and (out / "last.pt").exists():
        raise TrainError(f"--out: {out} already holds a run (use --resume or a new --out)")
    if resume:
        check_resume(out / "run.json", cfg)
    splits = make_splits(cfg)
    raster_cfg = raster_config_for(cfg)
    train_ds, val_ds = _datasets(cfg, splits, raster_cfg, progress and dist.is_main)
    size_px = int(raster_cfg.size_px)
    torch.manual_seed(cfg.seed)
    model = prepare_model(build_run_model(cfg, raster_cfg, size_px).to(dist.device),
                          channels_last=cfg.channels_last)
    if cfg.init and not resume:
        init_weights(model, cfg)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    step = lr_step_size(cfg.iterations, cfg.lr_decay_every, cfg.lr_decays_per_run)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=step, gamma=cfg.lr_decay)
    use_amp = cfg.amp and dist.device.startswith("cuda")
    if dist.is_main and cfg.amp and not use_amp:
        print("predictor.train: note: --amp needs cuda; training in float32", file=sys.stderr)
    if dist.is_main and val_ds is None:
        print("predictor.train: note: no val shards (--val-seeds): no validation, best.pt = last.pt",
              file=sys.stderr)
    run = TrainRun(model, opt, sched, torch.amp.GradScaler("cuda", enabled=use_amp))
    if resume:
        ckpt = load_run_checkpoint(out / "last.pt", "--resume")
        model.load_state_dict(ckpt.model.state_dict())
        run.restore(ckpt.extra["train_state"], ckpt.optimizer_state)
    if dist.world_size > 1:
        run.model = torch.nn.parallel.DistributedDataParallel(
            model, device_ids=[int(dist.device.split(":")[1])] if dist.device.startswith("cuda") else None)
    if dist.is_main:
        out.mkdir(parents=True, exist_ok=True)
        truncate_metrics(out / "metrics.jsonl", run.iteration)  # a fresh run starts a fresh log
        write_run_json(out, cfg, splits, raster_cfg, size_px, run.model, dist,
                       {"train": len(train_ds), **({"val": len(val_ds)} if val_ds else {})})
    return out, run, train_ds, val_ds, use_amp


def _loaders(cfg: TrainConfig, dist: Dist, run: TrainRun, train_ds, val_ds):
    try:
        sampler = ResumableBatchSampler(len(train_ds), cfg.batch, rank=dist.rank,
                                        world_size=dist.world_size, seed=cfg.seed,
                                        start_batch=run.iteration)
    except ValueError as e:
        raise TrainError(f"--batch {cfg.batch}: {e}") from None
    pin = dist.device.startswith("cuda")
    # Each loader gets its own generator: a loader draws its workers' base seed when an iterator
    # starts, and from the global RNG that draw would shift the stream at every resume.
    train_dl = DataLoader(train_ds, batch_sampler=sampler, num_workers=cfg.workers, pin_memory=pin,
                          generator=torch.Generator().manual_seed(cfg.seed))
    val_dl = None
    if val_ds is not None and dist.is_main:
        val_dl = DataLoader(val_ds, batch_size=cfg.batch, shuffle=False, num_workers=cfg.workers,
                            pin_memory=pin, persistent_workers=cfg.workers > 0,
                            generator=torch.Generator().manual_seed(cfg.seed + 1))
    return train_dl, val_dl


def _loss(run: TrainRun, b, cfg: TrainConfig, use_amp: bool, device: str) -> torch.Tensor:
    """The paper's masked ADE, or for an MTP / spread head `mtp_loss` (best-matching mode's
    ADE or NLL + mode_loss_weight x its classification)."""
    with autocast(device, precision=cfg.precision, amp=use_amp):
        if not _is_modal(run.model):
            pred = run.model(b.raster, b.state)  # (B, 60, 2)
        else:
            out = run.model(b.raster, b.state, modes=True)  # through DDP's forward too
    if not _is_modal(run.model):
        return ade_loss(pred.float(), b.target_xy_m, b.target_valid)
    spread = out.spread.float() if out.spread is not None else None
    return mtp_loss(out.xy.float(), out.logits.float(), b.target_xy_m, b.target_valid,
                    spread=spread, spread_kind=cfg.spread,
                    class_weight=cfg.mode_loss_weight, relax=cfg.mode_relax)["loss"]


def _step(run: TrainRun, batch, device: str, use_amp: bool, cfg: TrainConfig) -> torch.Tensor:
    b = prepare_batch(batch_to_device(batch, device), channels_last=cfg.channels_last)
    loss = _loss(run, b, cfg, use_amp, device)
    run.opt.zero_grad(set_to_none=True)
    run.scaler.scale(loss).backward()
    run.scaler.step(run.opt)
    run.scaler.update()
    run.sched.step()
    return loss.detach()


def train(cfg: TrainConfig, *, resume: bool = False, device: str | None = None,
          progress: bool = True) -> dict:
    """Run (or resume) training as configured; returns this process's final model state_dict
    (CPU tensors) and the last metrics row: {"state_dict", "metrics"}. Raises TrainError on bad
    input. Under torchrun every rank calls this; only rank 0 writes the run directory."""
    from tqdm import tqdm

    dist = setup_distributed(device)
    out, run, train_ds, val_ds, use_amp = _setup(cfg, dist, resume, progress)
    train_dl, val_dl = _loaders(cfg, dist, run, train_ds, val_ds)
    bar = tqdm(total=cfg.iterations, initial=run.iteration, disable=not (progress and dist.is_main),
               desc=f"train {cfg.arch}", dynamic_ncols=True)
    loss_sum, loss_n, t_log, row = torch.zeros((), device=dist.device), 0, time.perf_counter(), {}
    t_start, elapsed0 = time.perf_counter(), run.elapsed_s
    batches = iter(train_dl)
    while run.iteration < cfg.iterations:
        loss = _step(run, next(batches), dist.device, use_amp, cfg)
        run.iteration += 1
        loss_sum, loss_n = loss_sum + loss, loss_n + 1  # stays on the device: no per-step sync
        bar.update(1)
        is_val = run.iteration % cfg.val_every == 0 or run.iteration == cfg.iterations
        if run.iteration % cfg.log_every == 0 or is_val:
            now = time.perf_counter()
            run.elapsed_s = elapsed0 + now - t_start
            row = {"iteration": run.iteration, "loss": mean_over_ranks(loss_sum / loss_n, dist),
                   "lr": run.sched.get_last_lr()[0], "elapsed_s": round(run.elapsed_s, 3),
                   "samples_per_s": loss_n * cfg.batch * dist.world_size / max(now - t_log, 1e-9)}
            loss_sum, loss_n = torch.zeros((), device=dist.device), 0
            if is_val:
                row.update(_validate_and_save(cfg, dist, out, run, val_dl, use_amp))
            if dist.is_main:
                with open(out / "metrics.jsonl", "a") as f:
                    f.write(json.dumps(row) + "\n")
                bar.set_postfix(loss=f"{row['loss']:.3f}", samples_s=f"{row['samples_per_s']:.0f}",
                                **({"val_ade": f"{row['val_ade']:.3f}"} if row.get("val_ade") else {}))
            if is_val and dist.is_main:
                plot_loss_curve(out / "metrics.jsonl", out / "loss_curve.png")
            t_log = time.perf_counter()  # throughput excludes validation and logging
    bar.close()
    del batches
    if dist.is_main and (out / "metrics.jsonl").is_file():
        row["plateau"] = record_plateau(out, iterations=cfg.iterations).as_json()
    if dist.world_size > 1:
        torch.distributed.barrier()
    state = {k: v.detach().cpu().clone() for k, v in unwrap(run.model).state_dict().items()}
    return {"state_dict": state, "metrics": row}


def _validate_and_save(cfg: TrainConfig, dist: Dist, out: Path, run: TrainRun, val_dl, use_amp) -> dict:
    """Rank 0: validate, write last.pt and (on a new best val ADE, or without val) best.pt."""
    if not dist.is_main:
        return {}
    metrics = {}
    if val_dl is not None:
        metrics = evaluate(unwrap(run.model), val_dl, dist.device, amp=use_amp)
    ade = metrics.get("val_ade", math.inf)
    improved = val_dl is None or ade < run.best_val_ade
    if val_dl is not None and improved:
        run.best_val_ade = ade
    save_run(out / "last.pt", run, cfg)
    if improved:
        save_run(out / "best.pt", run, cfg)
    return metrics


# ----------------------------------------------------------------------------- CLI


def build_parser(base: TrainConfig | None = None) -> argparse.ArgumentParser:
    """The CLI (`predictor.train_config.config_parser`) with this module's summary as its help."""
    return config_parser(base, prog="python -m predictor.train",
                         description=__doc__.split("\n\n")[0])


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
        claim_run_dir(Path(cfg.out_dir), resume=a.resume, overwrite=a.overwrite)
        result = train(cfg, resume=a.resume, device=a.device, progress=not a.no_progress)
    except (TrainError, ShardError, CheckpointError, OutputError, OSError) as e:
        parser.exit(2, f"predictor.train: error: {e}\n")
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
    m = result["metrics"]
    if m.get("val_ade") is not None:
        print(f"val ADE {m['val_ade']:.3f} m (CV {m['cv_ade']:.3f} m) on {m['val_samples']} samples")
    if m.get("plateau"):
        print(f"plateaued: {str(m['plateau']['plateaued']).lower()} ({m['plateau']['reason']})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
