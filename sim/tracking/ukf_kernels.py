"""Compiled per-filter loops of the batched CTRA UKF (numba, cached on disk after the first run).

`sim.tracking.ukf` is the interface; this module holds its arithmetic: the CTRA step of one state, the
Merwe sigma points of one filter, and one filter's predict and (linear, closed-form) update, each
looped over all N filters in one call. On ~90 filters of 6 states the NumPy formulation spent
most of its time in the ~100 small array operations per tick, not in arithmetic (issue 13's
profile); here each filter's 6x6 work stays in registers and cache.

Conventions as sim.tracking.ukf: state [x, y, heading, speed, accel, yaw_rate], heading wrapped to
(-pi, pi] by `wrap` (the scalar form of sim.tracking.ukf._wrap), sigma point k + 1 = x + column k of the
lower Cholesky factor of (lambda + n) P, point n + 1 + k = x - that column (filterpy's order).
No fastmath: results are deterministic, so a seed still gives the same shard bytes.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["ctra_states", "sigma_points", "predict", "update"]

_TWO_PI = 2.0 * math.pi
_SERIES_MAX_PHI = 1e-4  # below this |yaw_rate * dt| the integrals use Taylor series
_N = 6  # state dimension
_S = 2 * _N + 1  # sigma points


@njit(cache=True)
def wrap(angle_rad):
    """Wrap to (-pi, pi] (same formula as sim.tracking.ukf._wrap)."""
    return angle_rad - _TWO_PI * math.ceil((angle_rad - math.pi) / _TWO_PI)


@njit(cache=True)
def ctra(px, py, th, v, a, w, dt_s):
    """One CTRA step of one state: (x, y, heading NOT wrapped, speed, sin and cos of the new
    heading); accel and yaw rate are constant.

    The position is v dt (c1, s1) + a dt^2 (c2, s2) rotated by the start heading, with
    phi = w dt, (c1, s1) = int_0^1 (cos, sin)(phi u) du and (c2, s2) = int_0^1 u (cos, sin)(phi u) du,
    written in half-angle form (h = phi / 2, g = sin(h) / h: c1 = g cos h, s1 = g sin h,
    c2 = c1 - g^2 / 2) so that nothing cancels as phi -> 0; for |phi| < 1e-4, g and s2 use their
    Taylor series (exact to rounding there), so yaw_rate = 0 needs no special case.
    """
    phi = w * dt_s
    h = 0.5 * phi
    sin_h, cos_h = math.sin(h), math.cos(h)
    two_sin_h = 2.0 * sin_h
    sin_p, cos_p = two_sin_h * cos_h, 1.0 - two_sin_h * sin_h  # sin, cos of phi
    if abs(phi) < _SERIES_MAX_PHI:
        g = 1.0 - (h * h) * (1.0 / 6.0)
        s2 = phi * (1.0 / 3.0 - (phi * phi) * (1.0 / 30.0))
    else:
        inv_p = 1.0 / phi
        g = two_sin_h * inv_p
        s2 = (sin_p - phi * cos_p) * (inv_p * inv_p)
    c1, s1 = g * cos_h, g * sin_h
    c2 = c1 - 0.5 * (g * g)
    a_dt = a * dt_s
    lx = dt_s * (v * c1 + a_dt * c2)  # displacement in the start heading's frame
    ly = dt_s * (v * s1 + a_dt * s2)
    cos_t, sin_t = math.cos(th), math.sin(th)
    sin_new = sin_t * cos_p + cos_t * sin_p
    cos_new = cos_t * cos_p - sin_t * sin_p
    return (px + cos_t * lx - sin_t * ly, py + sin_t * lx + cos_t * ly, th + phi, v + a_dt,
            sin_new, cos_new)


@njit(cache=True)
def ctra_states(x, dt_s):
    """(M, 6) states -> (M, 6) states dt_s later, heading wrapped."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        px, py, th, v, _, _ = ctra(x[i, 0], x[i, 1], x[i, 2], x[i, 3], x[i, 4], x[i, 5], dt_s)
        out[i, 0], out[i, 1], out[i, 2], out[i, 3] = px, py, wrap(th), v
        out[i, 4], out[i, 5] = x[i, 4], x[i, 5]
    return out


@njit(cache=True)
def _cholesky_into(a, lower):
    """Lower Cholesky factor of the symmetric (n, n) `a` (its lower triangle is read) into
    `lower`; False when `a` is not positive definite."""
    n = a.shape[0]
    for j in range(n):
        s = a[j, j]
        for k in range(j):
            s -= lower[j, k] * lower[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        lower[j, j] = d
        for r in range(j + 1, n):
            t = a[r, j]
            for k in range(j):
                t -= lower[r, k] * lower[j, k]
            lower[r, j] = t / d
        for r in range(j):
            lower[r, j] = 0.0
    return True


@njit(cache=True)
def _sigma_into(x, p, scale, sig, lower, scaled):
    """Merwe sigma points (13, 6) of mean x (6,), covariance p (6, 6) into `sig`; False when
    scale * p is not positive definite."""
    for r in range(_N):
        for c in range(_N):
            scaled[r, c] = scale * p[r, c]
    if not _cholesky_into(scaled, lower):
        return False
    for d in range(_N):
        sig[0, d] = x[d]
        for k in range(_N):
            sig[1 + k, d] = x[d] + lower[d, k]
            sig[1 + _N + k, d] = x[d] - lower[d, k]
    return True


@njit(cache=True)
def sigma_points(x, p, scale):
    """(N, 13, 6) sigma points of x (N, 6), p (N, 6, 6), and (N,) bool: False where
    scale * p is not positive definite (those rows' points are undefined)."""
    n = x.shape[0]
    out = np.zeros((n, _S, _N))
    ok = np.ones(n, np.bool_)
    lower, scaled = np.zeros((_N, _N)), np.zeros((_N, _N))
    for i in range(n):
        ok[i] = _sigma_into(x[i], p[i], scale, out[i], lower, scaled)
    return out, ok


@njit(cache=True)
def predict(x, p, q, dt_s, scale, wm, wc):
    """Unscented predict of every filter: x (N, 6), p (N, 6, 6), q (N, 6, 6) process noise.

    Returns (x', P', ok): ok[i] False where scale * p[i] was not positive definite; those rows
    of x', P' are left as x, P for the caller to repair and redo. The mean heading is circular
    (atan2 of the weighted sines and cosines), residual headings are wrapped, and P' is exactly
    symmetric (upper triangle computed, mirrored; Q symmetrised)."""
    n = x.shape[0]
    x_out, p_out = x.copy(), p.copy()
    ok = np.ones(n, np.bool_)
    sig = np.empty((_S, _N))
    sn, cs = np.empty(_S), np.empty(_S)
    mean, r = np.empty(_N), np.empty((_S, _N))
    lower, scaled = np.zeros((_N, _N)), np.zeros((_N, _N))
    for i in range(n):
        if not _sigma_into(x[i], p[i], scale, sig, lower, scaled):
            ok[i] = False
            continue
        for s in range(_S):
            px, py, th, v, sn[s], cs[s] = ctra(sig[s, 0], sig[s, 1], sig[s, 2], sig[s, 3],
                                               sig[s, 4], sig[s, 5], dt_s)
            sig[s, 0], sig[s, 1], sig[s, 2], sig[s, 3] = px, py, th, v
        for d in range(_N):
            m = 0.0
            for s in range(_S):
                m += wm[s] * sig[s, d]
            mean[d] = m
        ms, mc = 0.0, 0.0
        for s in range(_S):
            ms += wm[s] * sn[s]
            mc += wm[s] * cs[s]
        mean[2] = wrap(math.atan2(ms, mc))
        for s in range(_S):
            for d in range(_N):
                r[s, d] = sig[s, d] - mean[d]
            r[s, 2] = wrap(r[s, 2])
        for a in range(_N):
            x_out[i, a] = mean[a]
            for b in range(a, _N):
                c = 0.0
                for s in range(_S):
                    c += wc[s] * r[s, a] * r[s, b]
                c += 0.5 * (q[i, a, b] + q[i, b, a])
                p_out[i, a, b] = c
                p_out[i, b, a] = c
    return x_out, p_out, ok


@njit(cache=True)
def update(x, p, z, r, mask):
    """Kalman update with H = [I3 0] (the unscented update for this linear measurement model,
    see sim.tracking.ukf.BatchedUKF.update) of the rows where mask (N,) is True: z (N, 3), r (N, 3, 3).

    Returns (x', P', nis): the heading innovation and the new heading are wrapped, P' is
    symmetrised, nis is y^T S^-1 y (NaN outside the mask, where x, P are kept)."""
    n = x.shape[0]
    x_out, p_out = x.copy(), p.copy()
    nis = np.full(n, np.nan)
    si = np.empty((3, 3))
    gain = np.empty((_N, 3))
    y = np.empty(3)
    pn = np.empty((_N, _N))
    for i in range(n):
        if not mask[i]:
            continue
        a = p[i, 0, 0] + r[i, 0, 0]
        b = p[i, 0, 1] + r[i, 0, 1]
        c = p[i, 0, 2] + r[i, 0, 2]
        d = p[i, 1, 1] + r[i, 1, 1]
        e = p[i, 1, 2] + r[i, 1, 2]
        f = p[i, 2, 2] + r[i, 2, 2]
        ca, cb, cc = d * f - e * e, c * e - b * f, b * e - c * d  # adjugate of symmetric S
        cd, ce, cf = a * f - c * c, b * c - a * e, a * d - b * b
        inv_det = 1.0 / (a * ca + b * cb + c * cc)
        si[0, 0], si[0, 1], si[0, 2] = ca * inv_det, cb * inv_det, cc * inv_det
        si[1, 0], si[1, 1], si[1, 2] = cb * inv_det, cd * inv_det, ce * inv_det
        si[2, 0], si[2, 1], si[2, 2] = cc * inv_det, ce * inv_det, cf * inv_det
        for row in range(_N):
            for k in range(3):
                g = 0.0
                for j in range(3):
                    g += p[i, row, j] * si[j, k]
                gain[row, k] = g
        y[0], y[1] = z[i, 0] - x[i, 0], z[i, 1] - x[i, 1]
        y[2] = wrap(z[i, 2] - x[i, 2])
        for row in range(_N):
            x_out[i, row] = x[i, row] + gain[row, 0] * y[0] + gain[row, 1] * y[1] + gain[row, 2] * y[2]
        x_out[i, 2] = wrap(x_out[i, 2])
        for row in range(_N):
            for col in range(_N):
                pn[row, col] = p[i, row, col] - (gain[row, 0] * p[i, col, 0] + gain[row, 1]
                                                 * p[i, col, 1] + gain[row, 2] * p[i, col, 2])
        for row in range(_N):
            for col in range(row, _N):
                v = 0.5 * (pn[row, col] + pn[col, row])
                p_out[i, row, col] = v
                p_out[i, col, row] = v
        q = 0.0
        for j in range(3):
            for k in range(3):
                q += y[j] * si[j, k] * y[k]
        nis[i] = q
    return x_out, p_out, nis
