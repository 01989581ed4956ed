"""Inference paths of one trained raster model, timed round-robin in one process: torch eager
(NCHW), torch with channels-last weights (what the `fmnet` factory uses on the CPU), torch with
channels-last weights and input, and onnxruntime (the `fmnet_onnx` predictor). Prints the median
ms per forward at each batch size, each path's speed-up over eager, and the largest output
difference from eager (m).

    python benchmarks/runtimes.py [--run models/fmnet_pedestrian] [--batch 5 32] [--threads 1]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--run", type=Path, default=Path("models/fmnet_pedestrian"),
                   help="predictor.train run directory (default: the shipped pedestrian FMNet)")
    p.add_argument("--batch", type=int, nargs="+", default=[5, 32], help="batch sizes")
    p.add_argument("--threads", type=int, default=1, help="torch / onnxruntime threads")
    p.add_argument("--repeats", type=int, default=30, help="timed rounds per batch size")
    args = p.parse_args(argv)
    if not (args.run / "run.json").is_file():
        print(f"runtimes.py: --run {args.run}: no run.json there", file=sys.stderr)
        return 2
    import torch

    from predictor.fmnet_predictor import RasterNetPredictor
    from predictor.models.onnx_export import OnnxModel
    from predictor.data import STATE_DIM

    torch.set_num_threads(args.threads)
    pred = RasterNetPredictor(args.run)
    model, size = pred.model, pred.raster_config.size_px
    cl = copy.deepcopy(model).to(memory_format=torch.channels_last)
    onnx = OnnxModel(model, threads=args.threads)
    g = torch.Generator().manual_seed(0)
    print(f"{args.run} ({pred.name}, {size} px), {args.threads} thread(s), median of "
          f"{args.repeats} round-robin rounds")
    for batch in args.batch:
        raster = torch.rand(batch, 3, size, size, generator=g)
        state = torch.randn(batch, STATE_DIM, generator=g)
        paths = {"torch eager NCHW": (model, raster), "torch channels-last weights": (cl, raster),
                 "torch channels-last weights+input": (
                     cl, raster.contiguous(memory_format=torch.channels_last)),
                 "onnxruntime": (onnx, raster)}
        times = {k: [] for k in paths}
        with torch.inference_mode():
            ref = model(raster, state)
            diff = {k: float((m(x, state) - ref).abs().max()) for k, (m, x) in paths.items()}
            for _ in range(args.repeats):
                for k, (m, x) in paths.items():
                    t0 = time.perf_counter()
                    m(x, state)
                    times[k].append(time.perf_counter() - t0)
        eager = statistics.median(times["torch eager NCHW"])
        for k, v in times.items():
            med = statistics.median(v)
            print(f"batch {batch:3d}  {k:<36}{1e3 * med:8.2f} ms  {eager / med:5.2f}x eager  "
                  f"max |diff| {diff[k]:.1e} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
