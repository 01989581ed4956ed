"""Output heads of a `MotionModel`: the unimodal trajectory head of the paper and the multimodal
MTP head (Cui et al. 2019, "Multimodal Trajectory Predictions for Autonomous Driving using Deep
Convolutional Networks") with an optional per-point spread (Djuric et al. 2020).

Every head is either two FC layers with a ReLU between them, or (hidden=None) one FC layer:

    TrajectoryHead      FC(F, W) -> ReLU -> FC(W, 2H)                    -> (B, H, 2)
                        or FC(F, 2H)                                      (hidden=None)
    MultiModalHead      FC(F, W) -> ReLU -> FC(W, M*2H [+ M] [+ M*H])    -> ModalOutput
                        or FC(F, M*2H [+ M] [+ M*H])                      (hidden=None)
                        M modes of H points, M mode logits (when M > 1), and M*H spreads
                        (softplus + SPREAD_FLOOR_M metres) when a spread kind is set

Head forms (`HEAD_FORMS`, `head_hidden`), the fusion layers as Chou et al. 2020 describe them:
    "paper"   concat fusion: the flattened (pooled) CNN output ++ state -> one large FC hidden
              layer of PAPER_CONCAT_HIDDEN = 4096 (the paper's example layer is 1024 x 4096)
              -> ReLU -> FC to the outputs. Spatial fusion: the state enters at block stage 3,
              and the pooled CNN output goes through ONE FC layer straight to the outputs (the
              paper: spatial fusion "removes the need for the additional fully-connected layer").
    "legacy"  the form this project shipped first: FC(F, 512) -> ReLU -> FC(512, outputs) for
              both fusions. The shipped models/fmnet_pedestrian is legacy, and so is every
              checkpoint whose config has no "head_form" key.

Two-layer heads keep the state_dict keys fc1 / fc2 (a legacy M = 1 head loads every old
checkpoint unchanged); the one-layer head's key is `fc`. Spreads are isotropic (see
`sim.types.MultiModal`), so they need no rotation from the actor frame to the world.
"""

from __future__ import annotations

from typing import NamedTuple

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["HEAD_HIDDEN", "HEAD_FORMS", "PAPER_CONCAT_HIDDEN", "SPREADS", "SPREAD_FLOOR_M",
           "ModalOutput", "TrajectoryHead", "MultiModalHead", "head_hidden", "make_head"]

HEAD_HIDDEN = 512  # width of the hidden FC layer of the legacy heads (both fusions)
PAPER_CONCAT_HIDDEN = 4096  # hidden width of the paper-form concat head (paper: 1024 x 4096)
HEAD_FORMS = ("paper", "legacy")  # "paper": build_model's default; "legacy": old checkpoints
SPREADS = ("none", "laplace", "gaussian")  # spread options; "none": no spread output
SPREAD_FLOOR_M = 0.01  # smallest spread a head can output (m): keeps the NLL finite


def head_hidden(fusion: str, head_form: str) -> int | None:
    """Hidden FC width of the head of `fusion` ("concat" | "spatial") in `head_form`; None means
    no hidden layer (one FC layer to the outputs: the paper's spatial fusion).
    Raises ValueError for an unknown head form."""
    if head_form not in HEAD_FORMS:
        raise ValueError(f"unknown head_form {head_form!r} (valid: {', '.join(HEAD_FORMS)})")
    if head_form == "legacy":
        return HEAD_HIDDEN
    return PAPER_CONCAT_HIDDEN if fusion == "concat" else None


class ModalOutput(NamedTuple):
    """xy: (B, M, H, 2) actor-frame metres; logits: (B, M) mode logits (zeros for M = 1);
    spread: (B, M, H) metres > 0, or None without a spread head."""

    xy: torch.Tensor
    logits: torch.Tensor
    spread: torch.Tensor | None


class _FC(nn.Module):
    """FC(in, hidden) -> ReLU -> FC(hidden, out) (keys fc1, fc2), or FC(in, out) (key fc) when
    hidden is None; (B, in) -> (B, out)."""

    def __init__(self, in_features: int, out_features: int, hidden: int | None) -> None:
        super().__init__()
        if hidden is not None and hidden < 1:
            raise ValueError(f"head hidden width must be >= 1 or None, got {hidden}")
        self.hidden = hidden
        if hidden is None:
            self.fc = nn.Linear(in_features, out_features)
        else:
            self.fc1 = nn.Linear(in_features, hidden)
            self.fc2 = nn.Linear(hidden, out_features)

    def _mlp(self, features: torch.Tensor) -> torch.Tensor:
        if self.hidden is None:
            return self.fc(features)
        return self.fc2(torch.relu(self.fc1(features)))


class TrajectoryHead(_FC):
    """FC(F, hidden) -> ReLU -> FC(hidden, 2 * horizon), or FC(F, 2 * horizon) for hidden=None;
    (B, in_features) -> (B, horizon, 2)."""

    modes, spread_kind = 1, "none"

    def __init__(self, in_features: int, horizon: int, *, hidden: int | None = HEAD_HIDDEN) -> None:
        super().__init__(in_features, 2 * horizon, hidden)
        self.horizon = horizon

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        out = self._mlp(features)  # (B, 2 * horizon)
        return out.view(-1, self.horizon, 2)  # (B, horizon, 2)

    def forward_modes(self, features: torch.Tensor) -> ModalOutput:
        xy = self(features)[:, None]  # (B, 1, H, 2)
        return ModalOutput(xy, xy.new_zeros(xy.shape[0], 1), None)


class MultiModalHead(_FC):
    """M modes + mode logits (+ per-point spreads) from pooled features.

    modes: M >= 1; spread_kind: one of SPREADS; hidden: hidden FC width or None (one FC layer).
    forward(features) -> the most likely mode (B, H, 2) (what a unimodal caller wants);
    forward_modes(features) -> ModalOutput.
    Raises ValueError for M < 1, an unknown spread kind or hidden < 1.
    """

    def __init__(self, in_features: int, horizon: int, *, modes: int, spread_kind: str = "none",
                 hidden: int | None = HEAD_HIDDEN) -> None:
        if modes < 1 or spread_kind not in SPREADS:
            raise ValueError(f"MultiModalHead: modes {modes} must be >= 1 and spread "
                             f"{spread_kind!r} one of {', '.join(SPREADS)}")
        n_xy, n_logits = modes * 2 * horizon, (modes if modes > 1 else 0)
        n_spread = modes * horizon if spread_kind != "none" else 0
        super().__init__(in_features, n_xy + n_logits + n_spread, hidden)
        self.horizon, self.modes, self.spread_kind = horizon, modes, spread_kind
        self._n_xy, self._n_logits = n_xy, n_logits

    def forward_modes(self, features: torch.Tensor) -> ModalOutput:
        out = self._mlp(features)  # (B, n_out)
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


def make_head(in_features: int, horizon: int, *, modes: int = 1, spread_kind: str = "none",
              hidden: int | None = HEAD_HIDDEN) -> nn.Module:
    """TrajectoryHead for M = 1 without spread, else a MultiModalHead; `hidden` as `head_hidden`
    gives it (None: one FC layer)."""
    if modes == 1 and spread_kind == "none":
        return TrajectoryHead(in_features, horizon, hidden=hidden)
    return MultiModalHead(in_features, horizon, modes=modes, spread_kind=spread_kind, hidden=hidden)
