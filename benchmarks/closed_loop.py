"""Closed-loop speed: real-time factor of one run of the default scenario with `cv`, with `fmnet`
(torch) at its own 2 Hz and at `--hz` (10), and with `fmnet_onnx` (onnxruntime) at `--hz` —
predictions for every VRU within 50 m, one raster call + one forward pass per prediction tick —
against bare SUMO stepping of the same scenario and seed, all in this run.

    python benchmarks/closed_loop.py [--fmnet RUN_DIR] [--duration 60] [--warmup 20] [--hz 10]

Without --fmnet an UNTRAINED FMNet at the PAPER raster (300 x 300, 0.2 m/px) is built here and
saved to a temporary run directory (the speed does not depend on the weights); the output says
which was used. RTF = simulated seconds / wall seconds (>= 1 is real time). Each closed-loop
figure covers the whole loop: SUMO + tracker + planner + predictor + online scoring.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def untrained_fmnet_run(folder: Path) -> Path:
    """Write best.pt (random init, FMNet spatial fusion, PAPER raster) + run.json into folder."""
    from predictor.models import build_model
    from predictor.models.checkpoint import save_checkpoint
    from predictor.raster import PAPER, num_channels
    from predictor.train import STATE_DIM, TrainConfig
    from sim.types import HORIZON

    cfg = TrainConfig(data_dir=str(folder), out_dir=str(folder))
    model = build_model("fmnet", fusion="spatial", in_channels=num_channels(PAPER),
                        state_dim=STATE_DIM, horizon=HORIZON, input_size=PAPER.size_px)
    save_checkpoint(folder / "best.pt", model)
    (folder / "run.json").write_text(json.dumps({"config": cfg.as_json()}, default=str))
    return folder


def bare_sumo_rtf(scenario: str, seed: int, seconds: float) -> float:
    """RTF of SumoWorld.step alone (no tracker, no ego) over `seconds` simulated seconds."""
    import dataclasses

    from sim.scenario.demand import build_demand
    from sim.scenario.netbuild import build_network
    from sim.scenario.spec import load_scenario
    from sim.world.sumo import SumoWorld

    sc = dataclasses.replace(load_scenario(scenario), duration_s=seconds + 10.0)
    net = build_network(sc)
    with tempfile.TemporaryDirectory() as work:
        inputs = build_demand(sc, net, seed=seed, workdir=Path(work))
        with SumoWorld(inputs, seed=seed) as world:
            n = int(round(seconds * 10))
            start = time.perf_counter()
            for _ in range(n):
                world.step()
            return seconds / (time.perf_counter() - start)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--fmnet", type=Path, default=None, help="trained run dir (default: untrained)")
    p.add_argument("--scenario", default="urban_grid")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--duration", type=float, default=60.0, help="ego driving seconds per run")
    p.add_argument("--warmup", type=float, default=20.0)
    p.add_argument("--hz", type=float, default=10.0,
                   help="prediction rate of the fmnet @ hz and fmnet_onnx rows (default 10)")
    p.add_argument("--torch-threads", type=int, default=1,
                   help="intra-op threads for the predictor (default 1: the loop's SUMO, tracker "
                        "and planner share the cores; more threads spin against them)")
    args = p.parse_args(argv)
    import torch

    from metrics.closed_loop.run import RunSpec, run_closed_loop

    torch.set_num_threads(args.torch_threads)
    with tempfile.TemporaryDirectory() as tmp:
        if args.fmnet is None:
            fm_dir, which = untrained_fmnet_run(Path(tmp)), "UNTRAINED FMNet, PAPER raster (built here)"
        else:
            fm_dir, which = args.fmnet, f"checkpoint {args.fmnet}"
        bare = bare_sumo_rtf(args.scenario, args.seed, args.warmup + args.duration)
        rows = [("bare SUMO stepping", bare, "", "")]
        for spec, hz in (("cv", None), (f"fmnet={fm_dir}", None), (f"fmnet={fm_dir}", args.hz),
                         (f"fmnet_onnx={fm_dir}", args.hz)):
            r = run_closed_loop(RunSpec(args.scenario, args.seed, spec, args.duration,
                                        args.warmup, predict_hz=hz)).metrics
            rows.append((f"closed loop {r['predictor']} @ {r['predict_hz']:g} Hz", r["rtf"],
                         f"{r['latency_median_ms']:.1f} / {r['latency_p99_ms']:.1f}",
                         f"{r['mean_vrus_per_call']:.1f}"))
    print(f"scenario {args.scenario}, seed {args.seed}, {args.duration:g} s ego driving after "
          f"{args.warmup:g} s warm-up; fmnet = {which}; torch threads {args.torch_threads}")
    print(f"{'what':<34}{'RTF':>8}{'vs bare':>9}{'pred ms med/p99':>18}{'VRUs/call':>11}")
    for name, rtf, lat, n in rows:
        print(f"{name:<34}{rtf:>8.2f}{rtf / bare:>9.3f}{lat:>18}{n:>11}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
