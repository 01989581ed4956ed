"""The VRU motion layer: SUMO plans, the layer smooths and perturbs, SUMO simulates the result.

SUMO's pedestrians (striping) walk at one speed in straight lines, start within one 0.1 s tick and
hop ~0.8 m sideways at lane transitions (docs/results/realism.md). This layer moves the
pedestrians and bicycles itself where SUMO lets it (below), along a smoothed, noisy path around what SUMO planned, with
`moveToXY` (libsumo `person.moveToXY` / `vehicle.moveToXY`, keepRoute=1 so each stays on its route).

How a 0.1 s tick runs when the layer is on (`SumoWorld` does this; the layer itself holds no
libsumo handle beyond the calls below):

1. SUMO runs with 0.05 s steps. The first half-step is SUMO's own: every actor moves as its model
   says from where it is (walk / ride on, wait at a red light, yield, brake for a leader, hop a
   stripe). That displacement D is the **plan**.
2. `VruMotion.command(...)` turns each VRU's plan into its next position and calls moveToXY; the
   second half-step executes the moves (moveToXY replaces the actor's own motion of that step).
   So the positions SUMO holds at the tick, and that vehicles react to, are the positions the
   world reads and the shard stores.

Per actor, with dt = 0.1 s:

- path direction: the direction of the actor's lane at its position (SUMO's lane angle), signed
  by the plan (a walker may go either way along a sidewalk); never the layer's own last step,
  so a sideways error that SUMO keeps putting back cannot turn the walker round;
- speed u (pedestrians): ramps with the first-order time constant `ped_accel_tau_s` (no instant
  starts) to the walker's own free speed: SUMO's walking speed for it times a per-walker factor
  (a normal draw, `ped_speed_dev`) times an Ornstein-Uhlenbeck wander (`ped_speed_noise`,
  correlation time `speed_tau_s`); it drops at once to a slower plan (a red light, a jam, a
  leader), so a walker stops where SUMO stops it. SUMO is told the walker's free speed with
  `person.setSpeed`, also while it stands (its plan then shows when it may go, and striping
  judges gaps at unsignalised crossings by it: a standing walker told a creeping speed waited
  there for minutes, measured on zebra). Bicycles keep SUMO's speed: their car-following already
  accelerates smoothly;
- heading wander: an OU angle psi (`*_heading_noise_rad`, `heading_tau_s`) bends the path; the
  lateral offset it builds relaxes with `offset_tau_s` per metre walked at 1 m/s (not while
  standing), so paths curve but stay where SUMO puts them (no exact-zero heading change);
- lateral plan: the plan's sideways part (striping's stripe changes, its hops at lane transitions,
  sublane manoeuvres of bicycles) is followed at most at `*_max_lat_speed_mps` and at most at
  `_LAT_MIN_MPS` + `_LAT_PER_SPEED` x the forward speed: a hop becomes a gentle drift, a
  standing walker only steps aside slowly (a walking one ignores a small pull, `_LAT_DEAD_BAND_M`
  per half-step; a standing one follows it, or two walkers facing each other stood for minutes,
  measured on zebra); a standing actor keeps its heading (SUMO reports a vehicle's or person's
  position at its front, so a turned heading would move the box centroid);
- standing (optional, pedestrians): at `ped_stop_rate_per_min` a walking pedestrian stops for an
  exponential time of mean `ped_stop_mean_s` and then starts smoothly again.

Where SUMO moves the actor itself for the tick (two own half-steps, the layer only follows): a
pedestrian on a walkingarea or crossing (internal edges, ':...') or within `_LANE_END_M` of a
lane end (moving a person there crashed SUMO 1.28 with SIGSEGV in the next step; moving one on a
crossing made more sideways steps, measured), a pedestrian on an edge after which its walk turns
back (the next edge is this one reversed, e.g. ZE then EZ on zebra: moved there, striping took
the wrong end of the edge for the turn and put the walker ~150 m away at the lane end, 32 of 200
zebra walkers in 300 s, measured), a bicycle in a junction or slower than
`_BIKE_MIN_MPS` (starting from a stop line: at walking pace a small sideways move of a 1.6 m
bicycle's centroid reads as a sharp turn), and any plan step over `_MAX_PLAN_STEP_M` (a
teleport, a walkingarea snap).

All noise comes from one `np.random.Generator` seeded with (run seed, a fixed tag); actors are
updated in sorted-id order, so the same seed gives the same bytes (`check_vru_motion_determinism`).
Every built-in scenario turns the layer on (`[vru_motion] enabled = true`); the code's default is
off, so a scenario file without the table keeps SUMO's own motion and its shard keys;
docs/scenarios.md lists the fields.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.scenario.motion import VruMotionSpec

__all__ = ["HALF_STEP_S", "ActorMotion", "VruMotion", "check_vru_motion_determinism"]

DT_S = 0.1                 # one tick
HALF_STEP_S = DT_S / 2     # SUMO's step length while the layer is on
_SEED_TAG = 0x5652550D     # "VRU" + motion: the layer's stream differs from the tracker's
_KEEP_ROUTE = 1            # moveToXY: map onto the actor's route
_LAT_DEAD_BAND_M = 0.03    # lateral plan error per half-step that the layer ignores (m)
_MAX_PLAN_STEP_M = 1.5     # a longer half-step plan (a teleport, a re-insertion) is SUMO's alone
_LANE_END_M = 1.5          # pedestrians this close to a lane end are left to SUMO for the tick
_LAT_PER_SPEED = 0.35     # sideways speed at most _LAT_MIN_MPS + this x the forward speed
_LAT_MIN_MPS = 0.15       # m/s: a standing walker still steps aside (striping's dodging; without
                          # it two walkers facing each other stood for minutes, measured on zebra)
_RELAX_REF_MPS = 1.0       # the offset relaxes in offset_tau_s at this speed, slower when slower
_BIKE_MIN_MPS = 1.0        # a bicycle slower than this, or in a junction, is SUMO's for the tick
_MIN_PLAN_SPEED = 0.05     # m/s: below this the plan stands (waiting at a light, jammed)
_BLOCKED = 0.8             # a plan slower than this x the speed given to SUMO: SUMO holds it back


@dataclasses.dataclass
class ActorMotion:
    """One VRU's layer state (world frame, SUMO's reference point: a person's position, a
    bicycle's front bumper). pos_m (2,), tangent (2,) unit path direction, speed_mps, psi_rad
    the heading wander, offset_m the lateral offset it built, noise the relative speed wander,
    factor the per-actor speed factor, stand_s the time left standing, free_mps a pedestrian's
    own free speed, cmd_mps the walking speed given to SUMO for the next tick, heading_rad the
    heading given to SUMO (held while standing)."""

    pos_m: np.ndarray
    tangent: np.ndarray
    speed_mps: float
    factor: float
    psi_rad: float = 0.0
    offset_m: float = 0.0
    noise: float = 0.0
    stand_s: float = 0.0
    free_mps: float = 0.0
    cmd_mps: float = 0.0
    heading_rad: float = 0.0


def _leave_to_sumo(edge: str, room_m: float) -> bool:
    """A pedestrian SUMO moves itself this tick: on a walkingarea or crossing (internal edges,
    ':...') or within `_LANE_END_M` of a lane end (`VruMotion.command`)."""
    return room_m < _LANE_END_M or edge.startswith(":")


def _ou(x: float, tau_s: float, sd: float, z: float) -> float:
    """One exact OU step of dt: mean 0, stationary standard deviation `sd`."""
    a = math.exp(-DT_S / tau_s)
    return a * x + sd * math.sqrt(1.0 - a * a) * z


class VruMotion:
    """The layer's state for one run. `command(...)` is called once per tick between SUMO's two
    half-steps (module docstring), `sync(...)` after the second; departed actors are started on
    first sight and arrived ones dropped with `forget(ids)`."""

    def __init__(self, spec: VruMotionSpec, *, seed: int):
        self.spec = spec
        self.rng = np.random.default_rng([int(seed), _SEED_TAG])
        self.actors: dict[str, ActorMotion] = {}

    def start(self, actor_id: str, pos_m, heading_rad: float, speed_mps: float, *,
              person: bool, free_mps: float = 0.0) -> None:
        """Begin tracking a VRU at its SUMO state (position in SUMO's reference point, heading
        in rad, speed in m/s); `free_mps`: a pedestrian's own walking speed in SUMO."""
        dev = self.spec.ped_speed_dev if person else 0.0
        factor = float(np.clip(1.0 + dev * self.rng.standard_normal(), 0.5, 1.6))
        free = float(free_mps or speed_mps) * factor
        self.actors[actor_id] = ActorMotion(
            np.asarray(pos_m, dtype=np.float64)[:2].copy(),
            np.array([math.cos(heading_rad), math.sin(heading_rad)]), float(speed_mps), factor,
            free_mps=free, cmd_mps=free,
            heading_rad=float(heading_rad))

    def forget(self, ids) -> None:
        """Drop the state of actors that left the simulation."""
        for actor_id in ids:
            self.actors.pop(actor_id, None)

    def update_speed(self, a: ActorMotion, plan_speed: float, *, person: bool) -> None:
        """One tick of the speed model (module docstring) given the plan's forward speed (m/s).
        A bicycle keeps SUMO's speed (its car-following already accelerates smoothly with
        `bike_accel_mps2`). A pedestrian's speed ramps to its own wandering free speed, drops at
        once to a slower plan; `cmd_mps` is the walking speed to give SUMO for the next tick."""
        s = self.spec
        if not person:
            a.speed_mps = plan_speed if plan_speed > _MIN_PLAN_SPEED else 0.0
            return
        a.noise = _ou(a.noise, s.speed_tau_s, s.ped_speed_noise, self.rng.standard_normal())
        free = a.free_mps * (1.0 + a.noise)
        stopped = plan_speed <= _MIN_PLAN_SPEED or self._standing(a, plan_speed)
        target = 0.0 if stopped else free
        if not stopped and plan_speed < _BLOCKED * a.cmd_mps:  # SUMO holds it back
            target = min(target, plan_speed)
        gain = 1.0 - math.exp(-DT_S / s.ped_accel_tau_s) if s.ped_accel_tau_s > 0 else 1.0
        if target <= a.speed_mps:
            a.speed_mps = target                         # never faster than a slowing plan
        else:
            a.speed_mps += (target - a.speed_mps) * gain
        a.cmd_mps = free

    def step_actor(self, a: ActorMotion, plan_m: np.ndarray, *, person: bool,
                   lane_dir=None) -> tuple[np.ndarray, float]:
        """Advance one actor by one tick given its plan position `plan_m` (2,) after SUMO's own
        half-step and the unit direction (2,) of its lane there (None: keep the path direction);
        return (new position (2,), heading in rad of the realised step). The path direction is
        the lane's, signed by the plan (a walker may walk either way along a sidewalk), never
        the layer's own step: a sideways error SUMO keeps putting back would else turn it."""
        s = self.spec
        heading_sd = s.ped_heading_noise_rad if person else s.bike_heading_noise_rad
        max_lat = s.ped_max_lat_speed_mps if person else s.bike_max_lat_speed_mps
        a.psi_rad = _ou(a.psi_rad, s.heading_tau_s, heading_sd, self.rng.standard_normal())
        d = plan_m - a.pos_m                                   # (2,) the plan's half-step
        if lane_dir is not None:
            along = float(d @ lane_dir)
            sign = along if abs(along) > 1e-6 else float(a.tangent @ lane_dir)
            a.tangent = np.asarray(lane_dir, dtype=np.float64) * (1.0 if sign >= 0 else -1.0)
        normal = np.array([-a.tangent[1], a.tangent[0]])
        self.update_speed(a, max(float(d @ a.tangent), 0.0) / HALF_STEP_S, person=person)
        lat_err = float(d @ normal)   # striping's pull to its stripe stays inside the dead band
        band = _LAT_DEAD_BAND_M if a.speed_mps > _LAT_MIN_MPS else 0.0  # a standing walker dodges
        lat_err = math.copysign(max(abs(lat_err) - band, 0.0), lat_err)
        max_lat = min(max_lat, _LAT_MIN_MPS + _LAT_PER_SPEED * a.speed_mps)  # slow sideways when slow
        lat_plan = float(np.clip(lat_err, -max_lat * DT_S, max_lat * DT_S))
        base = a.speed_mps * DT_S * a.tangent + lat_plan * normal   # (2,) smoothed plan step
        relax = math.exp(-DT_S / s.offset_tau_s * min(1.0, a.speed_mps / _RELAX_REF_MPS))
        new_offset = (a.offset_m * relax
                      + a.speed_mps * DT_S * math.sin(a.psi_rad))
        step = base + (new_offset - a.offset_m) * normal
        a.offset_m = new_offset
        a.pos_m = a.pos_m + step
        if a.speed_mps > _MIN_PLAN_SPEED and float(np.hypot(*step)) > 1e-4:
            a.heading_rad = math.atan2(step[1], step[0])  # a standing actor keeps its heading
        return a.pos_m.copy(), a.heading_rad

    def _standing(self, a: ActorMotion, plan_speed: float) -> bool:
        """Optional standing: start a pause at the configured rate; True while it lasts."""
        s = self.spec
        if a.stand_s > 0:
            a.stand_s -= DT_S
            return True
        rate = s.ped_stop_rate_per_min / 60.0 * DT_S
        if rate > 0 and plan_speed > _MIN_PLAN_SPEED and self.rng.random() < rate:
            a.stand_s = float(self.rng.exponential(s.ped_stop_mean_s))
            return True
        return False

    def command(self, domain, ids, plans: dict, *, person: bool, where) -> None:
        """Move each of `ids` (sorted) whose plan is in `plans` ({id: (x, y, SUMO angle, speed)}
        after SUMO's own half-step) with `domain.moveToXY` (libsumo person or vehicle domain);
        a pedestrian also gets its next walking speed (`domain.setSpeed`).
        `where(id)` gives (edge id, metres to the nearer end of its lane, the lane's SUMO angle
        in degrees there, whether a person's walk turns back after this edge). Actors without
        state are started, not moved; the module docstring says which actors are left to SUMO
        for the tick."""
        for actor_id in ids:
            plan = plans.get(actor_id)
            if plan is None:
                continue
            a = self.actors.get(actor_id)
            if a is None:
                x, y, angle, speed = plan
                self.start(actor_id, (x, y), math.radians(90.0 - angle), speed, person=person,
                           free_mps=domain.getMaxSpeed(actor_id) if person else 0.0)
                continue
            edge, room_m, lane_deg, turns_back = where(actor_id)
            jump = math.hypot(plan[0] - a.pos_m[0], plan[1] - a.pos_m[1]) > _MAX_PLAN_STEP_M
            slow_bike = not person and (edge.startswith(":") or plan[3] < _BIKE_MIN_MPS)
            if jump or slow_bike or (person and (turns_back or _leave_to_sumo(edge, room_m))):
                self._follow_sumo(a, plan, person=person)
            else:
                lane_dir = np.array([math.sin(math.radians(lane_deg)),
                                     math.cos(math.radians(lane_deg))])  # SUMO angle -> (2,)
                pos, heading = self.step_actor(a, np.asarray(plan[:2], dtype=np.float64),
                                               person=person, lane_dir=lane_dir)
                angle = (90.0 - math.degrees(heading)) % 360.0
                if person:
                    domain.moveToXY(actor_id, edge, float(pos[0]), float(pos[1]), angle,
                                    _KEEP_ROUTE)
                else:
                    domain.moveToXY(actor_id, edge, -1, float(pos[0]), float(pos[1]), angle,
                                    _KEEP_ROUTE)
            if person:
                domain.setSpeed(actor_id, a.cmd_mps)

    def _follow_sumo(self, a: ActorMotion, plan, *, person: bool) -> None:
        """SUMO moves the actor this tick (two own half-steps); `sync` reads where it ends."""
        d = np.array(plan[:2]) - a.pos_m
        self.update_speed(a, float(np.hypot(*d)) / HALF_STEP_S, person=person)
        a.offset_m = 0.0
        if np.hypot(*d) > 1e-4:
            a.tangent = d / np.hypot(*d)
        if plan[3] > _MIN_PLAN_SPEED:
            a.heading_rad = math.radians(90.0 - plan[2])

    def sync(self, positions: dict) -> None:
        """Take each tracked actor's position at the end of the tick ({id: (x, y)} as SUMO holds
        it: moveToXY maps a point onto the lane, so it may differ from the one asked for)."""
        for actor_id, a in self.actors.items():
            xy = positions.get(actor_id)
            if xy is not None:
                a.pos_m = np.array(xy[:2], dtype=np.float64)


def check_vru_motion_determinism(spec: VruMotionSpec = VruMotionSpec(enabled=True), *,
                                 seed: int = 0, ticks: int = 200) -> None:
    """Run the layer twice on one synthetic plan (walkers heading east, one stopping at 5 s and
    starting at 8 s) with the same seed; raise AssertionError if any position differs."""
    def run() -> np.ndarray:
        layer = VruMotion(spec, seed=seed)
        for i in range(3):
            layer.start(f"p{i}", (0.0, 2.0 * i), 0.0, 1.3, person=True, free_mps=1.3)
        out = []
        for k in range(ticks):
            for i in range(3):
                a = layer.actors[f"p{i}"]
                v = 0.0 if (i == 0 and 50 <= k < 80) else 1.3
                plan = a.pos_m + np.array([v * HALF_STEP_S, 0.0])
                out.append(layer.step_actor(a, plan, person=True)[0])
        return np.array(out)

    first, second = run(), run()
    if not np.array_equal(first, second):
        raise AssertionError("VruMotion: the same seed gave different positions")
