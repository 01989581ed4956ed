"""The CTRA motion model and a batched unscented Kalman filter over it.

State x = [x_m, y_m, heading_rad, speed_mps, accel_mps2, yaw_rate_rps] (CTRA: constant turn rate
and acceleration); measurement z = [x_m, y_m, heading_rad]. Heading residuals are wrapped to
(-pi, pi] and heading means are circular. The sigma points are Van der Merwe's scaled points,
defined exactly as filterpy's `MerweScaledSigmaPoints`, and predict/update follow filterpy's
`UnscentedKalmanFilter` (tests/test_tracker.py checks this to 1e-6), but run all N filters in one
set of array operations; the update, whose measurement model is linear, is done in closed form
(the unscented transform is exact for linear maps, so it is the same update).
"""

from __future__ import annotations

import numpy as np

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


def _ctra_rows(px, py, th, v, a, w, dt_s: float):
    """CTRA step on equally shaped arrays (one per state component).

    Returns the 6 propagated components (heading NOT wrapped) plus sin and cos of the new
    heading. The position is v dt (c1, s1) + a dt^2 (c2, s2) rotated by the start heading, with
    phi = w dt, (c1, s1) = int_0^1 (cos, sin)(phi u) du and (c2, s2) = int_0^1 u (cos, sin)(phi u) du,
    written in half-angle form (h = phi / 2, g = sin(h) / h: c1 = g cos h, s1 = g sin h,
    c2 = c1 - g^2 / 2) so that nothing cancels as phi -> 0; for |phi| < 1e-4, g and s2 use their
    Taylor series (exact to rounding there), so yaw_rate = 0 needs no special case.
    """
    phi = w * dt_s
    h = 0.5 * phi
    sin_h, cos_h = np.sin(h), np.cos(h)
    small = np.abs(phi) < _SERIES_MAX_PHI
    any_small = bool(small.any())  # the series (and its np.where) only when some point needs it
    inv_p = 1.0 / (np.where(small, 1.0, phi) if any_small else phi)
    two_sin_h = 2.0 * sin_h
    g = two_sin_h * inv_p
    if any_small:
        g = np.where(small, 1.0 - (h * h) * (1.0 / 6.0), g)
    c1, s1 = g * cos_h, g * sin_h
    c2 = c1 - 0.5 * (g * g)
    sin_p, cos_p = two_sin_h * cos_h, 1.0 - two_sin_h * sin_h  # sin, cos of phi
    s2 = (sin_p - phi * cos_p) * (inv_p * inv_p)
    if any_small:
        s2 = np.where(small, phi * (1.0 / 3.0 - (phi * phi) * (1.0 / 30.0)), s2)
    a_dt = a * dt_s
    lx = dt_s * (v * c1 + a_dt * c2)  # displacement in the start heading's frame
    ly = dt_s * (v * s1 + a_dt * s2)
    cos_t, sin_t = np.cos(th), np.sin(th)
    sin_new = sin_t * cos_p + cos_t * sin_p
    cos_new = cos_t * cos_p - sin_t * sin_p
    out = (px + cos_t * lx - sin_t * ly, py + sin_t * lx + cos_t * ly, th + phi, v + a_dt, a, w)
    return out, sin_new, cos_new


def motion_model(x: np.ndarray, dt_s: float) -> np.ndarray:
    """Exact CTRA transition over dt_s seconds. x: (..., 6) -> (..., 6), heading wrapped.

    Speed changes linearly (accel), heading linearly (yaw rate); the position is the exact
    integral of the speed along the turning heading, stable as yaw_rate -> 0.
    """
    x = np.asarray(x, dtype=np.float64)
    rows = np.atleast_2d(x).reshape(-1, STATE_DIM).T  # (6, M)
    out, _, _ = _ctra_rows(*rows, dt_s)
    out = np.stack(out, axis=-1)
    out[:, HEADING] = _wrap(out[:, HEADING])
    return out.reshape(x.shape)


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
# Internally sigma points are kept component-major, (D, N, S): each state component of all
# N filters' S sigma points is one contiguous (N, S) block, which keeps the elementwise
# CTRA arithmetic fast.


def merwe_weights(n: int, alpha: float, beta: float, kappa: float) -> tuple[np.ndarray, np.ndarray]:
    """(Wm, Wc), each (2n+1,), as filterpy.kalman.MerweScaledSigmaPoints computes them."""
    lam = alpha ** 2 * (n + kappa) - n
    wm = np.full(2 * n + 1, 0.5 / (n + lam))
    wc = wm.copy()
    wm[0] = lam / (n + lam)
    wc[0] = lam / (n + lam) + (1 - alpha ** 2 + beta)
    return wm, wc


def _cholesky_lower(p: np.ndarray) -> np.ndarray:
    """Batched lower Cholesky factor; on failure, clips eigenvalues to >= 1e-9 and retries."""
    try:
        return np.linalg.cholesky(p)
    except np.linalg.LinAlgError:
        evals, evecs = np.linalg.eigh(0.5 * (p + np.swapaxes(p, -1, -2)))
        fixed = (evecs * np.maximum(evals, 1e-9)[..., None, :]) @ np.swapaxes(evecs, -1, -2)
        return np.linalg.cholesky(fixed)


def _sigma_rows(x: np.ndarray, p: np.ndarray, alpha: float, kappa: float) -> np.ndarray:
    """Component-major Merwe sigma points (n, N, 2n+1) of x (N, n), p (N, n, n)."""
    n = x.shape[-1]
    lam = alpha ** 2 * (n + kappa) - n
    cols = _cholesky_lower((lam + n) * p).transpose(1, 0, 2)  # (n, N, n): [d, i, k] = L_i[d, k]
    xt = x.T[:, :, None]  # (n, N, 1)
    return np.concatenate([xt, xt + cols, xt - cols], axis=2)


def merwe_sigma_points(x: np.ndarray, p: np.ndarray, alpha: float, kappa: float) -> np.ndarray:
    """(N, 2n+1, n) Merwe scaled sigma points of means x (N, n), covariances p (N, n, n).

    Point 0 is the mean, points 1..n add the rows of the upper Cholesky factor of
    (lambda + n) P, points n+1..2n subtract them (filterpy's order and definition).
    """
    return _sigma_rows(np.asarray(x, np.float64), np.asarray(p, np.float64), alpha,
                       kappa).transpose(1, 2, 0)


def _weighted_outer(ra: np.ndarray, rb: np.ndarray, wc: np.ndarray) -> np.ndarray:
    """sum_s wc[s] ra[:, :, s] rb[:, :, s]^T: (A, N, S), (B, N, S) -> (N, A, B)."""
    return (ra * wc).transpose(1, 0, 2) @ rb.transpose(1, 2, 0)


def _inv_sym3(s: np.ndarray) -> np.ndarray:
    """(K, 3, 3) inverses of symmetric positive definite 3x3 matrices (adjugate / det)."""
    a, b, c, d, e, f = s[:, 0, 0], s[:, 0, 1], s[:, 0, 2], s[:, 1, 1], s[:, 1, 2], s[:, 2, 2]
    ca, cb, cc = d * f - e * e, c * e - b * f, b * e - c * d
    cd, ce, cf = a * f - c * c, b * c - a * e, a * d - b * b
    inv_det = 1.0 / (a * ca + b * cb + c * cc)
    return (np.stack([ca, cb, cc, cb, cd, ce, cc, ce, cf], axis=1) * inv_det[:, None]).reshape(-1, 3, 3)


def _symmetric(p: np.ndarray) -> np.ndarray:
    return 0.5 * (p + np.swapaxes(p, -1, -2))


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

    def predict(self, dt_s: float, Q: np.ndarray) -> None:
        """Propagate all filters dt_s seconds; Q: (6, 6) or (N, 6, 6) process noise."""
        if self.x.shape[0] == 0:
            return
        sig = _sigma_rows(self.x, self.P, self.alpha, self.kappa)  # (6, N, 13)
        rows, sin_th, cos_th = _ctra_rows(*sig, dt_s)
        sig = np.stack(rows)  # (6, N, 13)
        mean = sig @ self.Wm  # (6, N)
        mean[HEADING] = _wrap(np.arctan2(sin_th @ self.Wm, cos_th @ self.Wm))
        r = sig - mean[:, :, None]
        r[HEADING] = _wrap(r[HEADING])
        self.x = np.ascontiguousarray(mean.T)
        self.P = _symmetric(_weighted_outer(r, r, self.Wc) + Q)

    def update(self, z: np.ndarray, R: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Fuse measurements z (N, 3) with noise R ((3, 3) or (N, 3, 3)) where mask (N,) is True
        (all rows when None). Rows outside the mask, and their z, are untouched / ignored.

        The measurement model h(x) = x[:3] is linear, and the unscented transform is exact for
        linear maps: filterpy's unscented update (sigma points of the predicted (x, P), circular
        mean, wrapped residuals) gives z_pred = x[:3], Pxz = P[:, :3], S = P[:3, :3] + R, as long
        as no sigma point is more than pi from the mean heading. So this is that update in closed
        form (the Kalman update with H = [I3 0]), with the heading innovation wrapped.

        Returns (N,) float64 normalised innovation squared y^T S^-1 y (NaN outside the mask)."""
        x, p = self.x, self.P
        if x.shape[0] == 0:
            return np.zeros(0)
        # Every row is updated and rows outside the mask are then kept as they were: cheaper than
        # gathering and scattering the masked rows, and each row's arithmetic is the same.
        pxz = p[:, :, :MEAS_DIM]  # (N, 6, 3) = P H^T
        s_inv = _inv_sym3(p[:, :MEAS_DIM, :MEAS_DIM] + R)  # P and R symmetric: S is
        gain = pxz @ s_inv  # (N, 6, 3)
        y = np.asarray(z, dtype=np.float64) - x[:, :MEAS_DIM]  # (N, 3)
        y[:, HEADING] = _wrap(y[:, HEADING])
        x_new = state_add(x, (gain @ y[:, :, None])[:, :, 0])
        p_new = _symmetric(p - gain @ np.swapaxes(pxz, -1, -2))
        nis = np.einsum("ki,kij,kj->k", y, s_inv, y)
        if mask is None:
            self.x, self.P = x_new, p_new
            return nis
        mask = np.asarray(mask, dtype=bool)
        self.x = np.where(mask[:, None], x_new, x)
        self.P = np.where(mask[:, None, None], p_new, p)
        return np.where(mask, nis, np.nan)
