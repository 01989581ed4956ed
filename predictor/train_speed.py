"""Numeric precision and memory layout of the training step: `--precision bf16` (autocast to
bfloat16, on CPU or CUDA) and `--channels-last` (NHWC weights and rasters), beside the CUDA-only
`--amp` (float16 autocast with a grad scaler).

bf16 keeps float32's exponent range, so it needs no grad scaler: the weights, the optimizer state
and the loss stay float32; autocast runs the convolutions and linear layers in bfloat16 (on CPUs
with AVX-512 BF16 / AMX these are oneDNN's bf16 kernels). Validation (`predictor.train.evaluate`)
and inference stay float32 whatever the training precision, so validation ADE compares runs of
either precision on one footing. The measured speed-up is in docs/results/benchmarks.md
("Training step: precision and memory layout", `benchmarks/train_step.py`).
"""

from __future__ import annotations

import contextlib

import torch

from predictor.data import Sample

__all__ = ["PRECISIONS", "autocast", "prepare_batch", "prepare_model"]

PRECISIONS = ("fp32", "bf16")  # --precision choices


def autocast(device: str, *, precision: str, amp: bool):
    """The autocast context of one training forward pass on `device` ('cpu' / 'cuda[:i]'):
    bfloat16 for precision 'bf16', float16 for `amp` (CUDA), else a null context. Raises
    ValueError for an unknown precision."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: {precision!r} (valid: {', '.join(PRECISIONS)})")
    kind = torch.device(device).type
    if precision == "bf16":
        return torch.autocast(device_type=kind, dtype=torch.bfloat16)
    if amp:
        return torch.autocast(device_type=kind)
    return contextlib.nullcontext()


def prepare_model(model: torch.nn.Module, *, channels_last: bool) -> torch.nn.Module:
    """`model` with its 4-D weights in channels-last (NHWC) layout when asked (in place; the
    values and the state_dict keys are unchanged, so checkpoints load either way)."""
    return model.to(memory_format=torch.channels_last) if channels_last else model


def prepare_batch(b: Sample, *, channels_last: bool) -> Sample:
    """A device batch with its (B, C, n, n) float raster in channels-last layout when asked."""
    if not channels_last:
        return b
    return b._replace(raster=b.raster.contiguous(memory_format=torch.channels_last))
