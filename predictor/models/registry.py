"""Model registry: backbones by name, and `build_model`, the one way to construct a predictor net.

Names: "fmnet", "alexnet", "resnet18", "mobilenet_v2_0.5", "mnasnet_0.5". Registering a name twice
raises ValueError.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

from torch import nn

from predictor.models import backbones
from predictor.models.fmnet import fmnet
from predictor.models.fusion import FUSIONS, MotionModel

__all__ = ["ModelSpec", "register_model", "build_model", "list_models", "get_spec"]


@dataclasses.dataclass(frozen=True)
class ModelSpec:
    """A registered backbone: name, a zero-argument builder of the backbone module (3-channel
    input, forward -> (B, num_features)), and whether it supports spatial state fusion."""

    name: str
    build_backbone: Callable[[], nn.Module]
    spatial_fusion: bool = False


_REGISTRY: dict[str, ModelSpec] = {}


def register_model(name: str, *, spatial_fusion: bool = False):
    """Decorator registering a backbone builder under `name`; raises ValueError on a duplicate."""

    def decorator(fn: Callable[[], nn.Module]) -> Callable[[], nn.Module]:
        if name in _REGISTRY:
            raise ValueError(f"model {name!r} is already registered")
        _REGISTRY[name] = ModelSpec(name, fn, spatial_fusion)
        return fn

    return decorator


def list_models() -> list[str]:
    """Registered architecture names, in registration order."""
    return list(_REGISTRY)


def get_spec(arch: str) -> ModelSpec:
    """The ModelSpec of `arch`; raises ValueError naming the valid names."""
    try:
        return _REGISTRY[arch]
    except KeyError:
        raise ValueError(f"unknown arch {arch!r} (valid: {', '.join(_REGISTRY)})") from None


def build_model(
    arch: str,
    *,
    fusion: str = "concat",
    in_channels: int = 3,
    state_dim: int,
    horizon: int = 60,
    input_size: int = 300,
    modes: int = 1,
    spread: str = "none",
    head_form: str = "paper",
) -> MotionModel:
    """Build `arch` with the given state fusion.

    The model maps raster (B, in_channels, input_size, input_size) float32 in [0, 1] and state
    (B, state_dim) float32 to (B, horizon, 2) actor-frame metres. modes > 1 gives an MTP head and
    spread ("laplace" | "gaussian") a per-point spread head (`MotionModel.forward_modes`); a
    checkpoint without these keys (older ones) is the unimodal head. head_form "paper" (default)
    is the paper's fusion head (concat: one 4096-wide hidden FC layer; spatial: no hidden layer),
    "legacy" the 512-wide two-layer head of the shipped models (predictor.models.heads); a
    checkpoint without the key is legacy (`load_checkpoint` fills it in). Raises ValueError for an
    unknown arch, fusion or head form, spatial fusion on anything but fmnet, non-positive sizes,
    modes < 1 or an unknown spread.
    """
    spec = get_spec(arch)
    if fusion not in FUSIONS:
        raise ValueError(f"unknown fusion {fusion!r} (valid: {', '.join(FUSIONS)})")
    if fusion == "spatial" and not spec.spatial_fusion:
        raise ValueError(f"spatial fusion is only defined for fmnet, not {arch!r}; use fusion='concat'")
    if in_channels < 1 or state_dim < 0 or horizon < 1 or input_size < 1:
        raise ValueError(
            f"build_model: bad in_channels={in_channels}, state_dim={state_dim}, "
            f"horizon={horizon} or input_size={input_size}"
        )
    return MotionModel(
        spec.build_backbone(),
        arch=arch,
        fusion=fusion,
        in_channels=in_channels,
        state_dim=state_dim,
        horizon=horizon,
        input_size=input_size,
        modes=modes,
        spread=spread,
        head_form=head_form,
    )


register_model("fmnet", spatial_fusion=True)(fmnet)
register_model("alexnet")(backbones.alexnet)
register_model("resnet18")(backbones.resnet18)
register_model("mobilenet_v2_0.5")(backbones.mobilenet_v2_050)
register_model("mnasnet_0.5")(backbones.mnasnet_050)
