"""Trajectory losses: the masked ADE of the paper, and for multimodal heads the MTP loss with
the per-point negative log-likelihood of a spread head."""

from __future__ import annotations

import math

import torch

__all__ = ["ade_loss", "mtp_loss", "point_nll"]


def ade_loss(
    pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """Average displacement error: the mean Euclidean distance (metres) between predicted and
    ground-truth points, over all (sample, step) pairs where `mask` is True.

    pred, target: (B, H, 2) float; mask: (B, H) bool or None (all valid). Masked-out targets may hold
    NaN. Returns a 0-d tensor; 0 (with a gradient path) when no point is valid. Raises ValueError
    on mismatched shapes.
    """
    if pred.shape != target.shape or pred.ndim != 3 or pred.shape[-1] != 2:
        raise ValueError(f"ade_loss: pred {tuple(pred.shape)} and target {tuple(target.shape)} must be (B, H, 2)")
    if mask is None:
        return torch.linalg.vector_norm(pred - target, dim=-1).mean()
    if mask.shape != pred.shape[:2]:
        raise ValueError(f"ade_loss: mask {tuple(mask.shape)} must be {tuple(pred.shape[:2])}")
    mask = mask.to(torch.bool)
    diff = torch.where(mask[..., None], pred - torch.nan_to_num(target), torch.zeros_like(pred))
    dist = torch.linalg.vector_norm(diff, dim=-1)  # (B, H)
    return dist.sum() / mask.sum().clamp_min(1)


def _masked_mean_per_sample(values: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
    """(B, M, H) -> (B, M): the mean over the valid steps (mask (B, H)); 0 where none is."""
    if mask is None:
        return values.mean(dim=-1)
    m = mask.to(values.dtype)[:, None, :]  # (B, 1, H)
    return (values * m).sum(dim=-1) / m.sum(dim=-1).clamp_min(1.0)


def point_nll(dist_m: torch.Tensor, spread_m: torch.Tensor, kind: str) -> torch.Tensor:
    """Negative log density of 2-D points at distance dist_m from their mean, elementwise:
    isotropic Gaussian log(2 pi s^2) + d^2 / (2 s^2), or radial Laplace log(2 pi b^2) + d / b
    (`sim.types.MultiModal`). Raises ValueError for another kind."""
    two_pi = 2.0 * math.pi
    if kind == "gaussian":
        return torch.log(two_pi * spread_m ** 2) + dist_m ** 2 / (2.0 * spread_m ** 2)
    if kind == "laplace":
        return torch.log(two_pi * spread_m ** 2) + dist_m / spread_m
    raise ValueError(f"point_nll: unknown spread kind {kind!r} (valid: gaussian, laplace)")


def mtp_loss(xy: torch.Tensor, logits: torch.Tensor, target: torch.Tensor,
             mask: torch.Tensor | None = None, *, spread: torch.Tensor | None = None,
             spread_kind: str = "none", class_weight: float = 1.0,
             relax: float = 0.0) -> dict[str, torch.Tensor]:
    """The MTP loss (Cui et al. 2019): regression on the best-matching mode plus the
    classification of that mode.

    xy: (B, M, H, 2) modes; logits: (B, M); target: (B, H, 2) (NaN allowed where masked);
    mask: (B, H) bool or None; spread: (B, M, H) or None. The best-matching mode of a sample is
    the one of lowest masked ADE to the target (chosen without gradient). Regression: that mode's
    masked ADE, or with a spread its mean per-point NLL (`point_nll`); classification: the
    cross-entropy of the logits against that mode (0 for M = 1). `relax` in [0, 1) is the
    relaxed winner-takes-all of Rupprecht et al. 2017: the regression is (1 - relax) x the best
    mode's term + relax x the mean of the other modes' terms, so a mode that is never best still
    moves (and cannot stay dead: mode collapse); 0 is the plain MTP loss. Returns {"loss" = regression +
    class_weight * classification, "regression", "classification", "ade" (best mode, metres),
    "best" (B,) int64}. Raises ValueError on mismatched shapes.
    """
    if xy.ndim != 4 or xy.shape[-1] != 2 or target.shape != (xy.shape[0], *xy.shape[2:]):
        raise ValueError(f"mtp_loss: xy {tuple(xy.shape)} must be (B, M, H, 2) and target "
                         f"{tuple(target.shape)} (B, H, 2)")
    if logits.shape != xy.shape[:2]:
        raise ValueError(f"mtp_loss: logits {tuple(logits.shape)} must be {tuple(xy.shape[:2])}")
    tgt = torch.nan_to_num(target)[:, None]  # (B, 1, H, 2)
    dist = torch.linalg.vector_norm(xy - tgt, dim=-1)  # (B, M, H)
    if mask is not None:
        dist = torch.where(mask.to(torch.bool)[:, None, :], dist, torch.zeros_like(dist))
    ade_m = _masked_mean_per_sample(dist, mask)  # (B, M)
    best = ade_m.detach().argmin(dim=1)  # (B,)
    rows = torch.arange(xy.shape[0], device=xy.device)
    has = (mask.any(dim=1) if mask is not None else torch.ones_like(best, dtype=torch.bool))
    n = has.sum().clamp_min(1).to(xy.dtype)
    ade_best = (ade_m[rows, best] * has).sum() / n
    if not 0.0 <= relax < 1.0:
        raise ValueError(f"mtp_loss: relax {relax} must be in [0, 1)")
    if spread is not None:
        if spread.shape != dist.shape:
            raise ValueError(f"mtp_loss: spread {tuple(spread.shape)} must be {tuple(dist.shape)}")
        per_mode = _masked_mean_per_sample(point_nll(dist, spread, spread_kind), mask)  # (B, M)
    else:
        per_mode = ade_m
    term = per_mode[rows, best]  # (B,)
    m = xy.shape[1]
    if relax > 0.0 and m > 1:
        others = (per_mode.sum(dim=1) - term) / (m - 1)
        term = (1.0 - relax) * term + relax * others
    regression = (term * has).sum() / n
    if xy.shape[1] > 1:
        ce = torch.nn.functional.cross_entropy(logits, best, reduction="none")
        classification = (ce * has).sum() / n
    else:
        classification = regression.new_zeros(())
    return {"loss": regression + class_weight * classification, "regression": regression,
            "classification": classification, "ade": ade_best.detach(), "best": best}
