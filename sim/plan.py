"""One setup path: a scenario, a user network or a highway-env id resolved once into a plan.

`plan_world(scenario, net=..., backend=...)` reads and checks what a job names (the scenario TOML
once, a net file's XML and sha256 once, a highway-env id) and returns a frozen world plan:

- `SumoPlan`: the `Scenario` (built-in, TOML or `--net` with its default demand); it builds the
  network (`build_net`), the seeded demand (`demand`), the HD map (`load_map`) and opens the
  world (`open`);
- `HighwayPlan`: a highway-env id; `open` starts a `HighwayWorld`.

Both say their `name` (what shard names carry), `backend`, `tracker` (TrackerConfig) and
`default_duration_s`, and give the shard identity for a seed and duration (`identity`). A shard
job adds its seed and duration: `plan_shard(world, seed=..., duration_s=...)` -> `ShardPlan`,
whose `meta(...)` is the meta.json written from the identity alone. `sim.generate` and the
closed-loop env (`sim.closed_loop.env`) both start from here.

Raises (from `plan_world`): ScenarioError (unknown scenario, invalid TOML, missing --net file),
NetBuildError (a net file that is not a complete SUMO network), ValueError (an unsupported
highway-env id or backend).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar, Union

from sim.dataset.identity import file_sha256, shard_identity
from sim.scenario.spec import Scenario
from sim.tracking.config import TrackerConfig
from sim.types import DT_S, World

if TYPE_CHECKING:  # pragma: no cover
    from sim.hdmap import HDMap
    from sim.scenario.demand import SumoInputs

__all__ = ["BACKENDS", "HighwayPlan", "ShardPlan", "SumoPlan", "WorldPlan", "library_versions",
           "plan_shard", "plan_world", "shard_name"]

BACKENDS = ("sumo", "highway-env")
_COLLISION_ARGS = ("--collision.check-junctions", "--collision.action")


def library_versions() -> dict:
    """{package: version} of what decides a shard's bytes ('' for one not installed)."""
    def v(pkg):
        try:
            return importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            return ""
    return {"sumo": v("eclipse-sumo"), "libsumo": v("libsumo"), "package": v("vru-harness"),
            "numpy": v("numpy"), "pyarrow": v("pyarrow"), "highway-env": v("highway-env")}


def shard_name(scenario_name: str, seed: int) -> str:
    """The shard folder name of (scenario, seed), e.g. 'urban_grid_s003'."""
    return f"{scenario_name}_s{int(seed):03d}"


@dataclasses.dataclass(frozen=True)
class SumoPlan:
    """A SUMO world. scenario: after defaults (its `network.net_file` is the user's net, if any);
    net_sha256: sha256 hex of that net file ('' for a generated network); user_net: the `--net`
    path when the scenario was made around it (None for a scenario by name or TOML)."""

    scenario: Scenario
    net_sha256: str = ""
    user_net: Path | None = None
    backend: ClassVar[str] = "sumo"

    @property
    def name(self) -> str:
        return self.scenario.name

    @property
    def tracker(self) -> TrackerConfig:
        return self.scenario.tracker

    @property
    def default_duration_s(self) -> float:
        return float(self.scenario.duration_s)

    @property
    def ego_edges(self) -> tuple[str, ...]:
        """The scenario's `[ego] edges` (() = the route `pick_ego_route` finds)."""
        return tuple(self.scenario.ego.edges)

    def identity(self, *, seed: int, duration_s: float | None) -> dict:
        """The shard identity (sim.dataset.identity) for `seed` and `duration_s` (None: the
        scenario's duration)."""
        return shard_identity(
            backend=self.backend, seed=seed, dt_s=DT_S, versions=library_versions(),
            duration_s=float(duration_s or self.scenario.duration_s),
            scenario=self.scenario.to_dict(), net_sha256=self.net_sha256,
            tracker=dataclasses.asdict(self.scenario.tracker))

    def build_net(self) -> Path:
        """The .net.xml path (a generated network is built once and cached). Raises
        NetBuildError."""
        from sim.scenario.netbuild import build_network

        return build_network(self.scenario)

    def load_map(self, net_file: Path) -> "HDMap":
        from sim.world.sumo_map import load_hdmap

        return load_hdmap(net_file)

    def demand(self, net_file: Path, *, seed: int, workdir: Path, end_s: float,
               ego_collisions: bool = False) -> "SumoInputs":
        """Seeded SUMO inputs with departures over [0, end_s] s, written into `workdir`. With
        `ego_collisions` SUMO checks junction collisions and only warns (the closed loop reads
        its collision list), whatever the scenario says. Raises DemandError."""
        from sim.scenario.demand import build_demand

        inputs = build_demand(self.scenario, net_file, seed=seed, workdir=workdir, end_s=end_s)
        if not ego_collisions:
            return inputs
        args, skip = [], False
        for a in inputs.sumo_args:
            if skip or a in _COLLISION_ARGS:
                skip = not skip
                continue
            args.append(a)
        args += ["--collision.check-junctions", "true", "--collision.action", "warn"]
        return dataclasses.replace(inputs, sumo_args=tuple(args))

    def open(self, *, seed: int, workdir: Path, end_s: float) -> tuple[World, "HDMap"]:
        """(world, map) of one seeded run whose demand spans `end_s` s. Raises NetBuildError,
        DemandError, WorldError."""
        from sim.world.sumo import SumoWorld

        net_file = self.build_net()
        inputs = self.demand(net_file, seed=seed, workdir=workdir, end_s=end_s)
        hdmap = self.load_map(net_file)
        return SumoWorld(inputs, seed=seed), hdmap


@dataclasses.dataclass(frozen=True)
class HighwayPlan:
    """A highway-env world (vehicles only). env_id: a supported id such as 'intersection-v1'."""

    env_id: str
    backend: ClassVar[str] = "highway-env"

    @property
    def name(self) -> str:
        from sim.world.highway import scenario_name

        return scenario_name(self.env_id)

    @property
    def tracker(self) -> TrackerConfig:
        return TrackerConfig()

    @property
    def default_duration_s(self) -> float:
        from sim.world.highway import HIGHWAY_DEFAULT

        return float(HIGHWAY_DEFAULT.default_duration_s)

    def identity(self, *, seed: int, duration_s: float | None) -> dict:
        """The shard identity for `seed` and `duration_s` (None: the backend's default)."""
        return shard_identity(backend=self.backend, seed=seed, duration_s=duration_s,
                              dt_s=DT_S, versions=library_versions(), env_id=self.env_id,
                              tracker=dataclasses.asdict(self.tracker))

    def open(self, *, seed: int, workdir: Path, end_s: float) -> tuple[World, "HDMap"]:
        """(world, map) of one seeded run (`workdir` and `end_s` are not needed here)."""
        from sim.world.highway import HighwayWorld

        world = HighwayWorld(self.env_id, seed=seed)
        return world, world.hdmap


WorldPlan = Union[SumoPlan, HighwayPlan]


def plan_world(scenario: str, *, net: Path | None = None, backend: str = "sumo") -> WorldPlan:
    """Resolve what a job names into a world plan, reading each file once (module docstring).
    `scenario`: a built-in name or TOML path (sumo), a highway-env id (highway-env); ignored
    when `net` (a SUMO .net.xml(.gz) simulated with the default demand) is given."""
    if backend == "highway-env":
        if net is not None:
            raise ValueError("--net needs --backend sumo")
        from sim.world.highway import check_env_id

        return HighwayPlan(check_env_id(scenario))
    if backend != "sumo":
        raise ValueError(f"unknown backend {backend!r} (one of {', '.join(BACKENDS)})")
    from sim.scenario.netbuild import check_net_file
    from sim.scenario.spec import ScenarioError, load_scenario

    if net is not None:
        from sim.scenario.net_demand import scenario_for_user_net

        if not Path(net).is_file():
            raise ScenarioError(f"--net: file not found: {net}")
        check_net_file(net)
        spec = scenario_for_user_net(net)
    else:
        spec = load_scenario(scenario)
    net_file = spec.network.net_file
    if net_file is None:
        return SumoPlan(spec)
    if net is None:
        check_net_file(net_file)
    return SumoPlan(spec, file_sha256(net_file), Path(net) if net is not None else None)


@dataclasses.dataclass(frozen=True)
class ShardPlan:
    """One shard to make: world, seed, duration_s (the simulated seconds, resolved) and the
    shard identity (sim.dataset.identity) it will carry."""

    world: WorldPlan
    seed: int
    duration_s: float
    identity: dict

    @property
    def name(self) -> str:
        return shard_name(self.world.name, self.seed)

    @property
    def ticks(self) -> int:
        return int(round(self.duration_s / DT_S))

    def meta(self, *, counts: dict) -> dict:
        """meta.json's fields (before sim.dataset.identity stamps identity, key and files):
        seed, backend, duration, time step, versions and tracker are read from the identity."""
        ident = self.identity
        net = self.world.user_net if isinstance(self.world, SumoPlan) else None
        return {"scenario": self.world.name, "seed": ident["seed"], "backend": ident["backend"],
                "duration_s": self.duration_s, "ticks": self.ticks, "dt_s": ident["dt_s"],
                "versions": ident["versions"], "net": str(net) if net else "",
                "counts": counts, "tracker": ident["tracker"]}


def plan_shard(world: WorldPlan, *, seed: int, duration_s: float | None) -> ShardPlan:
    """The shard of `world` for `seed` and `duration_s` s (None: the world's default)."""
    return ShardPlan(world, int(seed), float(duration_s or world.default_duration_s),
                     world.identity(seed=seed, duration_s=duration_s))
