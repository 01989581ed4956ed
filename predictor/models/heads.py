"""Output heads of a `MotionModel`: the unimodal trajectory head of the paper and the multimodal
MTP head (Cui et al. 2019, "Multimodal Trajectory Predictions for Autonomous Driving using Deep
Convolutional Networks") with an optional per-point spread (Djuric et al. 2020).

    TrajectoryHead      FC(F, 512) -> ReLU -> FC(512, 2H)                    -> (B, H, 2)
    MultiModalHead      FC(F, 512) -> ReLU -> FC(512, M*2H [+ M] [+ M*H])    -> ModalOutput
                        M modes of H points, M mode logits (when M > 1), and M*H spreads
                        (softplus + SPREAD_FLOOR_M metres) when a spread kind is set

A head of M = 1 without spread is the paper's TrajectoryHead (same layers, same state_dict keys),
so every old checkpoint loads unchanged. Spreads are isotropic (see `sim.types.MultiModal`), so
they need no rotation from the actor frame to the world.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["HEAD_HIDDEN", "SPREADS", "SPREAD_FLOOR_M", "ModalOutput", "TrajectoryHead",
           "MultiModalHead", "make_head"]

HEAD_HIDDEN = 512  # width of the hidden FC layer of every head
SPREADS = ("none", "laplace", "gaussian")  # spread options; "none": no spread output
SPREAD_FLOOR_M = 0.01  # smallest spread a head can output (m): keeps the NLL finite


class ModalOutput(NamedTuple):
    """xy: (B, M, H, 2) actor-frame metres; logits: (B, M) mode logits (zeros for M = 1);
    spread: (B, M, H) metres > 0, or None without a spread head."""

    xy: torch.Tensor
    logits: torch.Tensor
    spread: torch.Tensor | None


class TrajectoryHead(nn.Module):
    """FC(in_features, 512) -> ReLU -> FC(512, 2 * horizon); (B, in_features) -> (B, horizon, 2)."""

    modes, spread_kind = 1, "none"

    def __init__(self, in_features: int, horizon: int, *, hidden: int = HEAD_HIDDEN) -> None:
        super().__init__()
        self.horizon = horizon
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, 2 * horizon)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        out = self.fc2(torch.relu(self.fc1(features)))  # (B, 2 * horizon)
        return out.view(-1, self.horizon, 2)  # (B, horizon, 2)

    def forward_modes(self, features: torch.Tensor) -> ModalOutput:
        xy = self(features)[:, None]  # (B, 1, H, 2)
        return ModalOutput(xy, xy.new_zeros(xy.shape[0], 1), None)


class MultiModalHead(nn.Module):
    """M modes + mode logits (+ per-point spreads) from pooled features.

    modes: M >= 1; spread_kind: one of SPREADS. forward(features) -> the most likely mode
    (B, H, 2) (what a unimodal caller wants); forward_modes(features) -> ModalOutput.
    Raises ValueError for M < 1 or an unknown spread kind.
    """

    def __init__(self, in_features: int, horizon: int, *, modes: int, spread_kind: str = "none",
                 hidden: int = HEAD_HIDDEN) -> None:
        super().__init__()
        if modes < 1 or spread_kind not in SPREADS:
            raise ValueError(f"MultiModalHead: modes {modes} must be >= 1 and spread "
                             f"{spread_kind!r} one of {', '.join(SPREADS)}")
        self.horizon, self.modes, self.spread_kind = horizon, modes, spread_kind
        self._n_xy = modes * 2 * horizon
        self._n_logits = modes if modes > 1 else 0
        n_spread = modes * horizon if spread_kind != "none" else 0
        self.fc1 = nn.Linear(in_features, hidden)
        self.fc2 = nn.Linear(hidden, self._n_xy + self._n_logits + n_spread)

    def forward_modes(self, features: torch.Tensor) -> ModalOutput:
        out = self.fc2(torch.relu(self.fc1(features)))  # (B, n_out)
        b, m, h = out.shape[0], self.modes, self.horizon
        xy = out[:, :self._n_xy].reshape(b, m, h, 2)
        end = self._n_xy + self._n_logits
        logits = out[:, self._n_xy:end] if self._n_logits else out.new_zeros(b, 1)
        spread = None
        if self.spread_kind != "none":
            spread = F.softplus(out[:, end:].reshape(b, m, h)) + SPREAD_FLOOR_M
        return ModalOutput(xy, logits, spread)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        xy, logits, _ = self.forward_modes(features)
        best = logits.argmax(dim=1)  # (B,)
        return xy[torch.arange(xy.shape[0], device=xy.device), best]  # (B, H, 2)


def make_head(in_features: int, horizon: int, *, modes: int = 1,
              spread_kind: str = "none") -> nn.Module:
    """TrajectoryHead for M = 1 without spread (the paper's head), else a MultiModalHead."""
    if modes == 1 and spread_kind == "none":
        return TrajectoryHead(in_features, horizon)
    return MultiModalHead(in_features, horizon, modes=modes, spread_kind=spread_kind)
