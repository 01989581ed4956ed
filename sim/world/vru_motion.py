"""An opt-in VRU motion layer: SUMO plans, the layer smooths and perturbs, SUMO simulates the result.

SUMO's pedestrians (striping) walk at one speed in straight lines, start within one 0.1 s tick and
hop ~0.8 m sideways at lane transitions (docs/results/realism.md). This layer moves every
pedestrian and bicycle itself, along a smoothed, noisy path around what SUMO planned, with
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

Per actor (pedestrian or bicycle), with dt = 0.1 s:

- speed u: follows the plan's forward speed times a per-actor factor (a normal draw, `*_speed_dev`)
  times an Ornstein-Uhlenbeck speed wander (`*_speed_noise`, correlation time `speed_tau_s`);
  acceleration is first order (time constant `*_accel_tau_s`: no instant starts); deceleration
  is immediate, so an actor is never faster than its plan when the plan slows or stops (it stops
  where SUMO stops it: red lights, yielding, leaders);
- heading wander: an OU angle psi (`*_heading_noise_rad`, `heading_tau_s`) bends the path; the
  lateral offset it builds relaxes with `offset_tau_s`, so paths curve but stay where SUMO puts
  them (no exact-zero heading change);
- lateral plan: the plan's sideways part (striping's stripe changes, its hops at lane transitions,
  sublane manoeuvres of bicycles) is followed at most at `*_max_lat_speed_mps`: a hop becomes a
  gentle drift (a low-pass of the lateral position);
- standing (optional, pedestrians): at `ped_stop_rate_per_min` a walking pedestrian stops for an
  exponential time of mean `ped_stop_mean_s` and then starts smoothly again.

All noise comes from one `np.random.Generator` seeded with (run seed, a fixed tag); actors are
updated in sorted-id order, so the same seed gives the same bytes (`check_vru_motion_determinism`).
The built-in scenarios leave the layer off (`[vru_motion] enabled = false`), so the goldens and
every committed result are unchanged; docs/scenarios.md lists the fields.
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
_MIN_PLAN_SPEED = 0.05     # m/s: below this the plan stands (waiting at a light, jammed)


@dataclasses.dataclass
class ActorMotion:
    """One VRU's layer state (world frame, SUMO's reference point: a person's position, a
    bicycle's front bumper). pos_m (2,), tangent (2,) unit path direction, speed_mps, psi_rad
    the heading wander, offset_m the lateral offset it built, noise the relative speed wander,
    factor the per-actor speed factor, stand_s the time left standing."""

    pos_m: np.ndarray
    tangent: np.ndarray
    speed_mps: float
    factor: float
    psi_rad: float = 0.0
    offset_m: float = 0.0
    noise: float = 0.0
    stand_s: float = 0.0


def _ou(x: float, tau_s: float, sd: float, z: float) -> float:
    """One exact OU step of dt: mean 0, stationary standard deviation `sd`."""
    a = math.exp(-DT_S / tau_s)
    return a * x + sd * math.sqrt(1.0 - a * a) * z


class VruMotion:
    """The layer's state for one run. `command(domain_is_person, ids, plan, move)` is called once
    per tick between SUMO's two half-steps (module docstring); `forget(ids)` drops arrived actors.
    """

    def __init__(self, spec: VruMotionSpec, *, seed: int):
        self.spec = spec
        self.rng = np.random.default_rng([int(seed), _SEED_TAG])
        self.actors: dict[str, ActorMotion] = {}

    def _params(self, person: bool) -> tuple[float, float, float, float, float]:
        s = self.spec
        if person:
            return (s.ped_speed_dev, s.ped_speed_noise, s.ped_accel_tau_s,
                    s.ped_heading_noise_rad, s.ped_max_lat_speed_mps)
        return (s.bike_speed_dev, s.bike_speed_noise, s.bike_accel_tau_s,
                s.bike_heading_noise_rad, s.bike_max_lat_speed_mps)

    def start(self, actor_id: str, pos_m, heading_rad: float, speed_mps: float, *,
              person: bool) -> None:
        """Begin tracking a VRU at its SUMO state (position in SUMO's reference point)."""
        dev = self._params(person)[0]
        factor = float(np.clip(1.0 + dev * self.rng.standard_normal(), 0.5, 1.6))
        self.actors[actor_id] = ActorMotion(
            np.asarray(pos_m, dtype=np.float64)[:2].copy(),
            np.array([math.cos(heading_rad), math.sin(heading_rad)]), float(speed_mps), factor)

    def forget(self, ids) -> None:
        """Drop the state of actors that left the simulation."""
        for actor_id in ids:
            self.actors.pop(actor_id, None)

    def step_actor(self, a: ActorMotion, plan_m: np.ndarray, *, person: bool) -> tuple[np.ndarray, float]:
        """Advance one actor by one tick given its plan position `plan_m` (2,) after SUMO's own
        half-step; return (new position (2,), heading in rad of the realised step)."""
        dev, speed_noise, accel_tau, heading_sd, max_lat = self._params(person)
        s = self.spec
        z = self.rng.standard_normal(3)
        a.noise = _ou(a.noise, s.speed_tau_s, speed_noise, z[0])
        a.psi_rad = _ou(a.psi_rad, s.heading_tau_s, heading_sd, z[1])
        d = plan_m - a.pos_m                                   # (2,) the plan's half-step
        normal = np.array([-a.tangent[1], a.tangent[0]])
        plan_speed = max(float(d @ a.tangent), 0.0) / HALF_STEP_S
        target = plan_speed * a.factor * (1.0 + a.noise) if plan_speed > _MIN_PLAN_SPEED else 0.0
        if person and s.ped_stop_rate_per_min > 0:
            target = self._standing(a, target, z[2])
        if target <= a.speed_mps or accel_tau == 0:
            a.speed_mps = target                                # never faster than a slowing plan
        else:
            a.speed_mps += (target - a.speed_mps) * (1.0 - math.exp(-DT_S / accel_tau))
        lat_err = float(d @ normal)   # striping's pull to its stripe stays inside the dead band
        lat_err = math.copysign(max(abs(lat_err) - _LAT_DEAD_BAND_M, 0.0), lat_err)
        lat_plan = float(np.clip(lat_err, -max_lat * DT_S, max_lat * DT_S))
        base = a.speed_mps * DT_S * a.tangent + lat_plan * normal   # (2,) smoothed plan step
        new_offset = (a.offset_m * math.exp(-DT_S / s.offset_tau_s)
                      + a.speed_mps * DT_S * math.sin(a.psi_rad))
        step = base + (new_offset - a.offset_m) * normal
        a.offset_m = new_offset
        a.pos_m = a.pos_m + step
        if np.hypot(*base) > 1e-4:
            a.tangent = base / np.hypot(*base)
        norm = float(np.hypot(*step))
        heading = math.atan2(step[1], step[0]) if norm > 1e-4 else math.atan2(a.tangent[1],
                                                                             a.tangent[0])
        return a.pos_m.copy(), heading

    def _standing(self, a: ActorMotion, target: float, z: float) -> float:
        """Optional standing: start a pause at the configured rate; 0 while it lasts."""
        s = self.spec
        if a.stand_s > 0:
            a.stand_s -= DT_S
            return 0.0
        if target > 0 and self.rng.random() < s.ped_stop_rate_per_min / 60.0 * DT_S:
            a.stand_s = float(self.rng.exponential(s.ped_stop_mean_s))
            return 0.0
        return target

    def command(self, domain, ids, plans: dict, *, person: bool, where) -> None:
        """Move each of `ids` (sorted) whose plan is in `plans` ({id: (x, y, SUMO angle, speed)}
        after SUMO's own half-step) with `domain.moveToXY` (libsumo person or vehicle domain).
        `where(id)` gives (edge id, metres to the nearer end of its lane). Actors without state
        are started, not moved. A pedestrian is left to SUMO for the tick on a walkingarea or
        crossing (internal edges, ':...') and within `_LANE_END_M` of a lane end: moving a person
        past the end of its lane, or on a walkingarea, crashed SUMO 1.28 (SIGSEGV in the next
        step); so do plan steps over `_MAX_PLAN_STEP_M` (teleports)."""
        for actor_id in ids:
            plan = plans.get(actor_id)
            if plan is None:
                continue
            a = self.actors.get(actor_id)
            if a is None:
                x, y, angle, speed = plan
                self.start(actor_id, (x, y), math.radians(90.0 - angle), speed, person=person)
                continue
            edge, room_m = where(actor_id)
            jump = math.hypot(plan[0] - a.pos_m[0], plan[1] - a.pos_m[1]) > _MAX_PLAN_STEP_M
            if jump or (person and (room_m < _LANE_END_M or edge.startswith(":"))):
                self._follow_sumo(a, plan)
                continue
            pos, heading = self.step_actor(a, np.asarray(plan[:2], dtype=np.float64), person=person)
            angle = (90.0 - math.degrees(heading)) % 360.0
            if person:
                domain.moveToXY(actor_id, edge, float(pos[0]), float(pos[1]), angle, _KEEP_ROUTE)
            else:
                domain.moveToXY(actor_id, edge, -1, float(pos[0]), float(pos[1]), angle,
                                _KEEP_ROUTE)

    def _follow_sumo(self, a: ActorMotion, plan) -> None:
        """SUMO moves the actor this tick (two own half-steps); `sync` reads where it ends."""
        x, y, angle, speed = plan
        d = np.array([x, y]) - a.pos_m
        a.speed_mps = min(a.speed_mps, float(speed)) if speed > _MIN_PLAN_SPEED else 0.0
        if np.hypot(*d) > 1e-4:
            a.tangent = d / np.hypot(*d)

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
            layer.start(f"p{i}", (0.0, 2.0 * i), 0.0, 1.3, person=True)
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
