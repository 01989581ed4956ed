"""Determinism checks the tests call: run a seeded thing twice with one seed and compare.

Moved out of the library (issue 20): `check_demand_deterministic` (was in sim.scenario.demand),
`check_tracker_determinism` (sim.tracking.tracker) and `check_env_determinism`
(sim.closed_loop.env). Each raises AssertionError naming what differs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from sim.scenario.demand import SumoInputs, build_demand
from sim.scenario.spec import Scenario
from sim.tracking.tracker import TRACKER_DEFAULT, TrackedFrame, Tracker, TrackerConfig

__all__ = ["check_demand_deterministic", "check_env_determinism", "check_tracker_determinism"]


def check_demand_deterministic(scenario: Scenario, net_file: Path, *, seed: int,
                               workdir: Path) -> SumoInputs:
    """Build the demand twice with one seed (in workdir/a and workdir/b) and raise
    AssertionError unless every written file has the same bytes. Returns the first inputs."""
    first = build_demand(scenario, net_file, seed=seed, workdir=Path(workdir) / "a")
    second = build_demand(scenario, net_file, seed=seed, workdir=Path(workdir) / "b")
    files_a = first.route_files + first.additional_files
    files_b = second.route_files + second.additional_files
    if [p.name for p in files_a] != [p.name for p in files_b]:
        raise AssertionError(f"demand files differ: {files_a} vs {files_b}")
    for a, b in zip(files_a, files_b):
        if a.read_bytes() != b.read_bytes():
            raise AssertionError(f"demand not deterministic for seed {seed}: {a.name} differs")
    if first.sumo_args != second.sumo_args:
        raise AssertionError("sumo_args differ between two builds with one seed")
    return first


def check_tracker_determinism(frames, config: TrackerConfig = TRACKER_DEFAULT, *,
                              seed: int = 0) -> None:
    """Run two Trackers with one seed over `frames` (iterable of (t_s, ActorStates)) and compare
    every output array byte for byte; raises AssertionError naming the tick and field."""
    frames = list(frames)
    a, b = Tracker(config, seed=seed), Tracker(config, seed=seed)
    for k, (t_s, states) in enumerate(frames):
        fa, fb = a.step(t_s, states), b.step(t_s, states)
        for f in dataclasses.fields(TrackedFrame):
            va, vb = getattr(fa, f.name), getattr(fb, f.name)
            if va.dtype != vb.dtype or va.shape != vb.shape or va.tobytes() != vb.tobytes():
                raise AssertionError(f"tick {k}: TrackedFrame.{f.name} differs between runs")


def check_env_determinism(env, *, seed: int, steps: int = 20) -> None:
    """Reset `env` (a VRUHarnessEnv) twice with `seed`, drive `steps` ticks with a fixed action
    sequence and raise AssertionError naming the step and key where the observations differ."""
    actions = np.random.default_rng(seed).uniform(-2.0, 2.0, size=(steps, 1)).astype(np.float32)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=seed)
        seq = [obs]
        for a in actions:
            obs, *_ = env.step(a)
            seq.append(obs)
        runs.append(seq)
    for k, (a, b) in enumerate(zip(*runs)):
        for key in a:
            if not np.array_equal(a[key], b[key]):
                raise AssertionError(f"step {k}: observation {key!r} differs between resets")
