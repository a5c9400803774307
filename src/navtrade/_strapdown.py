"""Compiled strapdown loops of the mechanizations (numba, cached on disk).

The one implementation of :meth:`navtrade.mechanization.Kinematic.propagate`,
:meth:`navtrade.mechanization.LocalLevel.propagate` and
:meth:`navtrade.mechanization.Wgs84.propagate`: one loop over IMU steps per run,
runs in parallel (``prange``), the state held in a few 3-vectors and 3x3 matrices.
Only every ``every``-th sample is written out, so the free INS needs memory
O(runs x output samples) instead of the (runs, steps, 3, 3) attitude history
(docs/performance.md). Compiled on the first call of an installation and cached
next to this file (``cache=True``); imported on first use, never by the CLI start-up.

The IMU errors are drawn and added inside the loop (:func:`navtrade.sensors._imu_kernel.step_errors`):
the increments integrated are ``delta + error``, so the free INS reads the truth's
ideal increments (steps, 3) once for all runs and holds no (runs, steps, 3) error array.

Arrays are C-contiguous float64: initial states ``C_nb0`` (runs, 3, 3), ``velocity0``
(runs, 3) m/s, ``position0_n`` (runs, 3) m (``wgs84``: latitude, longitude rad, height m);
increments ``delta_theta_b`` (1 or runs, steps, 3) rad and ``delta_v_b`` (1 or runs, steps, 3)
m/s; ``errors`` an IMU error model of the runs
(:mod:`navtrade.sensors._imu_kernel`; all zero for increments already measured); ``step_s`` s.
Outputs at samples ``0, every, 2 every, ...``: C_nb (runs, out, 3, 3), velocity (runs, out, 3)
in the mechanization's velocity frame, velocity_n (runs, out, 3) NED, position_n (runs, out, 3);
with ``attitude`` False only position_n (the others have no samples). position_n is the
position minus ``reference_n`` (out, 3): with the truth's, the free INS's errors, stored as
they are computed instead of by a second pass over the runs; zeros give the positions
themselves (``x - 0.0`` is ``x``, bit for bit).
"""

import types

import numpy as np
from numba import njit, prange
from numba.extending import register_jitable

import navtrade.earth as earth
from navtrade.sensors._imu_kernel import block_shape, step_errors
from navtrade.units import G0_MPS2

# the Earth terms are earth.py's own functions, compiled from the same source (the
# truth and the ESKF call them in numpy). numba's cache checks this file only: after
# editing earth.py, delete navtrade/__pycache__/_strapdown.*.nbi/nbc.
for _function in (earth.radii_m, earth.normal_gravity_mps2, earth.strapdown_step_terms, earth.geodetic_offset_n,
                  earth.geodetic_corrected):
    register_jitable(_function)

_SERIES_ANGLE2_RAD2 = 1e-4
"""Below this squared angle (|a| <= 0.01 rad a step: rates up to 5.7 deg/s at 10 Hz, 57 deg/s
at 100 Hz) sin(a/2)/a and cos(a/2) by their Taylor series to a^8: the first term left out is
below 1e-29 of the sum, far under rounding, and the step needs no square root, sine or cosine."""


@njit(cache=True, inline="always")
def rotation_matrix(x, y, z):
    """``exp([(x, y, z) x])`` through the unit quaternion, as scipy's
    ``Rotation.from_rotvec(...).as_matrix()`` computes it (the truth's primitive), to rounding;
    a row-major 9-tuple (held in registers: a 3x3 array costs a third more a step)."""
    angle2 = x * x + y * y + z * z
    if angle2 <= _SERIES_ANGLE2_RAD2:
        # times the reciprocals, folded at compile time: seven divisions cost a fifth of a step
        a4 = angle2 * angle2
        a6, a8 = a4 * angle2, a4 * a4
        scale = 0.5 - angle2 * (1 / 48) + a4 * (1 / 3840) - a6 * (1 / 645120) + a8 * (1 / 185794560)
        qw = 1.0 - angle2 * (1 / 8) + a4 * (1 / 384) - a6 * (1 / 46080) + a8 * (1 / 10321920)
    else:
        angle = np.sqrt(angle2)
        scale = np.sin(0.5 * angle) / angle
        qw = np.cos(0.5 * angle)
    qx, qy, qz = scale * x, scale * y, scale * z
    x2, y2, z2, w2 = qx * qx, qy * qy, qz * qz, qw * qw
    xy, zw, xz, yw, yz, xw = qx * qy, qz * qw, qx * qz, qy * qw, qy * qz, qx * qw
    return (x2 - y2 - z2 + w2, 2.0 * (xy - zw), 2.0 * (xz + yw),
            2.0 * (xy + zw), -x2 + y2 - z2 + w2, 2.0 * (yz - xw),
            2.0 * (xz - yw), 2.0 * (yz + xw), -x2 - y2 + z2 + w2)


@njit(cache=True, inline="always")
def _rotation(x, y, z, out):
    """:func:`rotation_matrix` into the 3x3 array ``out``."""
    _unpack(rotation_matrix(x, y, z), out)


@njit(cache=True, inline="always")
def _product(A, B):
    """``A @ B`` of 3x3 matrices held as row-major 9-tuples, each entry summed in order."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = B
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


@njit(cache=True, inline="always")
def _apply(A, x):
    """``A @ x`` of a 9-tuple matrix and a 3-tuple vector."""
    return (A[0] * x[0] + A[1] * x[1] + A[2] * x[2], A[3] * x[0] + A[4] * x[1] + A[5] * x[2],
            A[6] * x[0] + A[7] * x[1] + A[8] * x[2])


@njit(cache=True, inline="always")
def _pack(A):
    """A 3x3 array as a row-major 9-tuple."""
    return A[0, 0], A[0, 1], A[0, 2], A[1, 0], A[1, 1], A[1, 2], A[2, 0], A[2, 1], A[2, 2]


@njit(cache=True, inline="always")
def _unpack(A, out):
    """A 9-tuple into the 3x3 array ``out``."""
    for i in range(3):
        for j in range(3):
            out[i, j] = A[3 * i + j]


@njit(cache=True, inline="always")
def _matmul(A, B, out):
    """``out = A @ B`` for 3x3 arrays (out may alias A or B: the product is formed first)."""
    _unpack(_product(_pack(A), _pack(B)), out)


@njit(cache=True, inline="always")
def _store(C, velocity, velocity_n, position, r, j, C_out, velocity_out, velocity_n_out, position_out, reference_n):
    """Write output sample ``j`` of run ``r``: C a 9-tuple, the vectors 3-tuples; the
    position minus ``reference_n[j]``, the attitude and velocities only where ``C_out``
    has samples."""
    _store_position(position, r, j, position_out, reference_n)
    if C_out.shape[1] > 0:
        _store_state(C, velocity, velocity_n, r, j, C_out, velocity_out, velocity_n_out)


@njit(cache=True, inline="always")
def _store_position(position, r, j, position_out, reference_n):
    """``position - reference_n[j]`` into ``position_out[r, j]``: straight-line code, so numba's
    pruning removes the reference counts its inlined array arguments take (a count is an
    atomic operation on the shared array, which the threads would contend for at every sample)."""
    position_out[r, j, 0] = position[0] - reference_n[j, 0]
    position_out[r, j, 1] = position[1] - reference_n[j, 1]
    position_out[r, j, 2] = position[2] - reference_n[j, 2]


@njit(cache=True, inline="always")
def _store_state(C, velocity, velocity_n, r, j, C_out, velocity_out, velocity_n_out):
    """The attitude (9-tuple) and velocities (3-tuples) into output sample ``j`` of run ``r``."""
    for i in range(3):
        velocity_out[r, j, i] = velocity[i]
        velocity_n_out[r, j, i] = velocity_n[i]
        for m in range(3):
            C_out[r, j, i, m] = C[3 * i + m]


@njit(cache=True, inline="always")
def _outputs(runs, out, attitude):
    kept = out if attitude else 0
    return np.empty((runs, kept, 3, 3)), np.empty((runs, kept, 3)), np.empty((runs, kept, 3)), np.empty((runs, out, 3))


@njit(cache=True, inline="always")
def kinematic_step(C, v_b, v_n, p, dtheta, dv, step_s):
    """One step of :func:`kinematic` on the increments dtheta, dv: the next ``C`` (9-tuple),
    ``v_b``, ``v_n``, ``p`` (3-tuples) from this step's."""
    C_next = _product(C, rotation_matrix(dtheta[0], dtheta[1], dtheta[2]))
    v_b = (v_b[0] + dv[0], v_b[1] + dv[1], v_b[2] + dv[2])
    v_next = _apply(C_next, v_b)
    half = 0.5 * step_s
    p = (p[0] + half * (v_n[0] + v_next[0]), p[1] + half * (v_n[1] + v_next[1]), p[2] + half * (v_n[2] + v_next[2]))
    return C_next, v_b, v_next, p


@njit(cache=True, inline="always")
def local_level_step(C, v, p, dtheta, dv, step_s):
    """One step of :func:`local_level` on the increments dtheta, dv: the next ``C`` (9-tuple),
    ``v``, ``p`` (3-tuples) from this step's."""
    C_mid = _product(C, rotation_matrix(0.5 * dtheta[0], 0.5 * dtheta[1], 0.5 * dtheta[2]))
    u = _apply(C_mid, dv)
    v_next = (v[0] + u[0], v[1] + u[1], (v[2] + u[2]) + G0_MPS2 * step_s)  # NED gravity (0, 0, g0) over one step
    half = 0.5 * step_s
    p = (p[0] + half * (v[0] + v_next[0]), p[1] + half * (v[1] + v_next[1]), p[2] + half * (v[2] + v_next[2]))
    return _product(C, rotation_matrix(dtheta[0], dtheta[1], dtheta[2])), v_next, p


@njit(cache=True, inline="always")
def _vector(a):
    return a[0], a[1], a[2]


@njit(cache=True, inline="always")
def _increments(errors, r, k, delta_theta_b, delta_v_b, b, gm_state, block, e_theta, e_v):
    """The measured increments of run ``r`` at step ``k`` (3-tuples): ideal plus the IMU
    error model's (``block``, ``e_theta``, ``e_v`` are scratch)."""
    step_errors(errors, r, k, delta_theta_b[b, k], delta_v_b[b, k], gm_state, block, e_theta, e_v)
    return ((delta_theta_b[b, k, 0] + e_theta[0], delta_theta_b[b, k, 1] + e_theta[1], delta_theta_b[b, k, 2] + e_theta[2]),
            (delta_v_b[b, k, 0] + e_v[0], delta_v_b[b, k, 1] + e_v[1], delta_v_b[b, k, 2] + e_v[2]))


@njit(cache=True)
def _kinematic_run(r, C_nb0, velocity0_b, position0_n, delta_theta_b, delta_v_b, errors, step_s, every, outputs,
                   reference_n):
    """Run ``r`` of :func:`kinematic` (a function of its own: numba's parallel analysis
    cannot follow the tuple state through a ``prange`` body)."""
    C_out, velocity_out, velocity_n_out, position_out = outputs
    b = r if delta_theta_b.shape[0] > 1 else 0
    gm_state, e_theta, e_v = np.zeros((2, 3)), np.empty(3), np.empty(3)
    block = np.empty(block_shape(errors))
    C, v_b, p = _pack(C_nb0[r]), _vector(velocity0_b[r]), _vector(position0_n[r])
    v_n = _vector(C_nb0[r] @ velocity0_b[r])
    _store(C, v_b, v_n, p, r, 0, C_out, velocity_out, velocity_n_out, position_out, reference_n)
    j, left = 0, every  # the output sample and the steps to the next: no division a step
    for k in range(delta_theta_b.shape[1]):
        dtheta, dv = _increments(errors, r, k, delta_theta_b, delta_v_b, b, gm_state, block, e_theta, e_v)
        C, v_b, v_n, p = kinematic_step(C, v_b, v_n, p, dtheta, dv, step_s)
        left -= 1
        if left == 0:
            j, left = j + 1, every
            _store(C, v_b, v_n, p, r, j, C_out, velocity_out, velocity_n_out, position_out, reference_n)


@njit(cache=True, parallel=True)
def kinematic(C_nb0, velocity0_b, position0_n, delta_theta_b, delta_v_b, errors, step_s, every, attitude, reference_n):
    """The paper's recursion per step k: ``C[k+1] = C[k] exp([dtheta x])``,
    ``v_b[k+1] = v_b[k] + dv_b``, ``v_n = C v_b``, ``p[k+1] = p[k] + h (v_n[k] + v_n[k+1]) / 2``."""
    outputs = _outputs(C_nb0.shape[0], delta_theta_b.shape[1] // every + 1, attitude)
    for r in prange(C_nb0.shape[0]):
        _kinematic_run(np.int64(r), C_nb0, velocity0_b, position0_n, delta_theta_b, delta_v_b, errors, step_s, every,
                       outputs, reference_n)
    return outputs


@njit(cache=True, parallel=True)
def local_level(C_nb0, velocity0_n, position0_n, delta_theta_b, delta_v_b, errors, step_s, every, attitude, reference_n):
    """Flat-earth specific-force strapdown per step k: ``v[k+1] = v[k] + C_mid dv_b + g h``
    with ``C_mid = C[k] exp([dtheta / 2 x])``, the trapezoid position, ``C[k+1] = C[k] exp([dtheta x])``."""
    C_out, velocity_out, _, position_out = _outputs(C_nb0.shape[0], delta_theta_b.shape[1] // every + 1, attitude)
    outputs = C_out, velocity_out, velocity_out, position_out
    for r in prange(C_nb0.shape[0]):
        _ned_run(np.int64(r), False, C_nb0, velocity0_n, position0_n, delta_theta_b, delta_v_b, errors, step_s, every,
                 outputs, reference_n)
    return outputs


@njit(cache=True, inline="always")
def _cross_columns(zeta_n, zeta_e, zeta_d, A):
    """``[zeta x] A`` for a 9-tuple matrix A."""
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    return (zeta_e * a20 - zeta_d * a10, zeta_e * a21 - zeta_d * a11, zeta_e * a22 - zeta_d * a12,
            zeta_d * a00 - zeta_n * a20, zeta_d * a01 - zeta_n * a21, zeta_d * a02 - zeta_n * a22,
            zeta_n * a10 - zeta_e * a00, zeta_n * a11 - zeta_e * a01, zeta_n * a12 - zeta_e * a02)


@njit(cache=True, inline="always")
def _frame_rotated(C, SC, SSC):
    """``C - [zeta x] C + [zeta x]^2 C / 2`` from C, SC = [zeta x] C and SSC = [zeta x] SC (9-tuples)."""
    return (C[0] - SC[0] + 0.5 * SSC[0], C[1] - SC[1] + 0.5 * SSC[1], C[2] - SC[2] + 0.5 * SSC[2],
            C[3] - SC[3] + 0.5 * SSC[3], C[4] - SC[4] + 0.5 * SSC[4], C[5] - SC[5] + 0.5 * SSC[5],
            C[6] - SC[6] + 0.5 * SSC[6], C[7] - SC[7] + 0.5 * SSC[7], C[8] - SC[8] + 0.5 * SSC[8])


@njit(cache=True, inline="always")
def wgs84_step(C, v, p, sigma, dv, h):
    """One step of :func:`wgs84` on the corrected increments sigma, dv: the next ``C``
    (9-tuple), ``v`` and ``p`` (3-tuples) from this step's."""
    zn, ze, zd, drift_n, drift_e, drift_d, north_scale, east_scale = earth.strapdown_step_terms(
        p[0], p[2], v[0], v[1], v[2], h)
    u = _apply(C, dv)
    v_next = (v[0] + u[0] - 0.5 * (ze * u[2] - zd * u[1]) + drift_n,
              v[1] + u[1] - 0.5 * (zd * u[0] - zn * u[2]) + drift_e,
              v[2] + u[2] - 0.5 * (zn * u[1] - ze * u[0]) + drift_d)
    p = (p[0] + 0.5 * h * (v[0] + v_next[0]) * north_scale,
         p[1] + 0.5 * h * (v[1] + v_next[1]) * east_scale,
         p[2] - 0.5 * h * (v[2] + v_next[2]))
    SC = _cross_columns(zn, ze, zd, C)
    C_frame = _frame_rotated(C, SC, _cross_columns(zn, ze, zd, SC))
    return _product(C_frame, rotation_matrix(sigma[0], sigma[1], sigma[2])), v_next, p


@njit(cache=True, inline="always")
def coning_sculling(theta, dv, previous_theta, previous_v):
    """:meth:`navtrade.mechanization.Wgs84.corrected_increments` of one step, 3-tuples:
    ``sigma = dtheta + dtheta_prev x dtheta / 12``,
    ``dv' = dv + dtheta x dv / 2 + (dtheta_prev x dv + dv_prev x dtheta) / 12``."""
    sigma = (theta[0] + (previous_theta[1] * theta[2] - previous_theta[2] * theta[1]) / 12.0,
             theta[1] + (previous_theta[2] * theta[0] - previous_theta[0] * theta[2]) / 12.0,
             theta[2] + (previous_theta[0] * theta[1] - previous_theta[1] * theta[0]) / 12.0)
    du = (dv[0] + 0.5 * (theta[1] * dv[2] - theta[2] * dv[1])
          + ((previous_theta[1] * dv[2] - previous_theta[2] * dv[1]) + (previous_v[1] * theta[2] - previous_v[2] * theta[1])) / 12.0,
          dv[1] + 0.5 * (theta[2] * dv[0] - theta[0] * dv[2])
          + ((previous_theta[2] * dv[0] - previous_theta[0] * dv[2]) + (previous_v[2] * theta[0] - previous_v[0] * theta[2])) / 12.0,
          dv[2] + 0.5 * (theta[0] * dv[1] - theta[1] * dv[0])
          + ((previous_theta[0] * dv[1] - previous_theta[1] * dv[0]) + (previous_v[0] * theta[1] - previous_v[1] * theta[0])) / 12.0)
    return sigma, du


@njit(cache=True)
def _ned_run(r, rotating, C_nb0, velocity0_n, position0, delta_theta_b, delta_v_b, errors, step_s, every, outputs,
             reference_n):
    """Run ``r`` of :func:`local_level` (``rotating`` False) or :func:`wgs84` (True): the
    mechanizations with a NED velocity, their loop one (a function of its own: numba's
    parallel analysis cannot follow the tuple state through a ``prange`` body)."""
    C_out, velocity_out, _, position_out = outputs
    b = r if delta_theta_b.shape[0] > 1 else 0
    gm_state, e_theta, e_v = np.zeros((2, 3)), np.empty(3), np.empty(3)
    block = np.empty(block_shape(errors))
    C, v, p = _pack(C_nb0[r]), _vector(velocity0_n[r]), _vector(position0[r])
    previous_theta, previous_v = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)  # the increment before the first: zero
    _store(C, v, v, p, r, 0, C_out, velocity_out, velocity_out, position_out, reference_n)
    j, left = 0, every
    for k in range(delta_theta_b.shape[1]):
        theta, dv = _increments(errors, r, k, delta_theta_b, delta_v_b, b, gm_state, block, e_theta, e_v)
        if rotating:
            sigma, du = coning_sculling(theta, dv, previous_theta, previous_v)
            previous_theta, previous_v = theta, dv
            C, v, p = wgs84_step(C, v, p, sigma, du, step_s)
        else:
            C, v, p = local_level_step(C, v, p, theta, dv, step_s)
        left -= 1
        if left == 0:
            j, left = j + 1, every
            _store(C, v, v, p, r, j, C_out, velocity_out, velocity_out, position_out, reference_n)


@njit(cache=True, parallel=True)
def wgs84(C_nb0, velocity0_n, position0, delta_theta_b, delta_v_b, errors, step_s, every, attitude, reference_n):
    """WGS-84 strapdown per step k on the coning/sculling-corrected increments ``sigma``,
    ``dv'`` of the measured ones (:func:`coning_sculling`), with the Earth terms of state k
    (:func:`navtrade.earth.strapdown_step_terms`)::

        u = C[k] dv',  v[k+1] = v[k] + u - zeta x u / 2 + drift
        lat, lon, h_e: trapezoid on v scaled by 1/(M + h_e), 1/((N + h_e) cos lat), -1
        C[k+1] = (I - [zeta x] + [zeta x]^2 / 2) C[k] exp([sigma x])

    (:class:`navtrade.mechanization.Wgs84`; positions are latitude, longitude, height)."""
    C_out, velocity_out, _, position_out = _outputs(C_nb0.shape[0], delta_theta_b.shape[1] // every + 1, attitude)
    outputs = C_out, velocity_out, velocity_out, position_out  # one velocity: NED
    for r in prange(C_nb0.shape[0]):
        _ned_run(np.int64(r), True, C_nb0, velocity0_n, position0, delta_theta_b, delta_v_b, errors, step_s, every,
                 outputs, reference_n)
    return outputs


def _serial(loop):
    """``loop`` compiled without threads, under its own name: numba's disk cache is keyed by
    the function's name, and the threaded and serial builds must not overwrite each other."""
    function = types.FunctionType(loop.py_func.__code__, loop.py_func.__globals__, loop.py_func.__name__ + "_serial")
    function.__qualname__ = function.__name__
    return njit(cache=True)(function)


# The same loops without threads, for short calls (the ESKF's segments between updates:
# tens of steps): waking the thread pool costs more than such a call's work.
SERIAL = {loop.py_func.__name__: _serial(loop) for loop in (kinematic, local_level, wgs84)}
