"""Where onnxruntime spends FMNet's and MobileNetV2-0.5's time: per-convolution kernel time from
onnxruntime's own profiler, grouped by (kind, output channels as run, output size).

The output channel counts are those of the tensors onnxruntime runs (after its NCHWc layout
transform), so they show channel padding: FMNet's Table I widths 12 / 24 / 72 appear as 16 / 32 /
80 where onnxruntime blocks channels by 8 or 16. Diagnostic only (the latency ratio itself is
metrics.architecture's column).

    PYTHONPATH=$PWD python benchmarks/onnx_profile.py [--batch 32] [--size 300] [--threads 1]
"""

from __future__ import annotations

import argparse
import collections
import json
import tempfile
import time
from pathlib import Path


def _profile(blob: bytes, feed: dict, threads: int, prefix: str) -> tuple[float, collections.Counter]:
    import onnxruntime as ort

    o = ort.SessionOptions()
    o.intra_op_num_threads, o.inter_op_num_threads = threads, 1
    o.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    o.enable_profiling, o.profile_file_prefix = True, prefix
    sess = ort.InferenceSession(blob, sess_options=o, providers=["CPUExecutionProvider"])
    sess.run(None, feed)  # warm-up
    start = time.perf_counter()
    for _ in range(2):
        sess.run(None, feed)
    wall = (time.perf_counter() - start) / 2
    agg: collections.Counter = collections.Counter()
    for e in json.loads(Path(sess.end_profiling()).read_text()):
        a = e.get("args", {})
        if e.get("cat") != "Node" or not e["name"].endswith("_kernel_time"):
            continue
        if a.get("op_name") != "Conv":
            agg[(a.get("op_name"), None, None)] += e["dur"]
            continue
        ins, out = a.get("input_type_shape") or [], a.get("output_type_shape") or []
        w = list(ins[1].values())[0] if len(ins) > 1 else None
        o_shape = list(out[0].values())[0] if out else [None, None, None]
        kind = "depthwise 3x3" if w and w[1] == 1 and w[0] > 1 else f"conv {w[2]}x{w[3]}" if w else "conv"
        agg[(kind, o_shape[1], o_shape[2])] += e["dur"]
    return wall, agg


def main(argv=None) -> int:
    import torch

    from predictor.models.onnx_export import export_onnx
    from predictor.models.registry import build_model

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--size", type=int, default=300)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--top", type=int, default=8)
    args = p.parse_args(argv)
    torch.manual_seed(0)
    raster, state = torch.rand(args.batch, 3, args.size, args.size), torch.rand(args.batch, 9)
    feed = {"raster": raster.numpy(), "state": state.numpy()}
    walls = {}
    with tempfile.TemporaryDirectory() as tmp:
        for arch, fusion in (("fmnet", "spatial"), ("mobilenet_v2_0.5", "concat")):
            model = build_model(arch, fusion=fusion, state_dim=9, input_size=args.size).eval()
            blob = export_onnx(model, raster[:2], state[:2])
            wall, agg = _profile(blob, feed, args.threads, str(Path(tmp) / arch))
            walls[arch] = wall
            total = sum(agg.values())
            print(f"\n{arch} ({fusion}): {wall * 1e3:.0f} ms per batch of {args.batch}")
            print(f"  {'kernel':<16}{'out ch':>7}{'out px':>8}{'share':>8}")
            for (kind, ch, px), dur in agg.most_common(args.top):
                print(f"  {kind:<16}{ch if ch else '':>7}{px if px else '':>8}{dur / total:>8.0%}")
    print(f"\nratio fmnet / mobilenet_v2_0.5 in this run: "
          f"{walls['fmnet'] / walls['mobilenet_v2_0.5']:.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
