"""ONNX export of the predictor networks and an onnxruntime runner that stands in for the torch
model.

    blob = export_onnx(model, raster, state)          # bytes of an ONNX model, batch dimension free
    runner = OnnxModel(model)                          # exports on its first call, then runs ORT
    runner(raster, state) -> torch.Tensor              # same call and result as model(raster, state)

Every network of `predictor.models` (FMNet with concat or spatial fusion, the torchvision
comparison backbones) exports with `torch.onnx.export` (TorchScript exporter, opset 17) and runs
on onnxruntime's CPU execution provider; tests/test_onnx.py checks each one and the shipped model
against torch. onnxruntime is an optional dependency (`pip install .[onnx]`).
"""

from __future__ import annotations

import copy
import io
import warnings

import numpy as np
import torch
from torch import nn

from predictor.models.fusion import MotionModel

__all__ = ["OPSET", "OnnxModel", "OnnxUnavailable", "export_onnx", "onnx_session"]

OPSET = 17
_INPUTS = ("raster", "state")


class OnnxUnavailable(RuntimeError):
    """onnxruntime (or onnx) is not installed."""


def _pool_matrix(n_in: int, n_out: int) -> torch.Tensor:
    """(n_out, n_in) averaging weights of adaptive average pooling along one axis (PyTorch's
    windows: floor(i n_in / n_out) .. ceil((i + 1) n_in / n_out))."""
    m = torch.zeros(n_out, n_in)
    for i in range(n_out):
        a, b = (i * n_in) // n_out, -((-(i + 1) * n_in) // n_out)
        m[i, a:b] = 1.0 / (b - a)
    return m


class _MatrixAdaptivePool(nn.Module):
    """AdaptiveAvgPool2d for one fixed input size as two matrix products (exportable to ONNX for
    any output size; the exporter supports adaptive pooling only when the output divides the
    input, which AlexNet's 6 x 6 does not at 300 px)."""

    def __init__(self, in_hw: tuple[int, int], out_hw: tuple[int, int]):
        super().__init__()
        self.register_buffer("ph", _pool_matrix(in_hw[0], out_hw[0]))
        self.register_buffer("pw", _pool_matrix(in_hw[1], out_hw[1]))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.ph @ x @ self.pw.T


def _exportable(model: nn.Module, raster: torch.Tensor, state: torch.Tensor) -> nn.Module:
    """`model`, or a copy whose adaptive average pools with an output that does not divide their
    input (at these input sizes) are replaced by `_MatrixAdaptivePool`."""
    seen: dict[str, tuple[int, int]] = {}

    def record(name):
        def hook(module, args) -> None:  # returns None: the inputs stay as they are
            seen.setdefault(name, tuple(args[0].shape[-2:]))
        return hook

    hooks = [m.register_forward_pre_hook(record(name)) for name, m in model.named_modules()
             if isinstance(m, nn.AdaptiveAvgPool2d)]
    try:
        with torch.no_grad():
            model(raster, state)
    finally:
        for h in hooks:
            h.remove()
    swap = {}
    for name, in_hw in seen.items():
        size = model.get_submodule(name).output_size
        out_hw = (size, size) if isinstance(size, int) else tuple(
            in_hw[i] if s is None else s for i, s in enumerate(size))
        if any(i % o for i, o in zip(in_hw, out_hw)):
            swap[name] = _MatrixAdaptivePool(in_hw, out_hw)
    if not swap:
        return model
    model = copy.deepcopy(model)
    for name, module in swap.items():
        parent, _, leaf = name.rpartition(".")
        setattr(model.get_submodule(parent) if parent else model, leaf, module)
    return model


def export_onnx(model: nn.Module, raster: torch.Tensor, state: torch.Tensor, *,
                opset: int = OPSET) -> bytes:
    """The ONNX bytes of `model` traced on example inputs raster (B, C, H, W) float32 and state
    (B, D) float32; the batch dimension stays free (any B at run time), C, H, W and D are fixed.
    Outputs are named out0, out1, ... in the model's output order."""
    model = _exportable(model.eval(), raster, state)
    if isinstance(model, MotionModel):  # export its flag-free forward
        model = model.plain()
    with torch.no_grad():
        example = model(raster, state)
    n_out = len(example) if isinstance(example, (tuple, list)) else 1
    outputs = [f"out{i}" for i in range(n_out)]
    buf = io.BytesIO()
    with warnings.catch_warnings():  # the TorchScript exporter's deprecation notice
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (raster, state), buf, input_names=list(_INPUTS),
                          output_names=outputs, opset_version=opset, dynamo=False,
                          dynamic_axes={k: {0: "batch"} for k in (*_INPUTS, *outputs)})
    return buf.getvalue()


def onnx_session(blob: bytes, *, threads: int | None = None):
    """An onnxruntime CPU InferenceSession of ONNX bytes with `threads` intra-op threads
    (default: torch.get_num_threads(), so a caller's torch thread setting applies to both).
    Raises OnnxUnavailable when onnxruntime is not installed."""
    try:
        import onnxruntime as ort
    except ImportError as e:
        raise OnnxUnavailable("onnxruntime is not installed (pip install .[onnx])") from e
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads or torch.get_num_threads())
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    return ort.InferenceSession(blob, sess_options=opts, providers=["CPUExecutionProvider"])


class OnnxModel:
    """Drop-in for a predictor network, run by onnxruntime: `runner(raster, state)` takes and
    returns torch tensors like `model(raster, state)` (a tuple when the model returns several).

    The model is exported on the first call, with that call's inputs as the example (raster size
    and state width are then fixed; the batch size is not). Attributes of the torch model
    (`arch`, `config`, ...) are reachable through the runner. Inputs on another device are moved
    to the CPU and the outputs back to it.
    """

    runtime = "onnx"

    def __init__(self, model: nn.Module, *, threads: int | None = None):
        self.torch_model = model.eval()
        self.threads = threads
        self._session = None

    def __getattr__(self, name):
        if name in ("torch_model", "threads", "_session"):
            raise AttributeError(name)
        return getattr(self.torch_model, name)

    def eval(self) -> "OnnxModel":
        return self

    def export(self, raster: torch.Tensor, state: torch.Tensor) -> None:
        """Export and open the session now (a call does it when it has not been done)."""
        blob = export_onnx(self.torch_model, raster.detach().cpu().float(),
                           state.detach().cpu().float())
        self._session = onnx_session(blob, threads=self.threads)

    def run(self, raster: np.ndarray, state: np.ndarray) -> list[np.ndarray]:
        """onnxruntime outputs (float32 NumPy arrays) for NumPy inputs."""
        return self._session.run(None, {"raster": np.ascontiguousarray(raster, np.float32),
                                        "state": np.ascontiguousarray(state, np.float32)})

    def __call__(self, raster: torch.Tensor, state: torch.Tensor):
        if self._session is None:
            self.export(raster, state)
        outs = self.run(raster.detach().cpu().numpy(), state.detach().cpu().numpy())
        tensors = tuple(torch.from_numpy(o).to(raster.device) for o in outs)
        return tensors[0] if len(tensors) == 1 else tensors
