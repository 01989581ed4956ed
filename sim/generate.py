"""`python -m sim.generate`: run (scenario, seed) simulations, track them, write Parquet shards.

Each (scenario, seed) runs in its own process (libsumo is one simulation per process) and writes
one shard folder atomically. A job holds its shard's lock (sim.dataset.lock) while it works, makes
the shard in a staging folder of its own, stamps the shard identity and file checksums into
meta.json (sim.dataset.identity) and renames it into place. A shard already on disk is reused
only when its content key matches and its checksums verify; one made with other settings is an
error naming what differs (`--overwrite` replaces it); a damaged one is reported and remade. So
re-running a killed command completes only what is missing. Workers die with the main process
(PR_SET_PDEATHSIG on Linux, a parent watchdog elsewhere). See docs/dataset.md.

Length: the shard job (identity, lock, staging, publish) and its command line (checks before
any process starts, the process pool or Ray, the summary) are one concept; the CLI part alone
would import all of the rest.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import math
import multiprocessing
import os
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import TYPE_CHECKING, Callable


from sim.common.seeds import SeedsAction
from sim.dataset import ShardWriter, is_complete
from sim.dataset.counts import ShardCounts
from sim.dataset.identity import check_shard, file_sha256, shard_identity, stamp_shard
from sim.dataset.lock import clean_stale, publish, shard_lock, stage_dir
from sim.common.outputs import OutputError, check_out_dir
from sim.types import DT_S, World
from sim.common.workers import ONE_THREAD_ENV, JobError, die_with_parent

if TYPE_CHECKING:  # pragma: no cover
    from sim.hdmap import HDMap
    from sim.tracking.tracker import TrackerConfig

__all__ = ["JobError", "ShardJob", "ShardSummary", "generate_shard", "job_identity", "main",
           "run_job", "run_jobs", "shard_name"]

MAX_DURATION_S = 86400.0   # one simulated day per shard
MAX_SEED = 2**31 - 1       # SUMO's --seed is a C int
MAX_WORKERS = 256


@dataclasses.dataclass(frozen=True)
class ShardJob:
    """One (scenario, seed) to simulate. `scenario` is a built-in name or a TOML path; `net`, when
    given, replaces the scenario's network with a user .net.xml and default demand."""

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
    name: str
    skipped: bool
    actors: dict
    samples: dict
    ticks: int
    wall_s: float


def shard_name(scenario_name: str, seed: int) -> str:
    return f"{scenario_name}_s{int(seed):03d}"


def _versions() -> dict:
    def v(pkg):
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return ""
    return {"sumo": v("eclipse-sumo"), "libsumo": v("libsumo"), "package": v("vru-harness"),
            "numpy": v("numpy"), "pyarrow": v("pyarrow"), "highway-env": v("highway-env")}


def _scenario(job: ShardJob):
    """The job's Scenario (SUMO backend) or None (highway-env)."""
    if job.backend != "sumo":
        return None
    from sim.scenario.net_demand import scenario_for_user_net
    from sim.scenario.spec import load_scenario

    return scenario_for_user_net(job.net) if job.net else load_scenario(job.scenario)


def job_scenario_name(job: ShardJob) -> str:
    """The scenario name a job's shard carries (known before any simulation starts)."""
    scenario = _scenario(job)
    if scenario is None:
        from sim.world.highway import scenario_name

        return scenario_name(job.scenario)
    return scenario.name


def job_shard_name(job: ShardJob) -> str:
    """The shard folder name a job writes."""
    return shard_name(job_scenario_name(job), job.seed)


def job_identity(job: ShardJob) -> dict:
    """The shard identity (sim.dataset.identity) the job's shard will carry: scenario spec after
    defaults, net file sha256, seed, duration, tracker settings, versions."""
    from sim.tracking.tracker import TrackerConfig

    scenario = _scenario(job)
    if scenario is None:
        return shard_identity(backend=job.backend, seed=job.seed, duration_s=job.duration_s,
                              dt_s=DT_S, versions=_versions(), env_id=job.scenario,
                              tracker=dataclasses.asdict(TrackerConfig()))
    net = scenario.network.net_file
    return shard_identity(
        backend=job.backend, seed=job.seed, duration_s=float(job.duration_s or scenario.duration_s),
        dt_s=DT_S, versions=_versions(), scenario=scenario.to_dict(),
        net_sha256=file_sha256(net) if net is not None else "",
        tracker=dataclasses.asdict(scenario.tracker))


def _open_world(job: ShardJob, workdir: Path,
                duration_s: float | None) -> tuple[World, "HDMap", "TrackerConfig", float]:
    """(world, hdmap, tracker config, default duration) for the job's backend."""
    from sim.world.sumo_map import load_hdmap
    from sim.tracking.tracker import TrackerConfig

    scenario = _scenario(job)
    if scenario is None:
        from sim.world.highway import HighwayWorld

        world = HighwayWorld(job.scenario, seed=job.seed)
        return world, world.hdmap, TrackerConfig(), world.default_duration_s
    from sim.scenario.demand import build_demand
    from sim.scenario.netbuild import build_network
    from sim.world.sumo import SumoWorld

    net_file = build_network(scenario)
    inputs = build_demand(scenario, net_file, seed=job.seed, workdir=workdir,
                          end_s=duration_s or scenario.duration_s)
    hdmap = load_hdmap(net_file)
    return SumoWorld(inputs, seed=job.seed), hdmap, scenario.tracker, scenario.duration_s


def generate_shard(job: ShardJob, *, on_tick: Callable[[int], None] | None = None) -> ShardSummary:
    """Simulate and track one (scenario, seed) and stream its shard to disk (`ShardWriter.stream`:
    a row group every ROW_GROUP_TICKS ticks into a staging folder renamed at the end and removed
    on any failure), so memory stays flat whatever the duration. Runs in a child process.
    `on_tick(ticks_done)`, when given, is called after every tick (benchmarks/memory.py)."""
    from tqdm import tqdm

    from sim.tracking.tracker import Tracker

    start = time.perf_counter()
    name = job_scenario_name(job)
    out_name = shard_name(name, job.seed)
    if is_complete(job.out_dir / out_name):
        return ShardSummary(out_name, True, {}, {}, 0, 0.0)
    with tempfile.TemporaryDirectory(prefix="vru-gen-") as workdir:
        world, hdmap, tracker_cfg, default_duration = _open_world(job, Path(workdir),
                                                                  job.duration_s)
        duration = float(job.duration_s or default_duration)
        ticks = int(round(duration / DT_S))
        tracker = Tracker(tracker_cfg, seed=job.seed)
        counts = ShardCounts()
        with ShardWriter.stream(job.out_dir, out_name, on_flush=counts.add) as writer:
            with world, tqdm(total=ticks, desc=out_name, position=job.position, leave=True,
                             disable=not job.progress, unit="tick", dynamic_ncols=True) as bar:
                for k in range(ticks):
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
            meta = {"scenario": name, "seed": int(job.seed), "backend": job.backend,
                    "duration_s": duration, "ticks": ticks, "dt_s": DT_S,
                    "versions": _versions(), "net": str(job.net) if job.net else "", "counts": {
                        "actors": counts.actors, "rows": writer.rows, "teleports": int(teleports),
                        "collisions": int(collisions)},
                    "tracker": dataclasses.asdict(tracker_cfg)}
            writer.finish(hdmap, meta)
    return ShardSummary(out_name, False, counts.actors, counts.samples, ticks,
                        time.perf_counter() - start)


def run_job(job: ShardJob) -> ShardSummary:
    """One job under its shard's lock: reuse a verified shard, refuse one made with other
    settings (unless job.overwrite), remake a damaged one; else simulate into a private staging
    folder and publish atomically. Every failure is raised as a one-line JobError."""
    try:
        return _run_job(job)
    except Exception as e:  # noqa: BLE001 - one picklable line for the main process
        if isinstance(e, JobError):
            raise
        raise JobError(f"{type(e).__name__}: {e}") from None


def _run_job(job: ShardJob) -> ShardSummary:
    name = job_shard_name(job)
    identity = job_identity(job)
    out_dir = Path(job.out_dir)
    final = out_dir / name
    with shard_lock(out_dir, name, wait=job.wait):
        clean_stale(out_dir, name)
        check = check_shard(final, identity)
        if check.state == "present":
            return ShardSummary(name, True, {}, {}, 0, 0.0)
        if check.state in ("different", "unkeyed") and not job.overwrite:
            raise JobError(f"{check.detail}; --overwrite replaces it", 2)
        if check.state == "corrupt":
            print(f"sim.generate: {check.detail}; remaking it", file=sys.stderr, flush=True)
        stage = stage_dir(out_dir, name)
        try:
            summary = generate_shard(dataclasses.replace(job, out_dir=stage))
            stamp_shard(stage / name, identity)
            publish(stage / name, final)
        finally:
            shutil.rmtree(stage, ignore_errors=True)
    return summary


def run_jobs(jobs: list[ShardJob], workers: int = 1) -> list[ShardSummary]:
    """Run every job (`run_job`), each in a fresh process, `workers` at a time."""
    os.environ.update(ONE_THREAD_ENV)  # spawned children inherit it
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=max(1, workers), mp_context=ctx, max_tasks_per_child=1,
                             initializer=die_with_parent, initargs=(os.getpid(),)) as pool:
        return list(pool.map(run_job, jobs))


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
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see --help)\n")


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
                        "CPUs (pip install '.[ray]'); same shard bytes as the process pool")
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
    bad = [s for s in args.seeds if not 0 <= s <= MAX_SEED]
    if bad:
        return f"--seeds must be in 0..{MAX_SEED}, got {bad[0]}"
    return ""


def _precheck(jobs: list[ShardJob]) -> str:
    """'' or the first shard in the way: made with other settings (without --overwrite)."""
    clash = []
    for job in jobs:
        check = check_shard(Path(job.out_dir) / job_shard_name(job), job_identity(job),
                            verify=False)
        if check.state in ("different", "unkeyed") and not job.overwrite:
            clash.append(check.detail)
    if not clash:
        return ""
    return clash[0] + (f" (and {len(clash) - 1} more shard(s))" if len(clash) > 1 else "") \
        + "; --overwrite replaces it"


def main(argv=None) -> int:
    from sim.scenario.netbuild import NetBuildError, check_net_file
    from sim.scenario.spec import DEFAULT_SCENARIO, ScenarioError, list_scenarios, load_scenario

    args = build_parser().parse_args(argv)
    if args.list:
        for name in list_scenarios():
            print(name + (" (default)" if name == DEFAULT_SCENARIO else ""))
        return 0

    def fail(message: str, code: int = 2) -> int:
        print(f"sim.generate: {' '.join(message.split())}", file=sys.stderr)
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
        if args.backend == "sumo" and args.net is None:
            spec = load_scenario(scenario)  # validate before any process starts
            if spec.network.net_file is not None:
                check_net_file(spec.network.net_file)
        if args.net is not None:
            if not args.net.is_file():
                raise ScenarioError(f"--net: file not found: {args.net}")
            check_net_file(args.net)
        if args.backend == "highway-env":
            from sim.world.highway import check_env_id

            check_env_id(scenario)
        if args.ray_address:
            from sim.common.ray_jobs import check_ray_address

            check_ray_address(args.ray_address)
        check_out_dir(args.out)
        if problem := _precheck(jobs):
            return fail(problem)
    except (ScenarioError, NetBuildError, OutputError, ValueError, OSError, JobError) as e:
        return fail(str(e))
    start = time.perf_counter()
    try:
        if args.ray or args.ray_address:
            from sim.common.ray_jobs import run_jobs_ray

            summaries = run_jobs_ray(run_job, jobs, args.workers, args.ray_address,
                                     progress=not args.no_progress)
        else:
            summaries = run_jobs(jobs, args.workers)
    except JobError as e:
        return fail(str(e), e.code)
    except Exception as e:  # a worker killed (BrokenProcessPool) or the pool failing
        return fail(f"{type(e).__name__}: {e}", 1)
    _print_summary(summaries, time.perf_counter() - start)
    return 0


if __name__ == "__main__":
    sys.exit(main())
