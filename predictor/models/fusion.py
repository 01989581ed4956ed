"""Fusion of the auxiliary actor-state vector with the raster CNN (Chou et al. 2020, Fig. 3),
and `MotionModel`, the (raster, state) -> trajectory network that every architecture shares.

concat fusion:  raster -> backbone -> pooled features (B, F) ++ state (B, D)
                -> FC(F + D, W) -> ReLU -> FC(W, 2 * horizon) -> (B, horizon, 2)
                (W = 4096 in the paper form, 512 in the legacy form)
spatial fusion: state -> FC(D, C*H*W) -> reshape (B, C, H, W) -> ReLU -> Conv 1x1 (C -> C)
                -> ADDED to the output of FMNet block stage 3 (C, H, W = 32, 19, 19 at a 300 px input;
                derived from input_size) -> the rest of FMNet -> pooled (B, 640)
                -> paper form: FC(640, 2 * horizon); legacy form: FC(640, 512) -> ReLU ->
                FC(512, 2 * horizon) -> (B, horizon, 2)
Only FMNet exposes its stage-3 output, so spatial fusion is defined for it alone.

Head forms (`head_form`, predictor.models.heads): "paper" (the default) follows the paper's
description of the two fusions: concat fusion adds one large FC hidden layer, W = 4096, after
joining the flattened CNN output with the state; spatial fusion has no hidden FC layer at all
(`python -m metrics.architecture` measures what each head costs). "Flattened CNN output" is
read as the backbone's feature vector (FMNet: its 1 x 1 x 640 global average pool, flattened;
the torchvision backbones: what their classifier took): the paper's own example layer,
1024 x 4096 = 4M parameters, takes a 1024-wide vector, a pooled output (MobileNet's 1024
channels); flattening FMNet's 10 x 10 x 640 map instead would make that layer
64,009 x 4096 = 262M parameters, ~470x the backbone. "legacy" (W = 512 for both fusions) is what models/fmnet_pedestrian and every
checkpoint without a "head_form" key were trained with.

Learned colours: with in_channels != 3 a linear 1x1 conv (in_channels -> 3, no bias) maps the raster
to three channels in front of any backbone.

Output: (B, horizon, 2) float32 positions in the actor frame, metres (x forward, y left). With
an MTP head (modes > 1) and / or a spread head (predictor.models.heads) `forward` gives the most
likely mode, `forward_modes` all of them with their logits and spreads.
"""

from __future__ import annotations

import torch
from torch import nn

from predictor.models.heads import (HEAD_FORMS, HEAD_HIDDEN, SPREADS, ModalOutput, TrajectoryHead,
                                    head_hidden, make_head)

__all__ = [
    "HEAD_HIDDEN",
    "HEAD_FORMS",
    "ModalOutput",
    "FUSIONS",
    "TrajectoryHead",
    "SpatialStateFusion",
    "MotionModel",
]

FUSIONS = ("concat", "spatial")


class SpatialStateFusion(nn.Module):
    """state (B, D) -> FC -> reshape (B, C, H, W) -> ReLU -> 1x1 conv: the map added to FMNet stage 3."""

    def __init__(self, state_dim: int, shape_chw: tuple[int, int, int]) -> None:
        super().__init__()
        self.shape_chw = tuple(int(v) for v in shape_chw)
        c, h, w = self.shape_chw
        self.fc = nn.Linear(state_dim, c * h * w)
        self.conv = nn.Conv2d(c, c, 1, bias=True)

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        c, h, w = self.shape_chw
        x = self.fc(state).view(-1, c, h, w)  # (B, C, H, W)
        return self.conv(torch.relu(x))  # (B, C, H, W)


class MotionModel(nn.Module):
    """Raster CNN + state fusion -> (B, horizon, 2) actor-frame metres.

    forward(raster: (B, in_channels, n, n) float32 in [0, 1], state: (B, state_dim) float32).
    Attributes: arch, fusion (`concat` | `spatial`), head_form (`paper` | `legacy`), modes (M),
    spread (`none` | `laplace` | `gaussian`), input_adapter (1x1 conv or Identity), backbone, spatial (SpatialStateFusion or
    None), head. `config()` is the build_model kwargs (the head included: checkpoints record it).
    Raises ValueError for an unknown fusion or head form, or spatial fusion on a backbone without
    `stage_shape`.
    """

    def __init__(
        self,
        backbone: nn.Module,
        *,
        arch: str,
        fusion: str,
        in_channels: int,
        state_dim: int,
        horizon: int,
        input_size: int,
        modes: int = 1,
        spread: str = "none",
        head_form: str = "paper",
    ) -> None:
        super().__init__()
        if modes < 1 or spread not in SPREADS:
            raise ValueError(f"modes {modes} must be >= 1 and spread {spread!r} one of "
                             f"{', '.join(SPREADS)}")
        self.modes, self.spread = int(modes), spread
        if fusion not in FUSIONS:
            raise ValueError(f"unknown fusion {fusion!r} (valid: {', '.join(FUSIONS)})")
        self.arch, self.fusion = arch, fusion
        hidden = head_hidden(fusion, head_form)  # raises for an unknown head form
        self.head_form = head_form
        self.in_channels, self.state_dim = in_channels, state_dim
        self.horizon, self.input_size = horizon, input_size
        self.input_adapter = (
            nn.Conv2d(in_channels, 3, 1, bias=False) if in_channels != 3 else nn.Identity()
        )
        self.backbone = backbone
        num_features = int(backbone.num_features)
        if fusion == "spatial":
            if not hasattr(backbone, "stage_shape"):
                raise ValueError(f"spatial fusion is only defined for fmnet, not {arch!r}")
            self.spatial = SpatialStateFusion(state_dim, backbone.stage_shape(3, input_size))
            self.head = make_head(num_features, horizon, modes=modes, spread_kind=spread,
                                  hidden=hidden)
        else:
            self.spatial = None
            self.head = make_head(num_features + state_dim, horizon, modes=modes,
                                  spread_kind=spread, hidden=hidden)

    @property
    def is_modal(self) -> bool:
        """True for an MTP head (modes > 1) or a spread head: trained with `mtp_loss`."""
        return self.modes > 1 or self.spread != "none"

    def config(self) -> dict:
        """Everything needed to rebuild this model: `build_model(**model.config())`."""
        return {
            "arch": self.arch,
            "fusion": self.fusion,
            "in_channels": self.in_channels,
            "state_dim": self.state_dim,
            "horizon": self.horizon,
            "input_size": self.input_size,
            "modes": self.modes,
            "spread": self.spread,
            "head_form": self.head_form,
        }

    def fusion_modules(self) -> list[nn.Module]:
        """The fusion layers (head, and the spatial state branch), excluded from Table I params."""
        return [m for m in (self.spatial, self.head) if m is not None]

    def forward_features(self, raster: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        """(B, C, n, n), (B, D) -> fused features (B, F + D) for concat, (B, F) for spatial."""
        x = self.input_adapter(raster)  # (B, 3, n, n)
        if self.spatial is not None:
            fmap = self.backbone.forward_features(x, stage3_add=self.spatial(state))
            return self.backbone.forward_head(fmap)  # (B, F)
        return torch.cat([self.backbone(x), state], dim=1)  # (B, F + D)

    def forward_head(self, features: torch.Tensor) -> torch.Tensor:
        return self.head(features)  # (B, horizon, 2)

    def forward(self, raster: torch.Tensor, state: torch.Tensor, *, modes: bool = False):
        """(B, horizon, 2): the trajectory, or the most likely mode of a multimodal head; with
        modes=True the `forward_modes` output (so a DDP wrapper can be called for it)."""
        features = self.forward_features(raster, state)
        return self.head.forward_modes(features) if modes else self.forward_head(features)

    def plain(self) -> nn.Module:
        """This model as a module whose forward is just (raster, state) -> (B, horizon, 2), with no
        keyword flag: what tracers and exporters (torch.fx, torch.onnx) take."""
        return PlainForward(self)

    def forward_modes(self, raster: torch.Tensor, state: torch.Tensor) -> ModalOutput:
        """All modes: ModalOutput(xy (B, M, H, 2), logits (B, M), spread (B, M, H) or None)."""
        return self.head.forward_modes(self.forward_features(raster, state))


class PlainForward(nn.Module):
    """`MotionModel.plain()`: forward(raster, state) -> the trajectory (the most likely mode)."""

    def __init__(self, model: MotionModel):
        super().__init__()
        self.model = model
        self.train(model.training)  # a fresh Module is in training mode: mirror the model's

    def forward(self, raster: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        return self.model.forward_head(self.model.forward_features(raster, state))
