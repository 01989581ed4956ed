"""The tracker: synthetic perception, oracle association by SUMO id and one batched UKF.

Ground truth (`ActorStates`, one 0.1 s tick) -> `Perception.detect` (sim.tracking.perception: noise,
dropouts, sensor range) -> `Tracker.step` (association by actor id, one `BatchedUKF` (sim.tracking.ukf)
holding every track) -> `TrackedFrame`. `TrackerConfig` (sim.tracking.config) holds the settings
of all three; it and the perception types are re-exported here as the tracker's interface.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from sim.tracking.perception import Detections, Perception, actor_types
from sim.tracking.config import TRACKER_DEFAULT, TRACKER_NOISELESS, TrackerConfig
from sim.types import ActorStates, ActorType, check_row_shapes, wrap_angle
from sim.tracking.ukf import MEAS_DIM, STATE_DIM, BatchedUKF, motion_model, process_noise

__all__ = [
    "TrackerConfig",
    "TRACKER_DEFAULT",
    "TRACKER_NOISELESS",
    "Detections",
    "Perception",
    "motion_model",
    "TrackedFrame",
    "Tracker",
]

MIN_MEAS_STD = 1e-3  # floor on the filter's measurement std (noise-free perception stays solvable)


@dataclasses.dataclass(frozen=True)
class TrackedFrame:
    """Detections and tracked states of the N actors present at one tick (input row order).

    actor_ids: (N,) str (object array). actor_type: (N,) int8 ActorType.
    length_m, width_m: (N,) float64 (ground-truth box size, passed through).
    det_valid: (N,) bool. det_xy_m: (N, 2) float64. det_heading_rad: (N,) float64.
    trk_valid: (N,) bool, True once the actor's track has `min_updates_valid` detections (the ego
    is always valid: it knows its own state and is passed through from ground truth).
    xy_m: (N, 2) float64 world frame. vel_mps: (N, 2) world-frame velocity.
    acc_mps2: (N, 2) world-frame acceleration: tangential accel along the heading plus the
    centripetal speed * yaw_rate normal to it. heading_rad: (N,) wrapped. heading_rate_rps: (N,).
    Rows without a detection / track hold 0; a track younger than `min_updates_valid` holds its
    (not yet valid) state. Always read values with their mask.
    """

    actor_ids: np.ndarray
    actor_type: np.ndarray
    length_m: np.ndarray
    width_m: np.ndarray
    det_valid: np.ndarray
    det_xy_m: np.ndarray
    det_heading_rad: np.ndarray
    trk_valid: np.ndarray
    xy_m: np.ndarray
    vel_mps: np.ndarray
    acc_mps2: np.ndarray
    heading_rad: np.ndarray
    heading_rate_rps: np.ndarray

    @property
    def num(self) -> int:
        return int(self.actor_ids.shape[0])

    def validate(self) -> None:
        """Raise ValueError if shapes disagree."""
        check_row_shapes(self, vector_fields=("det_xy_m", "xy_m", "vel_mps", "acc_mps2"))


def _kinematics(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(K, 6) CTRA states -> world-frame velocity (K, 2) and acceleration (K, 2)."""
    th, v, a, w = x[:, 2], x[:, 3], x[:, 4], x[:, 5]
    fwd = np.empty((x.shape[0], 2))
    fwd[:, 0], fwd[:, 1] = np.cos(th), np.sin(th)
    left = fwd[:, ::-1] * (-1.0, 1.0)  # heading rotated +90 deg
    return v[:, None] * fwd, a[:, None] * fwd + (v * w)[:, None] * left


class Tracker:
    """Perception + oracle association by actor id + one `BatchedUKF` for all tracks.

    Per `step`: tracks whose actor left die; every track is predicted to t_s; detected tracks are
    updated, missed ones count a miss and die at `max_missed_ticks` consecutive misses; an
    untracked detected actor gets a track initialised from its detection (speed, accel, yaw
    rate 0 with wide priors). Seeded through `Perception` (one np.random.Generator).
    """

    def __init__(self, config: TrackerConfig = TRACKER_DEFAULT, *, seed: int | None = None):
        self.config = config
        self.perception = Perception(config, seed=seed)
        self._ukf = BatchedUKF(np.zeros((0, STATE_DIM)), np.zeros((0, STATE_DIM, STATE_DIM)),
                               alpha=config.ukf_alpha, beta=config.ukf_beta, kappa=config.ukf_kappa)
        pos = np.maximum(config.per_type("pos_noise_m"), MIN_MEAS_STD)
        head = np.maximum(config.per_type("heading_noise_rad"), MIN_MEAS_STD)
        self._R = np.zeros((len(ActorType), MEAS_DIM, MEAS_DIM))  # (4, 3, 3)
        self._R[:, 0, 0] = self._R[:, 1, 1] = pos ** 2
        self._R[:, 2, 2] = head ** 2
        p0 = np.stack([pos, pos, head, config.per_type("init_speed_std_mps"),
                       np.full(len(ActorType), config.init_accel_std_mps2),
                       np.full(len(ActorType), config.init_yaw_rate_std_rps)], axis=1)
        self._P0 = np.einsum("ti,ij->tij", p0 ** 2, np.eye(STATE_DIM))  # (4, 6, 6)
        self._q_cache: dict[float, np.ndarray] = {}
        self._ids = np.zeros(0, dtype=object)  # (K,) ids of live tracks, rows of self._ukf
        self._types = np.zeros(0, np.intp)
        self._n_updates = np.zeros(0, np.int64)
        self._missed = np.zeros(0, np.int64)
        self._last_t_s: float | None = None
        self._ego_prev: dict[str, tuple[float, float, float]] = {}

    @property
    def num_tracks(self) -> int:
        """Number of live tracks (including ones not yet reported valid)."""
        return int(self._ids.shape[0])

    def _process_noise(self, dt_s: float) -> np.ndarray:
        """(4, 6, 6) per-type Q for dt_s, cached."""
        q = self._q_cache.get(dt_s)
        if q is None:
            c = self.config
            q = process_noise(dt_s, c.per_type("jerk_std_mps3"), c.per_type("yaw_accel_std_rps2"),
                              c.per_type("pos_std_mps"))
            self._q_cache[dt_s] = q
        return q

    def _dt(self, t_s: float) -> float | None:
        if self._last_t_s is None:
            return None
        dt = float(t_s) - self._last_t_s
        if not dt > 0:
            raise ValueError(f"Tracker.step: t_s={t_s} is not after the previous tick {self._last_t_s}")
        return round(dt, 9)

    def _carry_tracks(self, states: ActorStates, dt_s: float | None) -> np.ndarray:
        """Drop tracks of departed actors, reorder the rest into input-row order and predict.
        Returns (K,) input rows of the surviving tracks."""
        ids = states.actor_ids
        if self._ids.shape == ids.shape and bool(np.all(self._ids == ids)):
            rows = np.arange(ids.shape[0])  # same actors in the same order: nothing to move
        else:
            row_of = {a: i for i, a in enumerate(ids)}
            if len(row_of) != states.num:
                raise ValueError("ActorStates.actor_ids: ids must be unique")
            rows = np.array([row_of.get(a, -1) for a in self._ids], dtype=np.intp)
            order = np.flatnonzero(rows >= 0)
            order = order[np.argsort(rows[order], kind="stable")]
            self._take(order)
            rows = rows[order]
        if dt_s is not None:
            self._ukf.predict(dt_s, self._process_noise(dt_s)[self._types])
        return rows

    def _take(self, index: np.ndarray) -> None:
        self._ukf.x, self._ukf.P = self._ukf.x[index], self._ukf.P[index]
        self._ids, self._types = self._ids[index], self._types[index]
        self._n_updates, self._missed = self._n_updates[index], self._missed[index]

    def _update_tracks(self, rows: np.ndarray, det: Detections) -> np.ndarray:
        """Update detected tracks, age missed ones, kill dead ones; returns surviving rows."""
        hit = det.valid[rows]
        z = np.concatenate([det.xy_m[rows], det.heading_rad[rows, None]], axis=1)  # (K, 3)
        r = self._R[self._types]  # (K, 3, 3)
        nis = self._ukf.update(z, r, hit)
        if self.config.reset_nis > 0:
            self._reset_position(np.flatnonzero(nis > self.config.reset_nis), z, r)
        self._n_updates = self._n_updates + hit
        self._missed = np.where(hit, 0, self._missed + 1)
        alive = self._missed < self.config.max_missed_ticks
        if alive.all():
            return rows
        alive = np.flatnonzero(alive)
        self._take(alive)
        return rows[alive]

    def _reset_position(self, jump: np.ndarray, z: np.ndarray, r: np.ndarray) -> None:
        """Re-initialise x, y of tracks `jump` at their detections z (K, 3), variance from r,
        decorrelated from the rest of the state (the covariance stays positive definite)."""
        if jump.size == 0:
            return
        self._ukf.x[jump, :2] = z[jump, :2]
        p = self._ukf.P[jump]
        p[:, :2, :] = 0.0
        p[:, :, :2] = 0.0
        p[:, :2, :2] = r[jump, :2, :2]
        self._ukf.P[jump] = p

    def _birth(self, states: ActorStates, det: Detections, types: np.ndarray,
               rows: np.ndarray) -> np.ndarray:
        """Start tracks for detected, untracked actors; returns all track rows (sorted)."""
        untracked = det.valid.copy()
        untracked[rows] = False
        new = np.flatnonzero(untracked)
        if new.size == 0:
            return rows
        x0 = np.zeros((new.size, STATE_DIM))
        x0[:, :2], x0[:, 2] = det.xy_m[new], det.heading_rad[new]
        self._ukf.x = np.concatenate([self._ukf.x, x0])
        self._ukf.P = np.concatenate([self._ukf.P, self._P0[types[new]]])
        self._ids = np.concatenate([self._ids, states.actor_ids[new]])
        self._types = np.concatenate([self._types, types[new]])
        self._n_updates = np.concatenate([self._n_updates, np.ones(new.size, np.int64)])
        self._missed = np.concatenate([self._missed, np.zeros(new.size, np.int64)])
        all_rows = np.concatenate([rows, new])
        order = np.argsort(all_rows, kind="stable")
        self._take(order)
        return all_rows[order]

    def step(self, t_s: float, states: ActorStates,
             ego_xy_m: np.ndarray | None = None) -> TrackedFrame:
        """Advance to simulation time t_s (s) with the ground truth `states` of that tick.

        ego_xy_m: optional (2,) ego position for the sensor range. Raises ValueError if t_s does
        not increase, ids repeat, or shapes / actor types are bad.
        """
        dt_s = self._dt(t_s)
        types = actor_types(states)
        det = self.perception.detect(states, ego_xy_m, types=types)
        rows = self._carry_tracks(states, dt_s)
        rows = self._update_tracks(rows, det)
        rows = self._birth(states, det, types, rows)
        self._last_t_s = float(t_s)
        return self._frame(t_s, states, det, types, rows)

    def _frame(self, t_s: float, states: ActorStates, det: Detections, types: np.ndarray,
               rows: np.ndarray) -> TrackedFrame:
        n, x = states.num, self._ukf.x
        if rows.shape[0] == n:  # every actor has a track (rows are sorted): no scatter needed
            xy, heading, rate = x[:, :2].copy(), x[:, 2].copy(), x[:, 5].copy()
            (vel, acc), valid = _kinematics(x), self._n_updates >= self.config.min_updates_valid
        else:
            xy, vel, acc = np.zeros((n, 2)), np.zeros((n, 2)), np.zeros((n, 2))
            heading, rate, valid = np.zeros(n), np.zeros(n), np.zeros(n, bool)
            xy[rows], heading[rows], rate[rows] = x[:, :2], x[:, 2], x[:, 5]
            vel[rows], acc[rows] = _kinematics(x)
            valid[rows] = self._n_updates >= self.config.min_updates_valid
        ego = np.flatnonzero(types == ActorType.EGO)
        if ego.size:
            ego_x = self._ego_states(float(t_s), states, ego)
            xy[ego], heading[ego], rate[ego] = ego_x[:, :2], ego_x[:, 2], ego_x[:, 5]
            vel[ego], acc[ego] = _kinematics(ego_x)
            valid[ego] = True
        return TrackedFrame(states.actor_ids, states.actor_type, states.length_m, states.width_m,
                            det.valid, det.xy_m, det.heading_rad, valid, xy, vel, acc,
                            heading, rate)

    def _ego_states(self, t_s: float, states: ActorStates, ego: np.ndarray) -> np.ndarray:
        """(E, 6) CTRA states of the ego rows from ground truth; accel and yaw rate by finite
        difference with the previous tick (0 on its first tick)."""
        out = np.zeros((ego.size, STATE_DIM))
        prev, self._ego_prev = self._ego_prev, {}
        for j, i in enumerate(ego):
            aid, v, th = states.actor_ids[i], float(states.speed_mps[i]), float(states.heading_rad[i])
            out[j, :4] = states.xy_m[i, 0], states.xy_m[i, 1], th, v
            if aid in prev:
                t0, v0, th0 = prev[aid]
                out[j, 4] = (v - v0) / (t_s - t0)
                out[j, 5] = float(wrap_angle(th - th0)) / (t_s - t0)
            self._ego_prev[aid] = (t_s, v, th)
        return out
