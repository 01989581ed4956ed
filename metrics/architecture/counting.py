"""The static counters of Table I's columns: parameters, FLOPs, MAC and ops of one forward.

Definitions (the paper's where it gives them, Table I):
- params: every parameter except the fusion layers (`MotionModel.fusion_modules()`: the state
  join and the trajectory head), one rule for every architecture: the input adapter and the
  convolutional feature extractor up to its pooled feature vector count, every fully connected
  layer after it is fusion. (torchvision keeps AlexNet's fc6 / fc7 in its classifier, which the
  fusion head replaces, so they are not counted; the paper's AlexNet count evidently includes
  fully connected layers, see the page.)
- FLOPs: `torch.utils.flop_counter.FlopCounterMode` over one full forward; a multiply-add
  counts 2 FLOPs.
- MAC: the sum of the tensor sizes of all graph nodes (Table I's definition), float32 bytes, of
  the torch.fx graph: the inputs, every parameter and buffer (graph constants, as a TensorFlow
  graph holds its variables), and the output of every op.
- ops: the number of call_function / call_module / call_method nodes of that graph.
"""

from __future__ import annotations

import dataclasses

import torch
from torch import nn
from torch.fx import symbolic_trace
from torch.fx.passes.shape_prop import ShapeProp, TensorMetadata
from torch.utils.flop_counter import FlopCounterMode

from predictor.models import MotionModel

__all__ = ["GraphStats", "params_excluding_fusion", "count_flops", "graph_stats", "fusion_cost"]


@dataclasses.dataclass(frozen=True)
class GraphStats:
    """Counts of one traced graph: ops (op nodes), and bytes of its inputs, of its parameters and
    buffers (weights) and of its op outputs (activations); mac_bytes is their sum (Table I)."""

    ops: int
    input_bytes: int
    weight_bytes: int
    activation_bytes: int

    @property
    def mac_bytes(self) -> int:
        """Sum of the tensor sizes of all graph nodes (bytes): Table I's MAC."""
        return self.input_bytes + self.weight_bytes + self.activation_bytes


def params_excluding_fusion(model: nn.Module) -> int:
    """Parameter count of `model` minus those of `model.fusion_modules()` (head, spatial branch)."""
    fusion_ids = {id(p) for m in model.fusion_modules() for p in m.parameters()}
    return sum(p.numel() for p in model.parameters() if id(p) not in fusion_ids)


def count_flops(model: nn.Module, *inputs: torch.Tensor) -> int:
    """FLOPs of one forward as FlopCounterMode counts them (multiply-add = 2 FLOPs)."""
    with torch.inference_mode(), FlopCounterMode(display=False) as counter:
        model(*inputs)
    return int(counter.get_total_flops())


def _tensor_bytes(meta) -> int:
    """Bytes of the tensor(s) described by an fx `tensor_meta` entry (a TensorMetadata or nesting)."""
    if isinstance(meta, TensorMetadata):
        return int(meta.shape.numel()) * torch.empty(0, dtype=meta.dtype).element_size()
    if isinstance(meta, (tuple, list)):
        return sum(_tensor_bytes(m) for m in meta)
    if isinstance(meta, dict):
        return sum(_tensor_bytes(m) for m in meta.values())
    return 0


def graph_stats(model: nn.Module, *inputs: torch.Tensor) -> GraphStats:
    """`GraphStats` of the torch.fx graph of `model` on `inputs` (batch as given).

    Raises torch.fx errors for a model that cannot be symbolically traced.
    """
    graph_module = symbolic_trace(model.plain() if isinstance(model, MotionModel) else model)
    with torch.no_grad():
        ShapeProp(graph_module).propagate(*inputs)
    ops = inp = act = 0
    for node in graph_module.graph.nodes:
        if node.op in ("call_function", "call_module", "call_method"):
            ops += 1
            act += _tensor_bytes(node.meta.get("tensor_meta"))
        elif node.op == "placeholder":
            inp += _tensor_bytes(node.meta.get("tensor_meta"))
    weights = sum(t.numel() * t.element_size() for t in
                  [*graph_module.parameters(), *graph_module.buffers()])
    return GraphStats(ops, inp, int(weights), act)


class _BackboneOnly(nn.Module):
    """The raster path of a MotionModel without any fusion: input adapter + backbone, (B, C, n, n)
    -> (B, F) pooled features (what `fusion_cost` subtracts from the whole model)."""

    def __init__(self, model: MotionModel) -> None:
        super().__init__()
        self.input_adapter, self.backbone = model.input_adapter, model.backbone

    def forward(self, raster: torch.Tensor) -> torch.Tensor:
        return self.backbone(self.input_adapter(raster))


def fusion_cost(model: MotionModel, raster: torch.Tensor,
                state: torch.Tensor) -> tuple[int, int, int, int]:
    """(params, flops, mac_bytes, ops) of the fusion head of `model`: the whole model minus its
    backbone alone (`_BackboneOnly`) on the same raster, so the state join (concat, or the
    spatial branch and its add into block 3) and the trajectory head, nothing else."""
    whole = graph_stats(model, raster, state)
    base_model = _BackboneOnly(model).eval()
    base = graph_stats(base_model, raster)
    flops = count_flops(model, raster, state) - count_flops(base_model, raster)
    params = sum(p.numel() for p in model.parameters()) - params_excluding_fusion(model)
    return params, flops, whole.mac_bytes - base.mac_bytes, whole.ops - base.ops
