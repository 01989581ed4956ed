"""SUMO-backed world: one libsumo simulation per process, ground truth per 0.1 s tick.

Conventions are converted here, once: SUMO's angle (degrees clockwise from north) becomes a heading
in radians counter-clockwise from +x, and SUMO's vehicle / bicycle / person position (front-bumper
centre) becomes the bounding-box centroid by shifting back by length/2 along the heading.
"""

from __future__ import annotations

import dataclasses
import gzip
import tempfile
from pathlib import Path

import numpy as np

from sim.types import ActorStates, ActorType, SignalStates, sumo_angle_to_heading
from sim.world.vru_motion import HALF_STEP_S, VruMotion

__all__ = ["SumoWorld", "WorldError", "WorldTick", "sumo_step_s"]

_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED = 0x42, 0x43, 0x40
_TL_STATE = 0x20
_ACTIVE = []  # the one live world of this process (libsumo is one simulation per process)


class WorldError(RuntimeError):
    """SUMO failed: bad network or routes, a routing failure, too many teleports."""


@dataclasses.dataclass(frozen=True)
class WorldTick:
    """Ground truth at one tick: frame number (0 = first step), time in s, actors, signals."""

    frame: int
    t_s: float
    actors: ActorStates
    signals: SignalStates


def _check_net(net_file: Path) -> None:
    """Fail early on what crashes libsumo outright (a net without edges segfaults SUMO 1.28)."""
    if not net_file.is_file():
        raise WorldError(f"{net_file}: network file not found")
    opener = gzip.open if net_file.suffix == ".gz" else open
    with opener(net_file, "rt", errors="replace") as f:
        head = f.read(1 << 20)
    if "<edge" not in head:
        raise WorldError(f"{net_file}: not a SUMO network with edges")


def sumo_step_s(inputs) -> float:
    """SUMO's step length (s) for `inputs`: 0.1 (one step a tick), or the motion layer's
    half-step when `inputs.vru_motion` is set (two steps a tick: SUMO's plan, then the layer's
    move)."""
    return 0.1 if getattr(inputs, "vru_motion", None) is None else HALF_STEP_S


def _libsumo():
    import libsumo

    return libsumo


class SumoWorld:
    """A running libsumo simulation.

    `SumoWorld(inputs, seed=...)` starts SUMO with `inputs` (a `sim.scenario.demand.SumoInputs`: net file,
    route files, additional files, extra options). Each `step()` advances 0.1 s and returns a
    `WorldTick`. Use as a context manager or call `close()`. Raises WorldError on SUMO failures.
    `max_teleports` bounds SUMO teleports (jams) before the run is declared broken. When
    `inputs.vru_motion` is set (a `VruMotionSpec`), SUMO runs 0.05 s half-steps and the motion
    layer moves pedestrians and bicycles between them (sim.world.vru_motion).

    Implements `sim.types.World`: `frame`, `t_s`, `teleports` (SUMO's starting teleports so far),
    `collisions` (always 0: SUMO resolves collisions itself with its --collision.action, and the
    world removes no actor; the closed-loop env reads SUMO's collision records of the tick's
    SUMO steps from `tick_collisions`, and arrivals from `tick_arrived_ids`).
    """

    def __init__(self, inputs, *, seed: int, max_teleports: int = 50, ego_id: str | None = None):
        if _ACTIVE:
            raise WorldError("a SUMO simulation is already running in this process (libsumo allows "
                             "one per process; close it first or use another process)")
        self.inputs = inputs
        self.seed = int(seed)
        self.max_teleports = int(max_teleports)
        self.ego_id = ego_id
        self.frame = -1
        self.teleports = 0
        # what SUMO reported over the SUMO steps of the last tick (two while the motion layer runs
        # half-steps: an arrival or a collision in the first would be lost reading only the last)
        self.tick_arrived_ids: tuple[str, ...] = ()
        self.tick_collisions: tuple = ()  # libsumo collision records
        self.collisions = 0
        self._meta: dict[str, tuple[int, float, float]] = {}  # id -> (type, length, width)
        self._signal_rows: dict[tuple, tuple[np.ndarray, np.ndarray]] = {}  # by state lengths
        self._lane_length: dict[str, float] = {}  # lane id -> m (the motion layer's guard)
        self._turns_back: dict[tuple[str, str], bool] = {}  # (person, edge) -> walk turns back after it
        self._traci = _libsumo()
        motion = getattr(inputs, "vru_motion", None)
        self._motion = None if motion is None else VruMotion(motion, seed=self.seed)
        self._start()
        _ACTIVE.append(self)
        self._tls_ids = tuple(self._traci.trafficlight.getIDList())
        for tls in self._tls_ids:
            self._traci.trafficlight.subscribe(tls, [_TL_STATE])

    @property
    def traci(self):
        """The libsumo module, for callers that drive SUMO directly (ego control)."""
        return self._traci

    @property
    def net_file(self) -> Path:
        return Path(self.inputs.net_file)

    def _command(self) -> list[str]:
        cmd = ["sumo", "-n", str(self.inputs.net_file)]
        if self.inputs.route_files:
            cmd += ["-r", ",".join(str(p) for p in self.inputs.route_files)]
        if self.inputs.additional_files:
            cmd += ["-a", ",".join(str(p) for p in self.inputs.additional_files)]
        cmd += list(self.inputs.sumo_args)
        if "--seed" not in cmd:
            cmd += ["--seed", str(self.seed)]
        for flag, value in (("--step-length", "0.1"), ("--no-step-log", "true"),
                            ("--no-warnings", "true")):
            if flag not in cmd:
                cmd += [flag, value]
        if self._motion is not None:  # two half-steps a tick: SUMO's plan, then the layer's move
            cmd[cmd.index("--step-length") + 1] = f"{sumo_step_s(self.inputs):g}"
        return cmd

    def _start(self) -> None:
        _check_net(Path(self.inputs.net_file))
        log = tempfile.NamedTemporaryFile(prefix="sumo-err-", suffix=".log", delete=False)
        log.close()
        self._error_log = Path(log.name)
        try:
            self._traci.start(self._command() + ["--error-log", str(self._error_log)])
        except Exception as e:
            raise WorldError(f"SUMO failed to start on {self.inputs.net_file}: "
                             f"{self._sumo_error() or e}") from None
        step = self._traci.simulation.getDeltaT()
        want = sumo_step_s(self.inputs)
        if abs(step - want) > 1e-9:
            self.close()
            raise WorldError(f"SUMO step length is {step} s; the harness runs at {want:g} s")

    def _sumo_error(self) -> str:
        """Last error line SUMO wrote to its error log ('' if none)."""
        try:
            lines = [ln.strip() for ln in self._error_log.read_text().splitlines() if ln.strip()]
        except OSError:
            return ""
        errors = [ln for ln in lines if ln.startswith("Error")]
        return (errors or lines or [""])[-1]

    def __enter__(self) -> "SumoWorld":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """End the simulation (idempotent)."""
        if self in _ACTIVE:
            _ACTIVE.remove(self)
            try:
                self._traci.close()
            except Exception:  # already closed by SUMO after an error
                pass
            self._error_log.unlink(missing_ok=True)

    @property
    def t_s(self) -> float:
        return float(self._traci.simulation.getTime())

    def step(self) -> WorldTick:
        """Advance one 0.1 s tick; return ground truth. `tick_arrived_ids` and `tick_collisions`
        then hold what SUMO reported over the tick's steps (both half-steps with the motion layer; a
        collision that lasts both is listed once). Raises WorldError on SUMO errors."""
        self._arrived, self._collided = [], {}
        self._advance()
        if self._motion is not None:  # SUMO's own half-step was the plan; now the layer's
            self._move_vrus()
            self._advance()
            self._motion.sync({a: r[_VAR_POSITION] for domain in (self._traci.person,
                                                                   self._traci.vehicle)
                               for a, r in domain.getAllSubscriptionResults().items()
                               if a in self._motion.actors and _VAR_POSITION in r})
        self.tick_arrived_ids = tuple(self._arrived)
        self.tick_collisions = tuple(self._collided.values())
        self.frame += 1
        return WorldTick(self.frame, self.t_s, self._read_actors(), self._read_signals())

    def _advance(self) -> None:
        """One SUMO step: count teleports, subscribe the actors that departed in it."""
        sim = self._traci.simulation
        try:
            self._traci.simulationStep()
        except Exception as e:
            raise WorldError(f"SUMO step failed at t={self.t_s:.1f}s: "
                             f"{str(e).strip() or self._sumo_error()}") from None
        self.teleports += sim.getStartingTeleportNumber()
        self._arrived.extend(sim.getArrivedIDList())
        for c in sim.getCollisions():
            self._collided.setdefault((c.collider, c.victim), c)
        if self.teleports > self.max_teleports:
            raise WorldError(f"{self.teleports} SUMO teleports by t={self.t_s:.1f}s (limit "
                             f"{self.max_teleports}): the demand jams the network {self.net_file}")
        self._subscribe_new(self._traci.vehicle, sim.getDepartedIDList())
        self._subscribe_new(self._traci.person, sim.getDepartedPersonIDList())

    def _move_vrus(self) -> None:
        """Hand the plan (every VRU's state after SUMO's half-step) to the motion layer, which
        moves them with moveToXY for the next half-step (sim.world.vru_motion)."""
        t, motion, spec = self._traci, self._motion, self._motion.spec
        people = t.person.getAllSubscriptionResults()
        vehicles = t.vehicle.getAllSubscriptionResults()
        bike = int(ActorType.BICYCLE)
        bikes = {a: r for a, r in vehicles.items() if self._meta.get(a, (0,))[0] == bike}
        motion.forget([a for a in motion.actors if a not in people and a not in bikes])
        if len(self._turns_back) > 4 * max(len(people), 64):  # drop persons that left
            self._turns_back = {k: v for k, v in self._turns_back.items() if k[0] in people}
        for domain, results, person, on in ((t.person, people, True, spec.pedestrians),
                                            (t.vehicle, bikes, False, spec.bicycles)):
            if not on:
                continue
            plans = {a: (*r[_VAR_POSITION][:2], r[_VAR_ANGLE], r[_VAR_SPEED])
                     for a, r in results.items() if _VAR_POSITION in r}
            motion.command(domain, sorted(plans), plans, person=person,
                           where=lambda a, d=domain: self._where(d, a))

    def _where(self, domain, actor_id: str) -> tuple[str, float, float, bool]:
        """(edge id, metres to the nearer end of its lane, the lane's SUMO angle in degrees at
        the actor's lane position, whether a person's walk turns back after this edge) of a
        person or vehicle."""
        lane = domain.getLaneID(actor_id)
        length = self._lane_length.get(lane)
        if length is None:
            length = self._lane_length[lane] = self._traci.lane.getLength(lane) if lane else 0.0
        pos = domain.getLanePosition(actor_id)
        angle = self._traci.lane.getAngle(lane, pos) if lane else 0.0
        edge = domain.getRoadID(actor_id)
        turns = domain is self._traci.person and self._turns_back_after(actor_id, edge)
        return edge, min(pos, length - pos), angle, turns

    def _turns_back_after(self, person_id: str, edge: str) -> bool:
        """True when, anywhere in the person's current walk, the edge after `edge` is `edge`
        reversed (same junctions, the other way: ZE then EZ walks to a street's end and back,
        EZ then ZE crosses at Z and walks back on the other side). The layer then leaves the
        walker to SUMO on the whole edge, not only near the turn. Cached per (person, edge);
        the entries of persons that left are dropped in `_move_vrus`."""
        key = (person_id, edge)
        hit = self._turns_back.get(key)
        if hit is None:
            hit = False
            edges = list(self._traci.person.getEdges(person_id))
            if not edge.startswith(":"):
                e = self._traci.edge
                hit = any(cur == edge and (e.getFromJunction(nxt), e.getToJunction(nxt))
                          == (e.getToJunction(edge), e.getFromJunction(edge))
                          for cur, nxt in zip(edges, edges[1:]))
            self._turns_back[key] = hit
        return hit

    def _subscribe_new(self, domain, ids) -> None:
        for actor_id in ids:
            domain.subscribe(actor_id, [_VAR_POSITION, _VAR_ANGLE, _VAR_SPEED])
            if domain is self._traci.person:
                kind = ActorType.PEDESTRIAN
            elif actor_id == self.ego_id:
                kind = ActorType.EGO
            elif domain.getVehicleClass(actor_id) == "bicycle":
                kind = ActorType.BICYCLE
            else:
                kind = ActorType.VEHICLE
            self._meta[actor_id] = (int(kind), domain.getLength(actor_id), domain.getWidth(actor_id))

    def _read_actors(self) -> ActorStates:
        results = dict(self._traci.vehicle.getAllSubscriptionResults())
        results.update(self._traci.person.getAllSubscriptionResults())
        meta = self._meta
        ids = sorted(results)
        try:  # one (N, 7) conversion: x, y, angle, speed, type, length, width
            vals = [(*r[_VAR_POSITION][:2], r[_VAR_ANGLE], r[_VAR_SPEED], *meta[a])
                    for a, r in zip(ids, map(results.__getitem__, ids))]
        except KeyError:  # an actor without results yet (or unknown): skip it
            ids = [a for a in ids if _VAR_POSITION in results[a] and a in meta]
            vals = [(*r[_VAR_POSITION][:2], r[_VAR_ANGLE], r[_VAR_SPEED], *meta[a])
                    for a, r in zip(ids, map(results.__getitem__, ids))]
        if not ids:
            return ActorStates.empty()
        vals = np.array(vals, dtype=np.float64)
        heading = sumo_angle_to_heading(vals[:, 2])
        length = vals[:, 5].copy()
        centroid = vals[:, :2] - (length / 2.0)[:, None] * np.stack([np.cos(heading),
                                                                     np.sin(heading)], 1)
        return ActorStates(np.array(ids, dtype=object), vals[:, 4].astype(np.int8), centroid,
                           heading, vals[:, 3].copy(), length, vals[:, 6].copy())

    def _read_signals(self) -> SignalStates:
        results = self._traci.trafficlight.getAllSubscriptionResults()
        states = [results.get(tls, {}).get(_TL_STATE, "") for tls in self._tls_ids]
        lengths = tuple(map(len, states))
        rows = self._signal_rows.get(lengths)
        if rows is None:  # every index of each state string, never -1; fixed per program
            rows = (np.array([t for t, n in zip(self._tls_ids, lengths) for _ in range(n)],
                             dtype=object),
                    np.array([i for n in lengths for i in range(n)], dtype=np.int32))
            self._signal_rows[lengths] = rows
        if not rows[1].size:
            return SignalStates.empty()
        return SignalStates(rows[0].copy(), rows[1].copy(),
                            np.array(list("".join(states)), dtype="<U1"))

    def is_finished(self) -> bool:
        """True when no vehicle or person is left and none is waiting to depart."""
        return self._traci.simulation.getMinExpectedNumber() <= 0
