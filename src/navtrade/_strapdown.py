"""Compiled strapdown loops of the mechanizations (numba, cached on disk).

The one implementation of :meth:`navtrade.mechanization.Kinematic.propagate`,
:meth:`navtrade.mechanization.LocalLevel.propagate` and
:meth:`navtrade.mechanization.Wgs84.propagate`: one loop over IMU steps per run,
runs in parallel (``prange``), the state held in a few 3-vectors and 3x3 matrices.
Only every ``every``-th sample is written out, so the free INS needs memory
O(runs x output samples) instead of the (runs, steps, 3, 3) attitude history
(docs/performance.md). Compiled on the first call of an installation and cached
next to this file (``cache=True``); imported on first use, never by the CLI start-up.

The IMU errors are added inside the loop (:func:`navtrade.sensors._imu_kernel.sample_error`):
the increments integrated are ``delta + error``, so the free INS reads the truth's
ideal increments (steps, 3) once for all runs and holds no (runs, steps, 3) error array.

Arrays are C-contiguous float64: initial states ``C_nb0`` (runs, 3, 3), ``velocity0``
(runs, 3) m/s, ``position0_n`` (runs, 3) m (``wgs84``: latitude, longitude rad, height m);
increments ``delta_theta_b`` (1 or runs, steps, 3) rad and ``delta_v_b`` (1 or runs, steps, 3)
m/s; ``errors`` (flat-earth loops) an IMU error model of the runs
(:mod:`navtrade.sensors._imu_kernel`; all zero for increments already measured); ``step_s`` s.
Outputs at samples ``0, every, 2 every, ...``: C_nb (runs, out, 3, 3), velocity (runs, out, 3)
in the mechanization's velocity frame, velocity_n (runs, out, 3) NED, position_n (runs, out, 3);
with ``attitude`` False only position_n (the others have no samples).
"""

import types

import numpy as np
from numba import njit, prange
from numba.extending import register_jitable

import navtrade.earth as earth
from navtrade.sensors._imu_kernel import sample_error
from navtrade.units import G0_MPS2

# the Earth terms are earth.py's own functions, compiled from the same source (the
# truth and the ESKF call them in numpy). numba's cache checks this file only: after
# editing earth.py, delete navtrade/__pycache__/_strapdown.*.nbi/nbc.
for _function in (earth.radii_m, earth.normal_gravity_mps2, earth.strapdown_step_terms):
    register_jitable(_function)

_SERIES_ANGLE2_RAD2 = 1e-4
"""Below this squared angle (|a| <= 0.01 rad a step: rates up to 5.7 deg/s at 10 Hz, 57 deg/s
at 100 Hz) sin(a/2)/a and cos(a/2) by their Taylor series to a^8: the first term left out is
below 1e-29 of the sum, far under rounding, and the step needs no square root, sine or cosine."""


@njit(cache=True, inline="always")
def _rotation(x, y, z, out):
    """``out = exp([(x, y, z) x])`` through the unit quaternion, as scipy's
    ``Rotation.from_rotvec(...).as_matrix()`` computes it (the truth's primitive), to rounding."""
    angle2 = x * x + y * y + z * z
    if angle2 <= _SERIES_ANGLE2_RAD2:
        a4 = angle2 * angle2
        scale = 0.5 - angle2 / 48.0 + a4 / 3840.0 - a4 * angle2 / 645120.0 + a4 * a4 / 185794560.0
        qw = 1.0 - angle2 / 8.0 + a4 / 384.0 - a4 * angle2 / 46080.0 + a4 * a4 / 10321920.0
    else:
        angle = np.sqrt(angle2)
        scale = np.sin(0.5 * angle) / angle
        qw = np.cos(0.5 * angle)
    qx, qy, qz = scale * x, scale * y, scale * z
    x2, y2, z2, w2 = qx * qx, qy * qy, qz * qz, qw * qw
    xy, zw, xz, yw, yz, xw = qx * qy, qz * qw, qx * qz, qy * qw, qy * qz, qx * qw
    out[0, 0], out[0, 1], out[0, 2] = x2 - y2 - z2 + w2, 2.0 * (xy - zw), 2.0 * (xz + yw)
    out[1, 0], out[1, 1], out[1, 2] = 2.0 * (xy + zw), -x2 + y2 - z2 + w2, 2.0 * (yz - xw)
    out[2, 0], out[2, 1], out[2, 2] = 2.0 * (xz - yw), 2.0 * (yz + xw), -x2 - y2 + z2 + w2


@njit(cache=True, inline="always")
def _matmul(A, B, out):
    """``out = A @ B`` for 3x3 matrices (out must not alias A or B)."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[i, 0] * B[0, j] + A[i, 1] * B[1, j] + A[i, 2] * B[2, j]


@njit(cache=True, inline="always")
def _store(C, velocity, velocity_n, position, r, j, C_out, velocity_out, velocity_n_out, position_out):
    for i in range(3):
        position_out[r, j, i] = position[i]
    if C_out.shape[1] > 0:
        for i in range(3):
            velocity_out[r, j, i] = velocity[i]
            velocity_n_out[r, j, i] = velocity_n[i]
            for m in range(3):
                C_out[r, j, i, m] = C[i, m]


@njit(cache=True, inline="always")
def _outputs(runs, out, attitude):
    kept = out if attitude else 0
    return np.empty((runs, kept, 3, 3)), np.empty((runs, kept, 3)), np.empty((runs, kept, 3)), np.empty((runs, out, 3))


@njit(cache=True, inline="always")
def kinematic_step(C, C_next, step, v_b, v_n, p, dtheta, dv, step_s):
    """One step of :func:`kinematic` on the increments dtheta, dv (3,): ``C_next``, ``v_b``,
    ``v_n``, ``p`` updated (``step`` is scratch); the caller makes ``C_next`` its C."""
    _rotation(dtheta[0], dtheta[1], dtheta[2], step)
    _matmul(C, step, C_next)
    for i in range(3):
        v_b[i] += dv[i]
    for i in range(3):
        v_next = C_next[i, 0] * v_b[0] + C_next[i, 1] * v_b[1] + C_next[i, 2] * v_b[2]
        p[i] += 0.5 * step_s * (v_n[i] + v_next)
        v_n[i] = v_next


@njit(cache=True, inline="always")
def local_level_step(C, C_next, step, v, v_next, p, dtheta, dv, step_s):
    """One step of :func:`local_level` on the increments dtheta, dv (3,): ``C_next``, ``v``,
    ``p`` updated (``step``, ``v_next`` are scratch); the caller makes ``C_next`` its C."""
    _rotation(0.5 * dtheta[0], 0.5 * dtheta[1], 0.5 * dtheta[2], step)
    _matmul(C, step, C_next)  # C_mid
    for i in range(3):
        v_next[i] = v[i] + (C_next[i, 0] * dv[0] + C_next[i, 1] * dv[1] + C_next[i, 2] * dv[2])
    v_next[2] += G0_MPS2 * step_s  # NED gravity (0, 0, g0) over one step, m/s
    for i in range(3):
        p[i] += 0.5 * step_s * (v[i] + v_next[i])
        v[i] = v_next[i]
    _rotation(dtheta[0], dtheta[1], dtheta[2], step)
    _matmul(C, step, C_next)


@njit(cache=True, parallel=True)
def kinematic(C_nb0, velocity0_b, position0_n, delta_theta_b, delta_v_b, errors, step_s, every, attitude):
    """The paper's recursion per step k: ``C[k+1] = C[k] exp([dtheta x])``,
    ``v_b[k+1] = v_b[k] + dv_b``, ``v_n = C v_b``, ``p[k+1] = p[k] + h (v_n[k] + v_n[k+1]) / 2``."""
    runs, steps = C_nb0.shape[0], delta_theta_b.shape[1]
    out = steps // every + 1
    C_out, velocity_out, velocity_n_out, position_out = _outputs(runs, out, attitude)
    for r in prange(runs):
        b = np.int64(r) if delta_theta_b.shape[0] > 1 else np.int64(0)  # one type: a prange index may be unsigned
        C, C_next, step = C_nb0[r].copy(), np.empty((3, 3)), np.empty((3, 3))
        v_b, p = velocity0_b[r].copy(), position0_n[r].copy()
        gm_state, e_theta, e_v = np.zeros((2, 3)), np.empty(3), np.empty(3)
        v_n = C @ v_b
        _store(C, v_b, v_n, p, r, 0, C_out, velocity_out, velocity_n_out, position_out)
        for k in range(steps):
            dtheta, dv = delta_theta_b[b, k], delta_v_b[b, k]
            sample_error(errors, r, k, 0, dtheta, gm_state, e_theta)
            sample_error(errors, r, k, 1, dv, gm_state, e_v)
            for i in range(3):
                e_theta[i] = dtheta[i] + e_theta[i]
                e_v[i] = dv[i] + e_v[i]
            kinematic_step(C, C_next, step, v_b, v_n, p, e_theta, e_v, step_s)
            C, C_next = C_next, C
            if (k + 1) % every == 0:
                _store(C, v_b, v_n, p, r, (k + 1) // every, C_out, velocity_out, velocity_n_out, position_out)
    return C_out, velocity_out, velocity_n_out, position_out


@njit(cache=True, parallel=True)
def local_level(C_nb0, velocity0_n, position0_n, delta_theta_b, delta_v_b, errors, step_s, every, attitude):
    """Flat-earth specific-force strapdown per step k: ``v[k+1] = v[k] + C_mid dv_b + g h``
    with ``C_mid = C[k] exp([dtheta / 2 x])``, the trapezoid position, ``C[k+1] = C[k] exp([dtheta x])``."""
    runs, steps = C_nb0.shape[0], delta_theta_b.shape[1]
    out = steps // every + 1
    C_out, velocity_out, _, position_out = _outputs(runs, out, attitude)
    for r in prange(runs):
        b = np.int64(r) if delta_theta_b.shape[0] > 1 else np.int64(0)  # one type: a prange index may be unsigned
        C, C_next, step = C_nb0[r].copy(), np.empty((3, 3)), np.empty((3, 3))
        v, p = velocity0_n[r].copy(), position0_n[r].copy()
        gm_state, dtheta, dv, v_next = np.zeros((2, 3)), np.empty(3), np.empty(3), np.empty(3)
        _store(C, v, v, p, r, 0, C_out, velocity_out, velocity_out, position_out)
        for k in range(steps):
            sample_error(errors, r, k, 0, delta_theta_b[b, k], gm_state, dtheta)
            sample_error(errors, r, k, 1, delta_v_b[b, k], gm_state, dv)
            for i in range(3):
                dtheta[i] = delta_theta_b[b, k, i] + dtheta[i]
                dv[i] = delta_v_b[b, k, i] + dv[i]
            local_level_step(C, C_next, step, v, v_next, p, dtheta, dv, step_s)
            C, C_next = C_next, C
            if (k + 1) % every == 0:
                _store(C, v, v, p, r, (k + 1) // every, C_out, velocity_out, velocity_out, position_out)
    return C_out, velocity_out, velocity_out, position_out


@njit(cache=True, inline="always")
def _cross_columns(zeta_n, zeta_e, zeta_d, A, out):
    """``out = [zeta x] A`` for a 3x3 matrix A (out must not alias A)."""
    for j in range(3):
        out[0, j] = zeta_e * A[2, j] - zeta_d * A[1, j]
        out[1, j] = zeta_d * A[0, j] - zeta_n * A[2, j]
        out[2, j] = zeta_n * A[1, j] - zeta_e * A[0, j]


@njit(cache=True, inline="always")
def wgs84_step(C, C_next, step, SC, SSC, C_frame, v, v_next, u, p, sigma, dv, h):
    """One step of :func:`wgs84` on the corrected increments sigma, dv (3,): ``C_next``, ``v``,
    ``p`` updated (the others are scratch); the caller makes ``C_next`` its C."""
    zn, ze, zd, drift_n, drift_e, drift_d, north_scale, east_scale = earth.strapdown_step_terms(
        p[0], p[2], v[0], v[1], v[2], h)
    for i in range(3):
        u[i] = C[i, 0] * dv[0] + C[i, 1] * dv[1] + C[i, 2] * dv[2]
    v_next[0] = v[0] + u[0] - 0.5 * (ze * u[2] - zd * u[1]) + drift_n
    v_next[1] = v[1] + u[1] - 0.5 * (zd * u[0] - zn * u[2]) + drift_e
    v_next[2] = v[2] + u[2] - 0.5 * (zn * u[1] - ze * u[0]) + drift_d
    p[0] += 0.5 * h * (v[0] + v_next[0]) * north_scale
    p[1] += 0.5 * h * (v[1] + v_next[1]) * east_scale
    p[2] -= 0.5 * h * (v[2] + v_next[2])
    for i in range(3):
        v[i] = v_next[i]
    _cross_columns(zn, ze, zd, C, SC)
    _cross_columns(zn, ze, zd, SC, SSC)
    for i in range(3):
        for j in range(3):
            C_frame[i, j] = C[i, j] - SC[i, j] + 0.5 * SSC[i, j]
    _rotation(sigma[0], sigma[1], sigma[2], step)
    _matmul(C_frame, step, C_next)


@njit(cache=True, parallel=True)
def wgs84(C_nb0, velocity0_n, position0, sigma_b, dv_b, step_s, every):
    """WGS-84 strapdown per step k on coning/sculling-corrected increments ``sigma``, ``dv'``
    with the Earth terms of state k (:func:`navtrade.earth.strapdown_step_terms`)::

        u = C[k] dv',  v[k+1] = v[k] + u - zeta x u / 2 + drift
        lat, lon, h_e: trapezoid on v scaled by 1/(M + h_e), 1/((N + h_e) cos lat), -1
        C[k+1] = (I - [zeta x] + [zeta x]^2 / 2) C[k] exp([sigma x])

    (:class:`navtrade.mechanization.Wgs84`; positions are latitude, longitude, height)."""
    runs, steps = sigma_b.shape[0], sigma_b.shape[1]
    out = steps // every + 1
    C_out, velocity_out = np.empty((runs, out, 3, 3)), np.empty((runs, out, 3))
    position_out = np.empty((runs, out, 3))
    h = step_s
    for r in prange(runs):
        C, C_next, step = C_nb0[r].copy(), np.empty((3, 3)), np.empty((3, 3))
        SC, SSC, C_frame = np.empty((3, 3)), np.empty((3, 3)), np.empty((3, 3))
        v, p = velocity0_n[r].copy(), position0[r].copy()
        u, v_next = np.empty(3), np.empty(3)
        _store(C, v, v, p, r, 0, C_out, velocity_out, velocity_out, position_out)
        for k in range(steps):
            wgs84_step(C, C_next, step, SC, SSC, C_frame, v, v_next, u, p, sigma_b[r, k], dv_b[r, k], h)
            C, C_next = C_next, C
            if (k + 1) % every == 0:
                _store(C, v, v, p, r, (k + 1) // every, C_out, velocity_out, velocity_out, position_out)
    return C_out, velocity_out, velocity_out, position_out


def _serial(loop):
    """``loop`` compiled without threads, under its own name: numba's disk cache is keyed by
    the function's name, and the threaded and serial builds must not overwrite each other."""
    function = types.FunctionType(loop.py_func.__code__, loop.py_func.__globals__, loop.py_func.__name__ + "_serial")
    function.__qualname__ = function.__name__
    return njit(cache=True)(function)


# The same loops without threads, for short calls (the ESKF's segments between updates:
# tens of steps): waking the thread pool costs more than such a call's work.
SERIAL = {loop.py_func.__name__: _serial(loop) for loop in (kinematic, local_level, wgs84)}
