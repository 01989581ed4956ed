"""Generate-path cost against bare SUMO stepping, measured in one process on one scenario.

(a) bare libsumo stepping that reads every actor's position and angle each tick, two ways:
    a1 per-actor getters (getIDList + getPosition/getAngle), a2 variable subscriptions;
(b) the full generate path for one shard: SUMO world + centroid/heading conversion + perception +
    batched UKF + streamed Parquet row groups (sim.generate.generate_shard), of which
(c) the tick loop alone (first to last tick through generate_shard's on_tick hook: without the
    network / demand build, map loading and the final file, which (a) does not pay either).
Prints seconds for each and the ratios b/a1, b/a2 and c/a2. Target: b/a2 <= 2 (stretch 1.5).

With --step-interference it measures instead how much slower SUMO's own step gets when other work
runs between steps: `simulationStep` CPU time with position + angle subscriptions, with speed and
signal subscriptions added (what sim.world.sumo subscribes), and with a NumPy pass over an array of
2, 8 and 32 MB between two steps (standing in for the tracker and writer of the generate path).

    python benchmarks/generate.py [--scenario urban_grid] [--duration 300] [--seed 0]
    python benchmarks/generate.py --step-interference
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # as sim.generate
    os.environ.setdefault(_var, "1")

import libsumo  # noqa: E402
import numpy as np  # noqa: E402
from sim.world.sumo import sumo_step_s  # noqa: E402

_POS, _ANGLE, _SPEED, _TL_STATE = 0x42, 0x43, 0x40, 0x20  # libsumo variable ids


def _substeps(inputs) -> int:
    """SUMO steps per 0.1 s tick: 2 when the scenario runs the VRU motion layer (its half-steps,
    sim.world.vru_motion), so bare SUMO is measured with the settings the generate path uses."""
    return int(round(0.1 / sumo_step_s(inputs)))


def _start_sumo(inputs) -> None:
    """libsumo.start on the demand's net, routes and additional files, warnings off, at the
    generate path's SUMO step length."""
    args = list(inputs.sumo_args)
    if _substeps(inputs) > 1:
        args[args.index("--step-length") + 1] = f"{sumo_step_s(inputs):g}"
    cmd = ["sumo", "-n", str(inputs.net_file), "-r", ",".join(map(str, inputs.route_files)),
           *args, "--no-warnings", "true"]
    if inputs.additional_files:
        cmd += ["-a", ",".join(map(str, inputs.additional_files))]
    libsumo.start(cmd)


def _bare(inputs, ticks: int, subscribe: bool) -> tuple[float, int, float]:
    """(wall s, actor-ticks read, CPU s of this process) for `ticks` steps reading every actor's
    position and angle."""
    _start_sumo(inputs)
    n, sub = 0, _substeps(inputs)
    start, cpu = time.perf_counter(), time.process_time()
    try:
        for _ in range(ticks):
            for _ in range(sub):  # departures are per SUMO step: subscribe after each half-step
                libsumo.simulationStep()
                if subscribe:
                    for d, new in ((libsumo.vehicle, libsumo.simulation.getDepartedIDList()),
                                   (libsumo.person, libsumo.simulation.getDepartedPersonIDList())):
                        for a in new:
                            d.subscribe(a, [_POS, _ANGLE])
            if subscribe:
                for d in (libsumo.vehicle, libsumo.person):
                    n += len(d.getAllSubscriptionResults())
            else:
                for d in (libsumo.vehicle, libsumo.person):
                    for a in d.getIDList():
                        d.getPosition(a)
                        d.getAngle(a)
                        n += 1
        return time.perf_counter() - start, n, time.process_time() - cpu
    finally:
        libsumo.close()


def step_seconds(inputs, ticks: int, variables, signals: bool, between_mb: int) -> float:
    """CPU seconds spent in simulationStep over `ticks` ticks (each `_substeps` SUMO steps, with
    the work between every two SUMO steps)."""
    _start_sumo(inputs)
    try:
        if signals:
            for tls in libsumo.trafficlight.getIDList():
                libsumo.trafficlight.subscribe(tls, [_TL_STATE])
        work = np.zeros(between_mb * 131072) if between_mb else None  # 8 bytes per float
        total = 0.0
        for _ in range(ticks * _substeps(inputs)):
            t0 = time.process_time()
            libsumo.simulationStep()
            total += time.process_time() - t0
            for domain, new in ((libsumo.vehicle, libsumo.simulation.getDepartedIDList()),
                                (libsumo.person, libsumo.simulation.getDepartedPersonIDList())):
                for actor in new:
                    domain.subscribe(actor, variables)
                domain.getAllSubscriptionResults()
            if work is not None:
                work += 1.0
        return total
    finally:
        libsumo.close()


def _interference(inputs, ticks: int) -> None:
    runs = [("position + angle", [_POS, _ANGLE], False, 0),
            ("+ speed + signals (as sim.world.sumo)", [_POS, _ANGLE, _SPEED], True, 0),
            *((f"+ NumPy pass over {mb} MB between steps", [_POS, _ANGLE, _SPEED], True, mb)
              for mb in (2, 8, 32))]
    base = None
    print(f"{ticks} ticks; CPU s in simulationStep")
    for label, variables, signals, mb in runs:
        s = step_seconds(inputs, ticks, variables, signals, mb)
        base = base or s
        print(f"{label:42s} {s:7.2f} s  {s / base:5.2f}x")


def main(argv=None) -> int:
    from sim.scenario.demand import build_demand
    from sim.generate import ShardJob, generate_shard
    from sim.scenario.netbuild import build_network
    from sim.scenario.spec import DEFAULT_SCENARIO, load_scenario

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scenario", default=DEFAULT_SCENARIO)
    p.add_argument("--duration", type=float, default=300.0, help="simulated seconds")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--step-interference", action="store_true",
                   help="measure SUMO's step time with work between steps instead (docstring)")
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    ticks = int(round(args.duration / 0.1))
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        net = build_network(scenario)
        inputs = build_demand(scenario, net, seed=args.seed, workdir=tmp / "demand",
                              end_s=args.duration)
        if args.step_interference:
            print(f"scenario {scenario.name}, seed {args.seed}")
            _interference(inputs, ticks)
            return 0
        a1, n1, _ = _bare(inputs, ticks, subscribe=False)
        a2, n2, a2_cpu = _bare(inputs, ticks, subscribe=True)
        job = ShardJob(args.scenario, args.seed, args.duration, tmp / "out", progress=False)
        stamps = {}

        def on_tick(k: int) -> None:
            if k == 1 or k == ticks:
                stamps[k] = time.perf_counter(), time.process_time()

        start = time.perf_counter()
        summary = generate_shard(job, on_tick=on_tick)
        b = time.perf_counter() - start
        c, c_cpu = (stamps[ticks][i] - stamps[1][i] for i in (0, 1))  # ticks 2..ticks
    print(f"scenario {scenario.name}, seed {args.seed}, {ticks} ticks, {n1} actor-ticks, "
          f"SUMO step {0.1 / _substeps(inputs):g} s"
          + (" (the VRU motion layer's half-steps; bare SUMO runs them too)" if _substeps(inputs) > 1
             else ""))
    print(f"(a1) bare SUMO + per-actor getters      {a1:8.2f} s")
    print(f"(a2) bare SUMO + subscriptions          {a2:8.2f} s")
    print(f"(b)  full generate path (one shard)     {b:8.2f} s  (incl. map, demand, Parquet, "
          f"sample index; {summary.samples})")
    scale = ticks / max(ticks - 1, 1)  # per-tick rate of ticks 2..n, scaled to all ticks
    c, c_cpu = c * scale, c_cpu * scale
    print(f"(c)  of which the tick loop             {c:8.2f} s  (setup + final file "
          f"{b - c:.2f} s)")
    print(f"ratio b/a1 = {b / a1:.2f}   ratio b/a2 = {b / a2:.2f}   (target <= 2, stretch 1.5)   "
          f"ratio c/a2 = {c / a2:.2f}")
    print(f"CPU time of this process (robust to other jobs on the machine): tick loop {c_cpu:.2f} s, "
          f"bare SUMO + subscriptions {a2_cpu:.2f} s, ratio c/a2 = {c_cpu / a2_cpu:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
