"""Predictor networks: FMNet (Chou et al. 2020, Table I), torchvision comparison backbones, state
fusion (concat / spatial), the ADE loss and checkpoints.

    model = build_model("fmnet", fusion="spatial", in_channels=3, state_dim=D, horizon=60, input_size=300)
    model(raster, state) -> (B, 60, 2) actor-frame metres (x forward, y left)

    mtp = build_model("fmnet", ..., modes=3, spread="laplace")   # MTP + spread heads (heads.py)
    old = build_model("fmnet", ..., head_form="legacy")          # the shipped models' 512-wide head
    mtp.forward_modes(raster, state) -> ModalOutput(xy (B, 3, 60, 2), logits (B, 3), spread (B, 3, 60))
"""

from predictor.models.checkpoint import (
    CheckpointError,
    LoadedCheckpoint,
    load_checkpoint,
    save_checkpoint,
)
from predictor.models.fmnet import FMNET_SETTING, FMNet, FMNetBlock
from predictor.models.fusion import FUSIONS, MotionModel
from predictor.models.heads import HEAD_FORMS, SPREADS, ModalOutput, MultiModalHead
from predictor.models.losses import ade_loss, mtp_loss, point_nll
from predictor.models.registry import build_model, get_spec, list_models, register_model

MODEL_NAMES: tuple[str, ...] = tuple(list_models())

__all__ = [
    "MODEL_NAMES",
    "FUSIONS",
    "FMNET_SETTING",
    "FMNet",
    "FMNetBlock",
    "MotionModel",
    "build_model",
    "list_models",
    "get_spec",
    "register_model",
    "ade_loss",
    "mtp_loss",
    "point_nll",
    "SPREADS",
    "HEAD_FORMS",
    "ModalOutput",
    "MultiModalHead",
    "CheckpointError",
    "LoadedCheckpoint",
    "save_checkpoint",
    "load_checkpoint",
]
