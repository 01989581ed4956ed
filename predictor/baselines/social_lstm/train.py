"""Training and scoring of a Social-LSTM on windows: Adam on the target's NLL, optional
validation after every epoch with best-epoch selection and early stopping, a learning-rate
schedule, one progress bar over the windows of all epochs (windows / s); rollouts and ADE / FDE
of the targets.

Training mode. By default the loss is taken over the predicted steps of exactly the inference
rollout (observe with true inputs, then feed the mean back): the 10 Hz tracked history is noisy,
and a model trained only with true inputs (the paper's teacher forcing) learns to persist the last
noisy step (docs/social_lstm.md gives the numbers).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from predictor.baselines.social_lstm.config import THIRDS_DECAY, TrainConfig
from predictor.baselines.social_lstm.model import SocialLSTM, bivariate_nll
from predictor.baselines.social_lstm.windows import (Windows, batch_indices, check_finite,
                                                     score_windows)

__all__ = ["FitResult", "batch_loss", "train_windows", "rollout_windows", "evaluate_windows"]

PROGRESS_INTERVAL_S = 0.5  # the least time between two redraws of the progress bar


@dataclasses.dataclass(frozen=True)
class FitResult:
    """model: the trained SocialLSTM (eval mode; the best epoch's weights when selected);
    history: one dict per epoch run {epoch, nll, vel_mse, seconds, windows_per_s[, val_ade_m,
    val_fde_m, val_count][, lr]} (nll in nats, vel_mse in (m/s)^2, ADE / FDE in metres);
    best_epoch: the 1-based epoch whose weights the model holds; stopped_early: True when
    patience ran out; train_windows / val_windows: windows trained / validated on."""

    model: SocialLSTM
    history: list
    best_epoch: int
    stopped_early: bool
    train_windows: int = 0
    val_windows: int = 0


def batch_loss(model: SocialLSTM, xy: torch.Tensor, valid: torch.Tensor, teacher_forcing: bool):
    """(mean NLL, mean squared velocity error in (m/s)^2) of the target (column 0).

    Free running (default): observe obs_len frames, feed the mean back, score the pred_len
    predicted steps, exactly as at inference. Teacher forcing (the paper): true inputs throughout,
    score every step after the first whose truth is known.
    """
    obs = model.config.obs_len
    vel = model.velocities(xy, valid)[:, :, 0]  # (B, T, 2) truth into each frame
    both = valid[:, 1:, 0] & valid[:, :-1, 0]  # (B, T-1) truth known for the step into t+1
    if teacher_forcing:
        raw0 = model.teacher_forced(xy, valid)[:, :, 0]  # (B, T-1, 5)
        target, mask = vel[:, 1:], both.clone()
        mask[:, 0] = False  # the first output has seen no velocity yet
    else:
        raw0 = model(xy[:, :obs], valid[:, :obs])[0][:, :, 0]  # (B, P, 5)
        p = raw0.shape[1]
        target, mask = vel[:, obs:obs + p], both[:, obs - 1:obs - 1 + p]
    denom = mask.sum().clamp(min=1)
    nll = (bivariate_nll(raw0, target) * mask).sum() / denom
    mse = (((raw0[..., :2] - target) ** 2).sum(-1) * mask).sum() / denom
    return nll, mse


def _tensors(windows: Windows) -> tuple[torch.Tensor, torch.Tensor]:
    return torch.from_numpy(windows.xy_m.astype(np.float32)), torch.from_numpy(windows.valid)


def _scheduler(opt: torch.optim.Optimizer, settings: TrainConfig):
    if settings.lr_schedule == "cosine":
        return torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(settings.epochs - 1, 1),
                                                          eta_min=settings.lr / 100)
    if settings.lr_schedule == "plateau":
        return torch.optim.lr_scheduler.ReduceLROnPlateau(opt, factor=0.5, patience=2)
    if settings.lr_schedule == "thirds":
        return torch.optim.lr_scheduler.StepLR(opt, step_size=-(-settings.epochs // 3),
                                               gamma=THIRDS_DECAY)
    return None


def _epoch(model, opt, xy, valid, batches, n_agents, settings: TrainConfig, *, epoch: int,
           bar) -> dict:
    """One pass over `batches` of window indices, advancing `bar` by each batch's windows;
    {nll, vel_mse, seconds, windows_per_s} (means over batches). Raises ValueError when the
    loss is not finite."""
    model.train()
    start, sums = time.perf_counter(), np.zeros(2)
    for k, batch in enumerate(batches):
        idx = torch.from_numpy(batch)
        bx, bv = xy[idx], valid[idx]
        if settings.bucket:
            n = int(n_agents[batch].max())
            bx, bv = bx[:, :, :n], bv[:, :, :n]
        nll, mse = batch_loss(model, bx, bv, settings.teacher_forcing)
        opt.zero_grad()
        nll.backward()
        nn.utils.clip_grad_norm_(model.parameters(), settings.grad_clip)
        opt.step()
        loss = nll.item()
        if not np.isfinite(loss):
            raise ValueError(f"epoch {epoch}, batch {k + 1}: the training loss is {loss} (a lower "
                             f"lr, now {settings.lr:g}, may help)")
        sums += (loss, mse.item())
        bar.update(len(batch))
    seconds = time.perf_counter() - start
    return {"nll": float(sums[0] / len(batches)), "vel_mse": float(sums[1] / len(batches)),
            "seconds": seconds, "windows_per_s": float(sum(map(len, batches)) / max(seconds, 1e-9))}


class _BestEpoch:
    """The epoch with the lowest validation ADE so far, and its weights when kept."""

    def __init__(self, keep_weights: bool):
        self.keep_weights, self.epoch, self.ade_m, self.state = keep_weights, None, None, None

    def offer(self, model: SocialLSTM, log: dict) -> None:
        if self.epoch is None or log["val_ade_m"] < self.ade_m:
            self.epoch, self.ade_m = log["epoch"], log["val_ade_m"]
            if self.keep_weights:
                self.state = {k: v.detach().clone() for k, v in model.state_dict().items()}


def _validate_and_schedule(model, val, opt, sched, settings: TrainConfig, log: dict) -> None:
    """Add val_* scores (when `val`) and the epoch's lr (when scheduled) to `log`; step the
    schedule."""
    if val is not None:
        scores = evaluate_windows(model, val, bucket=settings.bucket)
        log.update({f"val_{k}": v for k, v in scores.items()})
    if sched is not None:
        log["lr"] = opt.param_groups[0]["lr"]
        if settings.lr_schedule == "plateau":
            sched.step(log["val_ade_m"])
        else:
            sched.step()


def train_windows(model: SocialLSTM, windows: Windows, settings: TrainConfig, *,
                  seed: int | None, val: Windows | None = None, progress: bool = False,
                  on_epoch=None) -> FitResult:
    """Train `model` in place on `windows` with `settings`; validation ADE / FDE on `val` after
    every epoch (for keep_best, patience and the plateau schedule).

    `on_epoch(log)` is called with each epoch's log (e.g. to write it). With progress=True one
    bar (stderr) counts the windows trained on, batch by batch, with windows / s and the epoch.
    Raises ValueError for no windows, a non-finite valid position in the windows, a non-finite
    loss (naming epoch and batch), or patience / plateau without validation windows.
    """
    if len(windows) == 0:
        raise ValueError("train_windows: no training windows")
    check_finite(windows, "train_windows: training windows")
    val = val if val is not None and len(val) > 0 else None
    if val is not None:
        check_finite(val, "train_windows: validation windows")
    if settings.needs_validation and val is None:
        raise ValueError("train_windows: patience and the plateau schedule need validation windows")
    rng = np.random.default_rng(seed)
    xy, valid = _tensors(windows)
    n_agents = windows.n_agents()
    opt = torch.optim.Adam(model.parameters(), lr=settings.lr)
    sched = _scheduler(opt, settings)
    history, best, stopped = [], _BestEpoch(settings.keep_best), False
    with tqdm(total=settings.epochs * len(windows), desc="training", unit="win",
              mininterval=PROGRESS_INTERVAL_S, disable=not progress) as bar:
        for epoch in range(1, settings.epochs + 1):
            bar.set_postfix_str(f"epoch {epoch}/{settings.epochs}", refresh=False)
            batches = batch_indices(n_agents, settings.batch_size, rng=rng, bucket=settings.bucket)
            log = {"epoch": epoch, **_epoch(model, opt, xy, valid, batches, n_agents, settings,
                                            epoch=epoch, bar=bar)}
            _validate_and_schedule(model, val, opt, sched, settings, log)
            history.append(log)
            if on_epoch is not None:
                on_epoch(log)
            bar.set_postfix_str(f"epoch {epoch}/{settings.epochs} " + " ".join(
                f"{k} {log[k]:.3f}" for k in ("nll", "val_ade_m") if k in log), refresh=False)
            if val is not None:
                best.offer(model, log)
            if settings.patience is not None and epoch - best.epoch >= settings.patience:
                stopped = True
                break
    if best.state is not None:
        model.load_state_dict(best.state)
    chosen = best.epoch if best.state is not None else len(history)
    return FitResult(model.eval(), history, chosen, stopped, len(windows),
                     0 if val is None else len(val))


@torch.no_grad()
def rollout_windows(model: SocialLSTM, windows: Windows, *, batch_size: int = 256,
                    bucket: bool = False) -> np.ndarray:
    """(B, pred_len, 2) float64 predicted target positions from the windows' observed frames.

    bucket=True runs windows of the same agent count together without their padding columns
    (same predictions up to float rounding, less work); False runs them as given, in order.
    """
    model.eval()
    obs = model.config.obs_len
    out = np.zeros((len(windows), model.config.pred_len, 2))
    n_agents = windows.n_agents()
    for idx in batch_indices(n_agents, batch_size, rng=None, bucket=bucket):
        xy, valid = _tensors(windows.take(idx))
        if bucket:
            n = int(n_agents[idx].max())
            xy, valid = xy[:, :, :n], valid[:, :, :n]
        out[idx] = model.rollout(xy[:, :obs], valid[:, :obs])[:, :, 0].double().numpy()
    return out


def evaluate_windows(model: SocialLSTM, windows: Windows, *, bucket: bool = False) -> dict:
    """{ade_m, fde_m, count} of the target over windows whose future is fully valid (NaN and 0
    when there is none)."""
    return score_windows(windows, rollout_windows(model, windows, bucket=bucket),
                         model.config.obs_len)
