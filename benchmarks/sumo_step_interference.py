"""How much slower SUMO's own step gets when other work runs between steps (issue 13).

Steps the same urban_grid demand as benchmarks/generate.py with libsumo several times, timing only
`simulationStep` (CPU time of this process): with position + angle subscriptions, with speed and
signal subscriptions added (what sim.world subscribes), and then with a NumPy pass over an array
of 2, 8 and 32 MB between two steps, standing in for the tracker and writer that run there in
the generate path. Prints the step time of each against the first.

    python benchmarks/sumo_step_interference.py [--duration 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import libsumo  # noqa: E402
import numpy as np  # noqa: E402

_POS, _ANGLE, _SPEED, _TL_STATE = 0x42, 0x43, 0x40, 0x20


def step_seconds(inputs, ticks: int, variables, signals: bool, between_mb: int) -> float:
    """CPU seconds spent in simulationStep over `ticks` steps."""
    cmd = ["sumo", "-n", str(inputs.net_file), "-r", ",".join(map(str, inputs.route_files)),
           *inputs.sumo_args, "--no-warnings", "true"]
    if inputs.additional_files:
        cmd += ["-a", ",".join(map(str, inputs.additional_files))]
    libsumo.start(cmd)
    try:
        if signals:
            for tls in libsumo.trafficlight.getIDList():
                libsumo.trafficlight.subscribe(tls, [_TL_STATE])
        work = np.zeros(between_mb * 131072) if between_mb else None  # 8 bytes per float
        total = 0.0
        for _ in range(ticks):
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


def main(argv=None) -> int:
    from sim.demand import build_demand
    from sim.netbuild import build_network
    from sim.scenario import DEFAULT_SCENARIO, load_scenario

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--scenario", default=DEFAULT_SCENARIO)
    p.add_argument("--duration", type=float, default=300.0, help="simulated seconds")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    scenario = load_scenario(args.scenario)
    ticks = int(round(args.duration / 0.1))
    with tempfile.TemporaryDirectory() as tmp:
        net = build_network(scenario)
        inputs = build_demand(scenario, net, seed=args.seed, workdir=Path(tmp) / "demand",
                              end_s=args.duration)
        runs = [("position + angle", [_POS, _ANGLE], False, 0),
                ("+ speed + signals (as sim.world)", [_POS, _ANGLE, _SPEED], True, 0),
                *((f"+ NumPy pass over {mb} MB between steps", [_POS, _ANGLE, _SPEED], True, mb)
                  for mb in (2, 8, 32))]
        base = None
        print(f"scenario {scenario.name}, seed {args.seed}, {ticks} ticks; CPU s in simulationStep")
        for label, variables, signals, mb in runs:
            s = step_seconds(inputs, ticks, variables, signals, mb)
            base = base or s
            print(f"{label:42s} {s:7.2f} s  {s / base:5.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
