"""The CTRA motion model and a batched unscented Kalman filter over it.

State x = [x_m, y_m, heading_rad, speed_mps, accel_mps2, yaw_rate_rps] (CTRA: constant turn rate
and acceleration); measurement z = [x_m, y_m, heading_rad]. Heading residuals are wrapped to
(-pi, pi] and heading means are circular. The sigma points are Van der Merwe's scaled points,
defined exactly as filterpy's `MerweScaledSigmaPoints`, and predict/update follow filterpy's
`UnscentedKalmanFilter` (tests/test_tracker.py checks this to 1e-6), but run all N filters in one
call; the update, whose measurement model is linear, is done in closed form (the unscented
transform is exact for linear maps, so it is the same update). The per-filter arithmetic is
compiled (sim.tracking.ukf_kernels, numba); this module is the interface and the filterpy-style helpers.
"""

from __future__ import annotations

import numpy as np

from sim.tracking import ukf_kernels as _k

__all__ = [
    "STATE_DIM",
    "MEAS_DIM",
    "HEADING",
    "motion_model",
    "measurement_model",
    "state_mean",
    "state_residual",
    "state_add",
    "meas_mean",
    "meas_residual",
    "process_noise",
    "merwe_weights",
    "merwe_sigma_points",
    "BatchedUKF",
]

STATE_DIM = 6
MEAS_DIM = 3
HEADING = 2  # index of heading in both the state and the measurement


# --------------------------------------------------------------------------- CTRA model

_TWO_PI = 2.0 * np.pi
_SERIES_MAX_PHI = 1e-4  # below this |yaw_rate * dt| the integrals use Taylor series


def _wrap(angle_rad: np.ndarray) -> np.ndarray:
    """Fast wrap to (-pi, pi] (same convention as sim.types.wrap_angle)."""
    return angle_rad - _TWO_PI * np.ceil((angle_rad - np.pi) / _TWO_PI)


def motion_model(x: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact CTRA transition over dt_s seconds. x: (..., 6) -> (..., 6), heading wrapped.

    Speed changes linearly (accel), heading linearly (yaw rate); the position is the exact
    integral of the speed along the turning heading, stable as yaw_rate -> 0 (sim.tracking.ukf_kernels.ctra).
    """
    x = np.asarray(x, dtype=np.float64)
    flat = np.ascontiguousarray(x.reshape(-1, STATE_DIM))
    return _k.ctra_states(flat, float(dt_s)).reshape(x.shape)


def measurement_model(x: np.ndarray) -> np.ndarray:
    """(..., 6) state -> (..., 3) measurement [x_m, y_m, heading_rad]."""
    return np.asarray(x)[..., :3].copy()


def _wrapped_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = np.subtract(a, b)
    d[..., HEADING] = _wrap(d[..., HEADING])
    return d


def _circular_mean(sigmas: np.ndarray, wm: np.ndarray) -> np.ndarray:
    """Weighted mean over axis -2 of (..., S, D) with wm (S,); heading component circular."""
    m = np.einsum("...sd,s->...d", sigmas, wm)
    th = sigmas[..., HEADING]
    m[..., HEADING] = np.arctan2(np.sin(th) @ wm, np.cos(th) @ wm)
    return m


def state_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b for (..., 6) states, heading difference wrapped to (-pi, pi]."""
    return _wrapped_residual(a, b)


def meas_residual(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a - b for (..., 3) measurements, heading difference wrapped to (-pi, pi]."""
    return _wrapped_residual(a, b)


def state_mean(sigmas: np.ndarray, wm: np.ndarray) -> np.ndarray:
    """Weighted mean of (..., S, 6) sigma states with weights (S,); circular heading mean."""
    return _circular_mean(sigmas, wm)


def meas_mean(sigmas: np.ndarray, wm: np.ndarray) -> np.ndarray:
    """Weighted mean of (..., S, 3) sigma measurements with weights (S,); circular heading."""
    return _circular_mean(sigmas, wm)


def state_add(x: np.ndarray, dx: np.ndarray) -> np.ndarray:
    """x + dx for (..., 6) states, heading wrapped."""
    out = np.add(x, dx)
    out[..., HEADING] = _wrap(out[..., HEADING])
    return out


def process_noise(dt_s: float, jerk_std_mps3, yaw_accel_std_rps2, pos_std_mps) -> np.ndarray:
    """(..., 6, 6) discrete process noise Q for one step of dt_s seconds.

    Continuous white jerk drives (speed, accel) and white yaw acceleration drives (heading, yaw
    rate), each block q * [[dt^3/3, dt^2/2], [dt^2/2, dt]]; x and y get pos_std^2 * dt.
    The std arguments are scalars or arrays of one shape (...).
    """
    j2, y2, p2 = (np.asarray(s, dtype=np.float64) ** 2 for s in
                  (jerk_std_mps3, yaw_accel_std_rps2, pos_std_mps))
    block = np.array([[dt_s ** 3 / 3, dt_s ** 2 / 2], [dt_s ** 2 / 2, dt_s]])
    q = np.zeros(np.broadcast(j2, y2, p2).shape + (STATE_DIM, STATE_DIM))
    q[..., 0, 0] = q[..., 1, 1] = p2 * dt_s
    q[..., 2:6:3, 2:6:3] = y2[..., None, None] * block
    q[..., 3:5, 3:5] = j2[..., None, None] * block
    return q


# --------------------------------------------------------------------------- batched UKF


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """(Wm, Wc), each (2n+1,), as filterpy.kalman.MerweScaledSigmaPoints computes them."""
    lam = alpha ** 2 * (n + kappa) - n
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + (1 - alpha ** 2 + beta)
    return wm, wc


def _repair(p: np.ndarray) -> np.ndarray:
    """(K, n, n) covariances with eigenvalues clipped to >= 1e-9 (symmetric part): the fallback
    when a Cholesky factor does not exist."""
    evals, evecs = np.linalg.eigh(0.5 * (p + np.swapaxes(p, -1, -2)))
    return (evecs * np.maximum(evals, 1e-9)[..., None, :]) @ np.swapaxes(evecs, -1, -2)


def _check_repaired(ok: np.ndarray) -> None:
    if not ok.all():
        raise np.linalg.LinAlgError("UKF: a covariance has no Cholesky factor even with its "
                                    "eigenvalues clipped to >= 1e-9")


def _scale(n: int, alpha: float, kappa: float) -> float:
    return alpha ** 2 * (n + kappa)  # lambda + n


def merwe_sigma_points(x: np.ndarray, p: np.ndarray, alpha: float, kappa: float) -> np.ndarray:
    """(N, 2n+1, n) Merwe scaled sigma points of means x (N, n), covariances p (N, n, n), n = 6.

    Point 0 is the mean, points 1..n add the rows of the upper Cholesky factor of
    (lambda + n) P, points n+1..2n subtract them (filterpy's order and definition). A P whose
    factor does not exist has its eigenvalues clipped to >= 1e-9 / (lambda + n) first.
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    p = np.ascontiguousarray(p, dtype=np.float64)
    if x.shape[-1:] != (STATE_DIM,) or p.shape != x.shape[:-1] + (STATE_DIM, STATE_DIM):
        raise ValueError(f"merwe_sigma_points: x {x.shape}, p {p.shape}; want (N, 6), (N, 6, 6)")
    x, p = x.reshape(-1, STATE_DIM), p.reshape(-1, STATE_DIM, STATE_DIM)
    scale = _scale(STATE_DIM, alpha, kappa)
    sig, ok = _k.sigma_points(x, p, scale)
    if not ok.all():
        bad = np.flatnonzero(~ok)
        sig[bad], ok2 = _k.sigma_points(x[bad], _repair(scale * p[bad]) / scale, scale)
        _check_repaired(ok2)
    return sig


class BatchedUKF:
    """N independent CTRA UKFs stepped together; `x` (N, 6) and `P` (N, 6, 6) are public arrays
    that the owner may gather/scatter between steps (rows are independent filters).

    Each step is filterpy's UnscentedKalmanFilter step with x_mean_fn / z_mean_fn = circular
    heading means, residual_x / residual_z = wrapped heading differences, state_add = wrapped
    sum; the update equals filterpy's (fresh sigma points of the predicted (x, P)) in closed form.
    """

    def __init__(self, x: np.ndarray, P: np.ndarray, *, alpha: float = 1.0, beta: float = 2.0,
                 kappa: float = 0.0):
        self.x = np.asarray(x, dtype=np.float64).reshape(-1, STATE_DIM)
        self.P = np.asarray(P, dtype=np.float64).reshape(-1, STATE_DIM, STATE_DIM)
        if self.P.shape[0] != self.x.shape[0]:
            raise ValueError(f"BatchedUKF: x has {self.x.shape[0]} rows, P has {self.P.shape[0]}")
        self.alpha, self.beta, self.kappa = alpha, beta, kappa
        self.Wm, self.Wc = merwe_weights(STATE_DIM, alpha, beta, kappa)

    def _rows(self) -> int:
        """N, after checking that x and P (public, so possibly reassigned) still agree."""
        n = self.x.shape[0]
        if self.x.shape != (n, STATE_DIM) or self.P.shape != (n, STATE_DIM, STATE_DIM):
            raise ValueError(f"BatchedUKF: x {self.x.shape} and P {self.P.shape} disagree")
        return n

    def predict(self, dt_s: float, Q: np.ndarray) -> None:
        """Propagate all filters dt_s seconds; Q: (6, 6) or (N, 6, 6) process noise.
        A covariance whose Cholesky factor does not exist has its eigenvalues clipped first."""
        n = self._rows()
        if n == 0:
            return
        q = np.ascontiguousarray(np.broadcast_to(np.asarray(Q, np.float64),
                                                 (n, STATE_DIM, STATE_DIM)))
        scale = _scale(STATE_DIM, self.alpha, self.kappa)
        x, p = np.ascontiguousarray(self.x), np.ascontiguousarray(self.P)
        x_new, p_new, ok = _k.predict(x, p, q, float(dt_s), scale, self.Wm, self.Wc)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            fixed = _repair(scale * p[bad]) / scale
            x_new[bad], p_new[bad], ok2 = _k.predict(x[bad], fixed, q[bad], float(dt_s), scale,
                                                     self.Wm, self.Wc)
            _check_repaired(ok2)
        self.x, self.P = x_new, p_new

    def update(self, z: np.ndarray, R: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Fuse measurements z (N, 3) with noise R ((3, 3) or (N, 3, 3)) where mask (N,) is True
        (all rows when None). Rows outside the mask, and their z, are untouched / ignored.

        The measurement model h(x) = x[:3] is linear, and the unscented transform is exact for
        linear maps: filterpy's unscented update (sigma points of the predicted (x, P), circular
        mean, wrapped residuals) gives z_pred = x[:3], Pxz = P[:, :3], S = P[:3, :3] + R, as long
        as no sigma point is more than pi from the mean heading. So this is that update in closed
        form (the Kalman update with H = [I3 0]), with the heading innovation wrapped.

        Returns (N,) float64 normalised innovation squared y^T S^-1 y (NaN outside the mask)."""
        n = self._rows()
        if n == 0:
            return np.zeros(0)
        mask = np.ones(n, bool) if mask is None else np.asarray(mask, dtype=bool)
        z = np.asarray(z, dtype=np.float64)
        if z.shape != (n, MEAS_DIM) or mask.shape != (n,):  # the kernel does not check bounds
            raise ValueError(f"BatchedUKF.update: z {z.shape}, mask {mask.shape} for {n} filters")
        r = np.ascontiguousarray(np.broadcast_to(np.asarray(R, np.float64),
                                                 (n, MEAS_DIM, MEAS_DIM)))
        self.x, self.P, nis = _k.update(np.ascontiguousarray(self.x), np.ascontiguousarray(self.P),
                                        np.ascontiguousarray(z), r, mask)
        return nis
