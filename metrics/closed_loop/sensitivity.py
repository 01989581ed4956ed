"""Sensitivity sweep (issue 24 item 1): which closed-loop scores respond to prediction quality?

`python -m metrics.closed_loop.sensitivity --scenarios right_hook red_runners --seeds 0..4
--out out/sensitivity --page docs/results/sensitivity` drives the same (scenario, seed) pairs with
the replay oracle and with the oracle degraded one way at a time (`LEVELS`, through
`predictor.baselines.degraded_oracle`): horizon-growing position noise k in 0.1, 0.25, 0.5, 1 m/s,
drawn afresh every call (`noise`) or persisting per actor with a 2 s time constant
(`noise_persistent`), latency 0.3, 1, 2 s, heading error 15, 45 deg, dropped actors 10, 30,
100 % (100 %: every actor predicted standing still, a planner blind to VRU motion). Level 0 of
every axis is the plain oracle (`oracle`), the reference every run is paired with. The runs go through the batch
machinery (`metrics.closed_loop.batch_exec.execute`: one process per run, results kept in
--out/runs/, a re-run skips finished ones; `metrics.closed_loop.batch.write_results` writes
--out/runs.parquet); the page (`metrics.closed_loop.sensitivity_page`) pairs every level against
the oracle with `metrics.closed_loop.compare.paired_table` (95 % percentile bootstrap over the
pairs, `--seed`) and states per score whether it is monotone in the degradation and from which
level the difference is resolved.

Bad input (a scenario that does not load, bad seeds, --workers < 1, an unwritable --out or
--page) is one line and exit 2 before any run; exit 1 when a run failed, else 0.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

from metrics.closed_loop.run import CLOSED_LOOP_VERSION, RunSpec
from sim.closed_loop.pdm_planner import PLANNERS

__all__ = ["Level", "LEVELS", "REFERENCE", "level_specs", "sweep_specs", "main"]

REFERENCE = "oracle"  # the undegraded replay oracle: level 0 of every axis
PERSISTENT_TAU_S = 2.0  # noise_persistent: each actor's velocity error persists ~2 s


@dataclasses.dataclass(frozen=True)
class Level:
    """One degradation level: axis (a key of LEVELS), value (in the axis' unit: m/s, s, deg,
    fraction) and unit (for tables); kind, the degraded_oracle KIND the value sets when it is
    not the axis' name, and extra, more KIND:VALUE items of the spec (noise_persistent: kind
    noise, extra noise_tau:2)."""

    axis: str
    value: float
    unit: str
    kind: str = ""  # the degraded_oracle KIND the value sets ("": the axis' name)
    extra: str = ""  # more KIND:VALUE items of the spec, e.g. "noise_tau:2"

    @property
    def label(self) -> str:
        """Run label, e.g. noise_0p25 (letters, digits and '_' only: it names files)."""
        text = f"{self.value:g}".replace(".", "p")
        return REFERENCE if self.value == 0 else f"{self.axis}_{text}"

    @property
    def spec(self) -> str:
        """Predictor spec: "oracle" at value 0, else LABEL@degraded_oracle=KIND:VALUE[,EXTRA]."""
        if self.value == 0:
            return REFERENCE
        tail = f",{self.extra}" if self.extra else ""
        return f"{self.label}@degraded_oracle={self.kind or self.axis}:{self.value:g}{tail}"


LEVELS: dict[str, tuple[Level, ...]] = {  # axis -> levels, 0 (the oracle) first
    "noise": tuple(Level("noise", k, "m/s") for k in (0.0, 0.1, 0.25, 0.5, 1.0)),
    "noise_persistent": tuple(Level("noise_persistent", k, "m/s", "noise",
                                    f"noise_tau:{PERSISTENT_TAU_S:g}")
                              for k in (0.0, 0.1, 0.25, 0.5, 1.0)),
    # 2 s: beyond the yield planner's 1 s time buffer (PlannerConfig), which absorbs <= 1 s
    "latency": tuple(Level("latency", s, "s") for s in (0.0, 0.3, 1.0, 2.0)),
    "heading": tuple(Level("heading", d, "deg") for d in (0.0, 15.0, 45.0)),
    # 1: every actor predicted standing where it is (a planner blind to motion): the ceiling
    # of what prediction can change in a scenario
    "drop": tuple(Level("drop", f, "fraction") for f in (0.0, 0.1, 0.3, 1.0)),
}


def level_specs(levels: dict = LEVELS) -> list[str]:
    """The distinct predictor specs of `levels`, the oracle first."""
    return list(dict.fromkeys(lv.spec for axis in levels.values() for lv in axis))


def sweep_specs(scenarios: list[str], seeds: list[int], *, duration_s: float, warmup_s: float,
                levels: dict = LEVELS, oracle_passes: int = RunSpec.oracle_passes,
                planner: str = "yield") -> list[RunSpec]:
    """One RunSpec per (scenario, seed, level spec), the oracle's first in every pair."""
    return [RunSpec(sc, sd, p, duration_s, warmup_s, oracle_passes=oracle_passes, planner=planner)
            for sc in scenarios for sd in seeds for p in level_specs(levels)]


class SweepInputError(ValueError):
    """A sweep input is refused before any run (one line)."""


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m metrics.closed_loop.sensitivity",
        description="Closed-loop sensitivity sweep: the replay oracle and the oracle degraded by "
                    "noise, latency, heading error and dropped actors on the same (scenario, "
                    "seed) pairs; every score paired against the oracle with 95 %% bootstrap "
                    "intervals, against the degraded predictor's ADE.")
    p.add_argument("--scenarios", nargs="+", default=["right_hook", "red_runners"])
    p.add_argument("--seeds", nargs="+", default=["0..4"], help='"0..4" ranges and/or lists')
    p.add_argument("--axes", nargs="+", default=list(LEVELS), choices=list(LEVELS),
                   help="degradation axes to sweep (default: all five)")
    p.add_argument("--duration", type=float, default=60.0, help="ego driving s per run (60)")
    p.add_argument("--warmup", type=float, default=20.0, help="SUMO s before the ego enters (20)")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (default 1)")
    p.add_argument("--run-timeout", type=float, default=None, help="per-run wall limit (s)")
    p.add_argument("--out", type=Path, required=True, help="batch folder (runs/, runs.parquet)")
    p.add_argument("--page", type=Path, default=None,
                   help="folder for sensitivity.md and the plots (default: --out)")
    p.add_argument("--place", type=Path, default=None,
                   help="a metrics.batch runs.parquet whose other predictors are placed on the "
                        "plots by their ADE, paired with that batch's oracle on the sweep's pairs")
    p.add_argument("--seed", type=int, default=0, help="bootstrap seed")
    p.add_argument("--oracle-passes", type=int, default=RunSpec.oracle_passes,
                   help="passes every oracle's replayed truth is iterated over, 1..10 (default "
                        "%(default)s; metrics.closed_loop.run)")
    p.add_argument("--planner", choices=PLANNERS, default="yield",
                   help="the ego's planner for every run (metrics.batch --planner; default "
                        "%(default)s)")
    return p


def _check(args) -> list[int]:
    """The seeds once every input is checked; raises SweepInputError (one line)."""
    from metrics.closed_loop.batch import BatchInputError, check_oracle_passes, parse_seeds, validate
    from sim.common.outputs import OutputError, check_out_dir

    try:
        seeds = parse_seeds(args.seeds)
        if args.workers < 1:
            raise SweepInputError(f"--workers: must be >= 1, got {args.workers}")
        if not args.duration > 0 or not args.warmup >= 1:
            raise SweepInputError("--duration must be > 0 and --warmup >= 1")
        check_oracle_passes(args.oracle_passes)
        if args.place is not None and not args.place.is_file():
            raise SweepInputError(f"--place: {args.place}: not a file")
        validate(args.scenarios, level_specs(_levels(args.axes)))
        check_out_dir(args.out)
        check_out_dir(args.page or args.out, "--page")
    except (BatchInputError, OutputError) as e:
        raise SweepInputError(str(e)) from None
    return seeds


def _levels(axes: list[str]) -> dict:
    return {a: LEVELS[a] for a in axes}


def main(argv=None) -> int:
    from metrics.closed_loop.batch import write_results
    from metrics.closed_loop.batch_exec import execute, load_failure, load_result
    from metrics.closed_loop.sensitivity_page import write_page
    from sim.common.errors import one_line
    from sim.common.workers import JobError

    args = build_parser().parse_args(argv)
    try:
        seeds = _check(args)
    except SweepInputError as e:
        print(f"metrics.closed_loop.sensitivity: {one_line(e)}", file=sys.stderr)
        return 2
    levels = _levels(args.axes)
    specs = sweep_specs(args.scenarios, seeds, duration_s=args.duration, warmup_s=args.warmup,
                        levels=levels, oracle_passes=args.oracle_passes, planner=args.planner)
    try:
        summary = execute(specs, args.out, workers=args.workers, run_timeout_s=args.run_timeout)
    except JobError as e:
        print(f"metrics.closed_loop.sensitivity: {e}", file=sys.stderr)
        return e.code
    results = [r for r in (load_result(args.out, s) for s in specs) if r is not None]
    failures = [(s, load_failure(args.out, s) or "no result") for s in specs
                if load_result(args.out, s) is None]
    write_results(results, args.out, failures=failures, counts=summary.line())
    scale = (f"{len(args.scenarios)} scenarios ({', '.join(args.scenarios)}) x {len(seeds)} "
             f"seeds ({min(seeds)}..{max(seeds)}) x {len(level_specs(levels))} predictors = "
             f"{len(specs)} runs ({summary.line()}); {args.duration:g} s episodes after "
             f"{args.warmup:g} s warm-up; every oracle's truth iterated over up to "
             f"{args.oracle_passes} passes; the {args.planner} planner; closed-loop code version "
             f"{CLOSED_LOOP_VERSION}")
    page = write_page(args.out / "runs.parquet", args.page or args.out, levels=levels,
                      scale=scale, seed=args.seed, place=args.place)
    for spec, error in failures:
        print(f"metrics.closed_loop.sensitivity: run {spec.run_id} failed: {error}",
              file=sys.stderr)
    print(f"{summary.line()}\nwrote {page}")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
