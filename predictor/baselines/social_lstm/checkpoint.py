"""Social-LSTM checkpoints in the project's format (`predictor.models.checkpoint`: written
atomically, git revision, plain `extra`, read with `torch.load(weights_only=True)`, shipped with
`export_checkpoint`). The config is `{"arch": "social_lstm", **SocialLSTMConfig fields}`; a
Social-LSTM is not a `build_model` backbone, so it is rebuilt here rather than by
`predictor.models.checkpoint.load_checkpoint`.

Files of the older "social_lstm/1" format ({format, config, state_dict, extra}, written before
this package) are still read.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from predictor.baselines.social_lstm.config import SocialLSTMConfig
from predictor.baselines.social_lstm.model import SocialLSTM
from predictor.models import checkpoint as ckpt

__all__ = ["ARCH", "LEGACY_FORMAT", "save_checkpoint", "load_checkpoint"]

ARCH = "social_lstm"
LEGACY_FORMAT = "social_lstm/1"


class _Saveable:
    """What `predictor.models.checkpoint.save_checkpoint` needs of a model: config() (a dict
    that names the arch) and state_dict()."""

    def __init__(self, model: SocialLSTM):
        self._model = model

    def config(self) -> dict:
        return {"arch": ARCH, **dataclasses.asdict(self._model.config)}

    def state_dict(self) -> dict:
        return self._model.state_dict()


def save_checkpoint(model: SocialLSTM, path: str | Path, *, extra: dict | None = None) -> Path:
    """Write `model` to `path` in the project's checkpoint format; `extra` (plain values, e.g.
    {"config": training settings}) is stored beside it. Returns the path; raises
    CheckpointError (a ValueError) for a non-plain `extra` or an unwritable path."""
    return ckpt.save_checkpoint(path, _Saveable(model), extra=extra)


def load_checkpoint(path: str | Path) -> SocialLSTM:
    """Load a checkpoint file, or RUN_DIR/model.pt (weights_only=True), in eval mode.

    Raises FileNotFoundError if absent, CheckpointError (a ValueError) if it is not a readable
    Social-LSTM checkpoint of either format or its weights do not fit its config.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "model.pt"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no Social-LSTM checkpoint")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises assorted errors on bad files
        raise ckpt.CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    config = payload.get("config") if isinstance(payload, dict) else None
    fmt = payload.get("format") if isinstance(payload, dict) else None
    ours = fmt == ckpt.FORMAT and isinstance(config, dict) and config.get("arch") == ARCH
    if not (ours or (fmt == LEGACY_FORMAT and isinstance(config, dict))):
        raise ckpt.CheckpointError(f"{path}: not a Social-LSTM checkpoint ({ckpt.FORMAT} with "
                                   f"arch {ARCH!r}, or {LEGACY_FORMAT})")
    fields = {k: v for k, v in config.items() if k != "arch"}
    try:
        model = SocialLSTM(SocialLSTMConfig.from_dict(fields))
        model.load_state_dict(payload["state_dict"])
    except (KeyError, TypeError, ValueError, RuntimeError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise ckpt.CheckpointError(f"{path}: cannot rebuild Social-LSTM: {first}") from None
    return model.eval()
