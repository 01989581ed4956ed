"""`python -m metrics.closed_loop.oracle_passes`: how far the replayed truth of the closed-loop
oracle is from what happens, against the number of passes it is iterated over.

For every (scenario, seed) the plain `oracle` is run once per `--passes` value
(`RunSpec.oracle_passes`, `metrics.closed_loop.run`), and each run's replay gap (mean and
largest distance between the recorded and the actual position of the VRUs within the planner's
radius), online ADE, passes used, VRU collisions (at fault) and proximity conflicts are written
as one Markdown table (`--out`, written atomically) and printed. Runs one after another in this
process (libsumo allows one simulation per process, and each run closes its own).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["main", "passes_table"]

COLUMNS = (("oracle_passes_used", "passes used", "{:d}"),
           ("oracle_replay_gap_m", "mean gap (m)", "{:.3f}"),
           ("oracle_replay_gap_max_m", "largest gap (m)", "{:.2f}"),
           ("ade_all_m", "online ADE (m)", "{:.3f}"),
           ("vru_collisions", "VRU collisions", "{:d}"),
           ("at_fault_vru_collisions", "at fault", "{:d}"),
           ("conflicts", "proximity conflicts", "{:d}"),
           ("ttc_conflicts", "TTC conflicts", "{:d}"))


def passes_table(rows: list[dict]) -> str:
    """Markdown table of run metrics dicts (each with scenario, seed, passes)."""
    head = "| scenario | seed | passes asked | " + " | ".join(c[1] for c in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (3 + len(COLUMNS))]
    for r in rows:
        cells = [fmt.format(int(r[k]) if fmt == "{:d}" else float(r[k])) for k, _, fmt in COLUMNS]
        lines.append(f"| {r['scenario']} | {r['seed']} | {r['passes']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.closed_loop.oracle_passes",
        description="Run the closed-loop oracle with its truth iterated over 1, 2, ... passes and "
                    "tabulate how far the replay is from what happened (module docstring).")
    p.add_argument("--scenarios", nargs="+", default=["right_hook", "red_runners"])
    p.add_argument("--seeds", nargs="+", default=["0..4"], help='"0..4" ranges and/or lists')
    p.add_argument("--passes", nargs="+", type=int, default=[1, 2, 3],
                   help="oracle_passes values to run, each in 1..10 (default 1 2 3)")
    p.add_argument("--duration", type=float, default=60.0, help="ego driving s per run (60)")
    p.add_argument("--warmup", type=float, default=20.0, help="SUMO s before the ego enters (20)")
    p.add_argument("--out", type=Path, required=True, help="Markdown file to write")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    from tqdm import tqdm

    from metrics.closed_loop.batch import (BatchInputError, check_oracle_passes, parse_seeds,
                                           validate)
    from metrics.closed_loop.run import RunSpec, run_closed_loop
    from sim.common.errors import one_line
    from sim.common.outputs import OutputError, check_out_file, write_text_atomic

    args = build_parser().parse_args(argv)
    try:
        seeds = parse_seeds(args.seeds)
        for n in args.passes:
            check_oracle_passes(n, "--passes")
        if not args.duration > 0 or not args.warmup >= 1:
            raise BatchInputError("--duration must be > 0 and --warmup >= 1")
        validate(args.scenarios, ["oracle"])
        check_out_file(args.out)
    except (BatchInputError, OutputError) as e:
        print(f"metrics.closed_loop.oracle_passes: {one_line(e)}", file=sys.stderr)
        return 2
    jobs = [(sc, sd, n) for sc in args.scenarios for sd in seeds
            for n in dict.fromkeys(args.passes)]
    rows = []
    for sc, sd, n in tqdm(jobs, desc="oracle runs", unit="run", disable=args.no_progress):
        spec = RunSpec(sc, sd, "oracle", args.duration, args.warmup, oracle_passes=n)
        rows.append({"scenario": sc, "seed": sd, "passes": n, **run_closed_loop(spec).metrics})
    text = (f"# Oracle replay gap against passes\n\n{len(args.scenarios)} scenarios x {len(seeds)} "
            f"seeds x passes {', '.join(map(str, args.passes))}; {args.duration:g} s episodes "
            f"after {args.warmup:g} s warm-up. Command: `python -m metrics.closed_loop."
            f"oracle_passes {' '.join(argv if argv is not None else sys.argv[1:])}`.\n\n"
            + passes_table(rows))
    write_text_atomic(args.out, text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
