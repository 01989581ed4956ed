"""`python -m sim.generate`: run (scenario, seed) simulations, track them, write Parquet shards.

Each (scenario, seed) runs in its own process (libsumo is one simulation per process) and writes
one shard folder atomically. What a job simulates is resolved once (`sim.plan`: the scenario TOML,
a user net or a highway-env id -> world plan, shard identity); the jobs run on the one job runner
(`sim.common.jobs`: a process pool or Ray, workers that die with the main process and use one
BLAS thread). A job holds its shard's lock (sim.dataset.lock) while it works, makes the shard in
a staging folder of its own, stamps the shard identity and file checksums into meta.json
(sim.dataset.identity) and renames it into place. A shard already on disk is reused only when its
content key matches and its checksums verify; one made with other settings is an error naming
what differs (`--overwrite` replaces it); a damaged one is reported and remade. So re-running a
killed command completes only what is missing. See docs/dataset.md.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

from sim.common.errors import one_line
from sim.common.jobs import MAX_WORKERS
from sim.common.jobs import run_jobs as run_on_workers
from sim.common.outputs import OutputError, check_out_dir
from sim.common.seeds import MAX_SEED, SeedsAction
from sim.common.workers import JobError
from sim.dataset import ShardWriter, is_complete
from sim.dataset.counts import ShardCounts
from sim.dataset.identity import check_shard, stamp_shard
from sim.dataset.lock import clean_stale, publish, shard_lock, stage_dir
from sim.plan import ShardPlan, plan_shard, plan_world, shard_name
from sim.types import DT_S

__all__ = ["JobError", "ShardJob", "ShardSummary", "build_parser", "generate_shard",
           "job_identity", "job_shard_name", "main", "plan_job", "run_job", "run_jobs",
           "shard_name"]


@dataclasses.dataclass(frozen=True)
class ShardJob:
    """One (scenario, seed) to simulate and where to write it. `scenario` is a built-in name or
    a TOML path (a highway-env id with backend "highway-env"); `net`, when given, replaces the
    scenario's network with a user .net.xml and default demand; duration_s None: the
    scenario's (or backend's) duration."""

    scenario: str
    seed: int
    duration_s: float | None
    out_dir: Path
    net: Path | None = None
    backend: str = "sumo"
    position: int = 0
    progress: bool = True
    overwrite: bool = False  # replace a shard made with other settings
    wait: bool = True        # wait for another writer of the same shard (else fail)


@dataclasses.dataclass(frozen=True)
class ShardSummary:
    """One job's result: shard name, skipped (already present), actors / samples per type,
    ticks simulated, wall seconds."""

    name: str
    skipped: bool
    actors: dict
    samples: dict
    ticks: int
    wall_s: float


def plan_job(job: ShardJob) -> ShardPlan:
    """The job's shard plan (`sim.plan`), reading its scenario once. Raises ScenarioError,
    NetBuildError, ValueError."""
    world = plan_world(job.scenario, net=job.net, backend=job.backend)
    return plan_shard(world, seed=job.seed, duration_s=job.duration_s)


def job_shard_name(job: ShardJob) -> str:
    """The shard folder name a job writes (known before any simulation starts)."""
    return plan_job(job).name


def job_identity(job: ShardJob) -> dict:
    """The shard identity (sim.dataset.identity) the job's shard will carry: scenario spec after
    defaults, net file sha256, seed, duration, tracker settings, versions."""
    return plan_job(job).identity


def generate_shard(job: ShardJob, *, on_tick: Callable[[int], None] | None = None) -> ShardSummary:
    """Simulate and track one (scenario, seed) and stream its shard to disk (`ShardWriter.stream`:
    a row group every ROW_GROUP_TICKS ticks into a staging folder renamed at the end and removed
    on any failure), so memory stays flat whatever the duration. Runs in a child process.
    `on_tick(ticks_done)`, when given, is called after every tick (benchmarks/memory.py)."""
    return _generate(job, plan_job(job), on_tick)


def _generate(job: ShardJob, plan: ShardPlan, on_tick=None) -> ShardSummary:
    from tqdm import tqdm

    from sim.tracking.tracker import Tracker

    start = time.perf_counter()
    if is_complete(job.out_dir / plan.name):
        return ShardSummary(plan.name, True, {}, {}, 0, 0.0)
    with tempfile.TemporaryDirectory(prefix="vru-gen-") as workdir:
        world, hdmap = plan.world.open(seed=plan.seed, workdir=Path(workdir),
                                       end_s=plan.duration_s)
        tracker = Tracker(plan.world.tracker, seed=plan.seed)
        counts = ShardCounts()
        with ShardWriter.stream(job.out_dir, plan.name, on_flush=counts.add) as writer:
            with world, tqdm(total=plan.ticks, desc=plan.name, position=job.position, leave=True,
                             disable=not job.progress, unit="tick", dynamic_ncols=True) as bar:
                for k in range(plan.ticks):
                    tick = world.step()
                    trk = tracker.step(tick.t_s, tick.actors)
                    writer.add_tick(tick.frame, tick.t_s, tick.actors, trk, tick.signals)
                    bar.update(1)
                    if tick.frame % 20 == 0:
                        bar.set_postfix(alive=tick.actors.num, refresh=False)
                    if on_tick is not None:
                        on_tick(k + 1)
                teleports, collisions = world.teleports, world.collisions
            writer.flush()
            counts.close()
            writer.finish(hdmap, plan.meta(counts={
                "actors": counts.actors, "rows": writer.rows, "teleports": int(teleports),
                "collisions": int(collisions)}))
    return ShardSummary(plan.name, False, counts.actors, counts.samples, plan.ticks,
                        time.perf_counter() - start)


def run_job(job: ShardJob) -> ShardSummary:
    """One job under its shard's lock: reuse a verified shard, refuse one made with other
    settings (unless job.overwrite), remake a damaged one; else simulate into a private staging
    folder and publish atomically. Every failure is raised as a one-line JobError."""
    try:
        return _run_planned((job, plan_job(job)))
    except Exception as e:  # noqa: BLE001 - one picklable line for the main process
        if isinstance(e, JobError):
            raise
        raise JobError(f"{type(e).__name__}: {e}") from None


def run_planned(task: tuple[ShardJob, ShardPlan]) -> ShardSummary:
    """`run_job` of a job whose plan is already resolved (the worker entry point)."""
    try:
        return _run_planned(task)
    except Exception as e:  # noqa: BLE001 - one picklable line for the main process
        if isinstance(e, JobError):
            raise
        raise JobError(f"{type(e).__name__}: {e}") from None


def _run_planned(task: tuple[ShardJob, ShardPlan]) -> ShardSummary:
    job, plan = task
    out_dir = Path(job.out_dir)
    final = out_dir / plan.name
    with shard_lock(out_dir, plan.name, wait=job.wait):
        clean_stale(out_dir, plan.name)
        check = check_shard(final, plan.identity)
        if check.state == "present":
            return ShardSummary(plan.name, True, {}, {}, 0, 0.0)
        if check.state in ("different", "unkeyed") and not job.overwrite:
            raise JobError(f"{check.detail}; --overwrite replaces it", 2)
        if check.state == "corrupt":
            print(f"sim.generate: {check.detail}; remaking it", file=sys.stderr, flush=True)
        stage = stage_dir(out_dir, plan.name)
        try:
            summary = _generate(dataclasses.replace(job, out_dir=stage), plan)
            stamp_shard(stage / plan.name, plan.identity)
            publish(stage / plan.name, final)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    return summary


def _first_error(outcomes, tasks) -> list[ShardSummary]:
    """The summaries, or the first failed job's JobError (in job order) naming its shard."""
    for o, (_, plan) in zip(outcomes, tasks):
        if not o.ok:
            message = str(o.error)
            raise JobError(message if plan.name in message else f"shard {plan.name}: {message}",
                           o.error.code)
    return [o.value for o in outcomes]


def run_jobs(jobs: list[ShardJob], workers: int = 1, *, plans: list[ShardPlan] | None = None,
             ray: bool = False, ray_address: str | None = None,
             progress: bool = True) -> list[ShardSummary]:
    """Run every job (`run_job`) on the job runner (`sim.common.jobs`): each in a fresh process,
    `workers` at a time, or as Ray tasks (a local Ray with `workers` CPUs, or the cluster at
    `ray_address`). `plans`: the jobs' plans when already resolved. Raises the first failed
    job's JobError (in job order) after every job has ended."""
    plans = plans if plans is not None else [plan_job(j) for j in jobs]
    if ray or ray_address:  # per-shard bars would come from many nodes at once: one bar
        jobs = [dataclasses.replace(j, out_dir=Path(j.out_dir).resolve(), progress=False)
                for j in jobs]
    tasks = list(zip(jobs, plans))
    outcomes = run_on_workers(run_planned, tasks, workers=workers, ray=ray,
                              ray_address=ray_address,
                              progress="shards (ray)" if (ray or ray_address) and progress
                              else None)
    return _first_error(outcomes, tasks)


MAX_DURATION_S = 86400.0   # one simulated day per shard


def _print_summary(summaries: list[ShardSummary], wall_s: float) -> None:
    made = [s for s in summaries if not s.skipped]
    skipped = [s.name for s in summaries if s.skipped]
    print(f"\n{len(made)} shard(s) written, {len(skipped)} already present"
          + (f" ({', '.join(skipped)})" if skipped else "") + f", {wall_s:.1f} s wall")
    if not made:
        return
    types = sorted({k for s in made for k in (*s.actors, *s.samples)})
    print(f"{'shard':<28}{'ticks':>7}  " + "".join(f"{t + ' actors/samples':>28}" for t in types))
    for s in made:
        print(f"{s.name:<28}{s.ticks:>7}  " + "".join(
            f"{str(s.actors.get(t, 0)) + ' / ' + str(s.samples.get(t, 0)):>28}" for t in types))
    tot = {t: sum(s.samples.get(t, 0) for s in made) for t in types}
    print("samples (1 s tracked history + 6 s future): "
          + ", ".join(f"{t} {n}" for t, n in tot.items()))


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (no usage block), exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {one_line(message)} (see --help)\n")


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(
        prog="python -m sim.generate",
        description="Simulate scenarios in SUMO (or highway-env), run the synthetic perception + UKF "
                    "tracker, and write one Parquet shard per (scenario, seed). A shard already "
                    "in --out is reused only when it was made from the same settings (content "
                    "key in meta.json) and its checksums verify; one made with other settings "
                    "stops the run (use --overwrite), a damaged one is remade.",
        epilog="Example: python -m sim.generate --scenario urban_grid --seeds 0 1 2 --duration 600 "
               "--out data/urban --workers 2")
    p.add_argument("--scenario", default=None,
                   help="built-in scenario name (see --list) or a scenario .toml path; with "
                        "--backend highway-env a highway-env id such as intersection-v1")
    p.add_argument("--net", type=Path, default=None,
                   help="any SUMO .net.xml(.gz): simulate it with the default demand instead of a "
                        "scenario (not with --scenario)")
    p.add_argument("--seeds", action=SeedsAction, nargs="+", default=(0,),
                   help=f"one shard per seed, each in 0..{MAX_SEED}")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds per shard, at most "
                        f"{MAX_DURATION_S:g} (default: the scenario's duration)")
    p.add_argument("--out", type=Path, required=False, help="dataset folder (created)")
    p.add_argument("--workers", type=int, default=1,
                   help=f"parallel processes, 1..{MAX_WORKERS} (default 1)")
    p.add_argument("--ray", action="store_true",
                   help="run the shard jobs as Ray tasks: a local Ray instance with --workers "
                        "CPUs, listening on 127.0.0.1 only and shut down at the end (pip "
                        "install '.[ray]'); same shard bytes as the process pool")
    p.add_argument("--ray-address", default=None, metavar="HOST:PORT",
                   help="join this Ray cluster instead (implies --ray); --out must then be a "
                        "folder every node sees at the same path (docs/dataset.md)")
    p.add_argument("--backend", choices=("sumo", "highway-env"), default="sumo")
    p.add_argument("--overwrite", action="store_true",
                   help="replace shards in --out that were made with other settings")
    p.add_argument("--no-wait", action="store_true",
                   help="fail instead of waiting when another process is writing the same shard")
    p.add_argument("--list", action="store_true", help="list the built-in scenarios and exit")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def _check_args(args) -> str:
    """'' or the one-line complaint about the command-line values."""
    if args.out is None:
        return "--out DIR is required"
    if args.net is not None and args.scenario is not None:
        return "--net and --scenario exclude each other (--net simulates a bare network)"
    if args.net is not None and args.backend != "sumo":
        return "--net needs --backend sumo"
    if (d := args.duration) is not None and not (math.isfinite(d) and DT_S <= d <= MAX_DURATION_S):
        return f"--duration must be between {DT_S:g} and {MAX_DURATION_S:g} s, got {d}"
    if not 1 <= args.workers <= MAX_WORKERS:
        return f"--workers must be in 1..{MAX_WORKERS}, got {args.workers}"
    return ""


def _precheck(jobs: list[ShardJob], plans: list[ShardPlan]) -> str:
    """'' or the first shard in the way: made with other settings (without --overwrite)."""
    clash = []
    for job, plan in zip(jobs, plans):
        check = check_shard(Path(job.out_dir) / plan.name, plan.identity, verify=False)
        if check.state in ("different", "unkeyed") and not job.overwrite:
            clash.append(check.detail)
    if not clash:
        return ""
    return clash[0] + (f" (and {len(clash) - 1} more shard(s))" if len(clash) > 1 else "") \
        + "; --overwrite replaces it"


def main(argv=None) -> int:
    from sim.scenario.netbuild import NetBuildError
    from sim.scenario.spec import DEFAULT_SCENARIO, ScenarioError, list_scenarios

    args = build_parser().parse_args(argv)
    if args.list:
        for name in list_scenarios():
            print(name + (" (default)" if name == DEFAULT_SCENARIO else ""))
        return 0

    def fail(message: str, code: int = 2) -> int:
        print(f"sim.generate: {one_line(message)}", file=sys.stderr)
        return code

    if problem := _check_args(args):
        return fail(problem)
    scenario = args.scenario or DEFAULT_SCENARIO
    seeds = list(dict.fromkeys(args.seeds))  # a seed given twice is one shard
    jobs = [ShardJob(scenario, s, args.duration, args.out, args.net, args.backend,
                     position=i % args.workers, progress=not args.no_progress,
                     overwrite=args.overwrite, wait=not args.no_wait)
            for i, s in enumerate(seeds)]
    try:
        world = plan_world(scenario, net=args.net, backend=args.backend)  # read once, checked
        plans = [plan_shard(world, seed=j.seed, duration_s=j.duration_s) for j in jobs]
        if args.ray_address:
            from sim.common.jobs import check_ray_address

            check_ray_address(args.ray_address)
        check_out_dir(args.out)
        if problem := _precheck(jobs, plans):
            return fail(problem)
    except (ScenarioError, NetBuildError, OutputError, ValueError, OSError, JobError) as e:
        return fail(str(e))
    start = time.perf_counter()
    try:
        if args.ray or args.ray_address:
            summaries = run_jobs(jobs, args.workers, plans=plans, ray=True,
                                 ray_address=args.ray_address, progress=not args.no_progress)
        else:
            summaries = run_jobs(jobs, args.workers, plans=plans)
    except JobError as e:
        return fail(str(e), e.code)
    except Exception as e:  # the runner itself failing (e.g. no process could be started)
        return fail(f"{type(e).__name__}: {e}", 1)
    _print_summary(summaries, time.perf_counter() - start)
    return 0


if __name__ == "__main__":
    sys.exit(main())
