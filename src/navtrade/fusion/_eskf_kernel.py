"""The ESKF's run loop, compiled (numba, cached on disk): the one implementation of
"propagate, update, inject" of :mod:`navtrade.fusion.eskf`.

Per run (``prange`` over runs), over the update events ``begin..end-1``: the strapdown
of the run's mechanization on the measured increments (ideal plus the IMU error of
:func:`navtrade.sensors._imu_kernel.step_errors`, drawn in the loop; ``wgs84``:
coning/sculling-corrected from the previous increment, carried in the state) minus the
bias compensation; the position errors (and bias estimates) at the output samples
inside the segment; at the event the VO + baro update, then the SM update (gated),
each ``dx = K y`` with the precomputed gain and injected; the output sample there.
Memory is the runs' states and their outputs, O(runs x output samples).

``pause`` stops the last event after its VO update (the predicted position is written
out for an SM fix computed in Python, ``eskf.SmFixes``); ``resume`` starts the first
event there. The arithmetic and its order are those of the numpy loop this replaced
and of :mod:`navtrade._strapdown` (its step functions, inlined); numba's disk cache
checks this file only: after editing ``_strapdown.py``, ``earth.py`` or
``sensors/_imu_kernel.py``, delete ``fusion/__pycache__/_eskf_kernel.*``.

Arguments (C-contiguous float64 unless said):

``state``
    ``C_nb`` (runs, 3, 3), ``velocity`` (runs, 3), ``position`` (runs, 3) (``wgs84``:
    latitude, longitude rad, height m), ``bias`` (runs, 2, 3) gyro rad/s and accelerometer
    m/s^2 compensation, ``gm`` (runs, 2, 3) Gauss-Markov estimates, ``vo`` (runs, 2, 2) VO
    error m and drift m/s (NED x/y), ``imu_gm`` (runs, 2, 3) the IMU model's Gauss-Markov
    state, ``imu_block`` (runs, sources, BLOCK_STEPS, 3) its current block of draws,
    ``previous`` (runs, 2, 3) the last raw increments, ``predicted_n`` (runs, 3) m;
``flight``
    mechanization code, raw increments ``delta_theta_b``, ``delta_v_b`` (steps, 3) shared by
    the runs, ``step_s``, output ``ratio``, ``truth_n`` (steps + 1, 3) m and ``geodetic``
    (steps + 1, 3) or (0, 3), the mid-step and end-of-segment decays ``exp(-t / T)`` (2, L)
    and (2, L + 1) of the Gauss-Markov estimates and whether there are any;
``plan``
    ``ends`` (events,) int IMU samples, ``vo_epoch`` and ``sm_fix`` (events,) int (-1: none),
    ``K_vo`` (epochs, n, 3), ``K_sm`` (fixes, n, 2), ``limit`` (fixes, 2) m gate (inf:
    none), ``z_vo`` (runs, epochs, 3) and ``z_sm`` (runs, fixes, 2) m observations (NaN: no
    fix), ``accepted`` (runs, fixes) bool out, ``n_states``;
``records``
    ``error_n`` (runs, samples, 3) m and ``bias_n`` (runs, samples or 0, 2, 3), written.
"""

import numpy as np
from numba import njit, prange

import navtrade.earth as earth
from navtrade._strapdown import (  # importing it registers earth's functions with numba
    _apply, _matmul, _pack, _rotation, _serial, _unpack, _vector, coning_sculling, kinematic_step, local_level_step,
    wgs84_step)
from navtrade.sensors._imu_kernel import step_errors

KINEMATIC, LOCAL_LEVEL, WGS84 = 0, 1, 2
CODES = {"kinematic": KINEMATIC, "local-level": LOCAL_LEVEL, "wgs84": WGS84}
"""The kernel's code of each ``ins.mechanization``."""


@njit(cache=True, inline="always")
def _position_n(mechanization, p, truth_n, geodetic, sample, out):
    """``Mechanization.position_n`` of one position (array) at IMU sample ``sample`` into ``out``."""
    _set(_geodetic_position_n(_vector(p), truth_n, geodetic, sample) if mechanization == WGS84 else _vector(p), out)


@njit(cache=True, inline="always")
def _set(x, out):
    """A 3-tuple into the array ``out``."""
    for i in range(3):
        out[i] = x[i]


@njit(cache=True, inline="always")
def _record(mechanization, p, bias, truth_n, geodetic, sample, r, j, error_n, bias_n):
    """Output sample ``j`` of run ``r`` at IMU sample ``sample``: the position error about
    the truth of the position ``p`` (3-tuple), and the bias estimates where ``bias_n`` has
    samples. Outside the segments' loop; :func:`_propagate` writes its samples in the same
    steps, inline (see there)."""
    position = _geodetic_position_n(p, truth_n, geodetic, sample) if mechanization == WGS84 else p
    _store_error(position, truth_n, sample, r, j, error_n)
    if bias_n.shape[1] > 0:
        _store_bias(bias, r, j, bias_n)


@njit(cache=True, inline="always")
def _geodetic_position_n(p, truth_n, geodetic, sample):
    """The NED position (3-tuple) of the geodetic position ``p`` (3-tuple: rad, rad, m) as
    ``Wgs84.position_n``: the truth's plus the offset from the truth at IMU sample ``sample``."""
    north, east, down = earth.geodetic_offset_n(p[0], p[1], p[2], geodetic[sample, 0], geodetic[sample, 1],
                                                geodetic[sample, 2])
    return truth_n[sample, 0] + north, truth_n[sample, 1] + east, truth_n[sample, 2] + down


@njit(cache=True, inline="always")
def _store_error(position, truth_n, sample, r, j, error_n):
    """``position`` (3-tuple, NED, m) minus the truth at IMU sample ``sample`` into
    ``error_n[r, j]`` (straight-line: see :func:`_propagate`)."""
    error_n[r, j, 0] = position[0] - truth_n[sample, 0]
    error_n[r, j, 1] = position[1] - truth_n[sample, 1]
    error_n[r, j, 2] = position[2] - truth_n[sample, 2]


@njit(cache=True, inline="always")
def _store_bias(bias, r, j, bias_n):
    """The bias estimates ``bias`` (2, 3) into ``bias_n[r, j]`` (straight-line)."""
    bias_n[r, j, 0, 0], bias_n[r, j, 0, 1], bias_n[r, j, 0, 2] = bias[0, 0], bias[0, 1], bias[0, 2]
    bias_n[r, j, 1, 0], bias_n[r, j, 1, 1], bias_n[r, j, 1, 2] = bias[1, 0], bias[1, 1], bias[1, 2]


@njit(cache=True, inline="always")
def _inject(mechanization, dx, has_gm, C, v, p, bias, gm, vo, rotation):
    """Remove the estimated errors dx (n,): ``C <- exp([phi x]) C``, the rest subtracted
    (``wgs84``: the NED position error through the radii at the estimate)."""
    _rotation(dx[6], dx[7], dx[8], rotation)
    _matmul(rotation, C, C)
    for i in range(3):
        v[i] -= dx[3 + i]
    if mechanization == WGS84:
        p[0], p[1], p[2] = earth.geodetic_corrected(p[0], p[1], p[2], dx[0], dx[1], dx[2])
    else:
        for i in range(3):
            p[i] -= dx[i]
    for i in range(3):
        bias[0, i] -= dx[9 + i]
        bias[1, i] -= dx[12 + i]
    for i in range(2):
        vo[0, i] -= dx[15 + i]
        vo[1, i] -= dx[17 + i]
    if has_gm:
        for i in range(3):
            gm[0, i] -= dx[19 + i]
            gm[1, i] -= dx[22 + i]


@njit(cache=True, inline="always")
def _gain(K, y, n, dx):
    """``dx = K y`` (n,), each row summed in order (as numpy's row sums)."""
    for i in range(n):
        s = K[i, 0] * y[0]
        for j in range(1, len(y)):
            s += K[i, j] * y[j]
        dx[i] = s


@njit(cache=True)
def _propagate(r, start, stop, flight, errors, C, v, p, bias, gm, imu_gm, imu_block, previous, error_n, bias_n, vectors):
    """The strapdown of one run over IMU steps ``start..stop-1`` with the bias compensation
    held (the Gauss-Markov estimates decaying), recording the output samples inside;
    ``vectors`` (6, 3) are scratch (allocated once per run: a thousand segments' allocations
    cost more than their arithmetic). The state is held in tuples over the segment and
    written back to C, v, p at its end (a function of its own, not inlined: numba's parallel
    analysis cannot follow the tuples through the ``prange`` body of :func:`advance`)."""
    mechanization, delta_theta_b, delta_v_b, h, ratio, truth_n, geodetic, decay_mid, decay_end, has_gm = flight
    e_theta, e_v, theta, dv, sigma = vectors[0], vectors[1], vectors[2], vectors[3], vectors[4]
    du = vectors[5]
    C_t, v_t, p_t = _pack(C), _vector(v), _vector(p)
    v_n_t = _apply(C_t, v_t)  # the kinematic recursion's previous v_n
    for k in range(start, stop):
        step_errors(errors, r, k, delta_theta_b[k], delta_v_b[k], imu_gm, imu_block, e_theta, e_v)
        for i in range(3):
            theta[i] = delta_theta_b[k, i] + e_theta[i]
            dv[i] = delta_v_b[k, i] + e_v[i]
        if mechanization == WGS84:  # from the previous raw increments
            sigma_t, du_t = coning_sculling(_vector(theta), _vector(dv), _vector(previous[0]), _vector(previous[1]))
            _set(sigma_t, sigma)
            _set(du_t, du)
            _set(_vector(theta), previous[0])
            _set(_vector(dv), previous[1])
        else:
            for i in range(3):
                sigma[i], du[i] = theta[i], dv[i]
        for i in range(3):  # the compensation: measured minus estimated bias times h
            gyro, accel = bias[0, i], bias[1, i]
            if has_gm:
                gyro = gyro + gm[0, i] * decay_mid[0, k - start]
                accel = accel + gm[1, i] * decay_mid[1, k - start]
            sigma[i] = sigma[i] - gyro * h
            du[i] = du[i] - accel * h
        if mechanization == KINEMATIC:
            C_t, v_t, v_n_t, p_t = kinematic_step(C_t, v_t, v_n_t, p_t, _vector(sigma), _vector(du), h)
        elif mechanization == LOCAL_LEVEL:
            C_t, v_t, p_t = local_level_step(C_t, v_t, p_t, _vector(sigma), _vector(du), h)
        else:
            C_t, v_t, p_t = wgs84_step(C_t, v_t, p_t, _vector(sigma), _vector(du), h)
        if (k + 1) % ratio == 0 and k + 1 < stop:
            # _record's steps written out: an inlined function with array arguments and branches
            # keeps numba's reference counts of them, two atomic operations an array a sample
            # on arrays every thread shares (straight-line helpers have theirs pruned)
            sample, j = k + 1, (k + 1) // ratio
            position = _geodetic_position_n(p_t, truth_n, geodetic, sample) if mechanization == WGS84 else p_t
            _store_error(position, truth_n, sample, r, j, error_n)
            if bias_n.shape[1] > 0:
                _store_bias(bias, r, j, bias_n)
    _unpack(C_t, C)  # the run's state arrays, corrected in place at the updates
    _set(v_t, v)
    _set(p_t, p)


@njit(cache=True, parallel=True)
def advance(state, flight, errors, plan, records, begin, end, resume, pause):
    """Advance every run over events ``begin..end-1`` (see the module docstring)."""
    C_all, v_all, p_all, bias_all, gm_all, vo_all, imu_gm_all, imu_block_all, previous_all, predicted_all = state
    mechanization, _, _, h, ratio, truth_n, geodetic, _, decay_end, has_gm = flight
    ends, vo_epoch, sm_fix, K_vo, K_sm, limit, z_vo, z_sm, accepted, n_states = plan
    error_n, bias_n = records
    for r in prange(C_all.shape[0]):
        # the run's own copies (as the free INS's loops): stores through views of the batch's
        # arrays keep LLVM from holding the state in registers (2x slower)
        C, v, p, bias, gm, vo = C_all[r].copy(), v_all[r].copy(), p_all[r].copy(), bias_all[r].copy(), gm_all[r].copy(), vo_all[r].copy()
        imu_gm, previous, imu_block = imu_gm_all[r].copy(), previous_all[r].copy(), imu_block_all[r]
        rotation, vectors = np.empty((3, 3)), np.empty((6, 3))
        work, dx, y3, y2 = np.empty(3), np.empty(n_states), np.empty(3), np.empty(2)
        if begin == 0 and not resume:
            _record(mechanization, _vector(p), bias, truth_n, geodetic, 0, r, 0, error_n, bias_n)
        for e in range(begin, end):
            stop = ends[e]
            if not (resume and e == begin):
                start = ends[e - 1] if e > 0 else 0
                _propagate(r, start, stop, flight, errors, C, v, p, bias, gm, imu_gm, imu_block, previous,
                           error_n, bias_n, vectors)
                for i in range(2):  # the VO error follows its drift estimate
                    vo[0, i] = vo[0, i] + vo[1, i] * ((stop - start) * h)
                if has_gm:
                    for t in range(2):
                        for i in range(3):
                            gm[t, i] = gm[t, i] * decay_end[t, stop - start]
                epoch = vo_epoch[e]
                if epoch >= 0:  # VO + baro: y = predicted - measured
                    _position_n(mechanization, p, truth_n, geodetic, stop, work)
                    y3[0] = work[0] + vo[0, 0] - z_vo[r, epoch, 0]
                    y3[1] = work[1] + vo[0, 1] - z_vo[r, epoch, 1]
                    y3[2] = work[2] - z_vo[r, epoch, 2]
                    _gain(K_vo[epoch], y3, n_states, dx)
                    _inject(mechanization, dx, has_gm, C, v, p, bias, gm, vo, rotation)
                if pause and e == end - 1:  # the SM fix comes from Python
                    _position_n(mechanization, p, truth_n, geodetic, stop, predicted_all[r])
                    break
            fix = sm_fix[e]
            if fix >= 0:  # SM, gated; a missing fix (NaN) is rejected
                _position_n(mechanization, p, truth_n, geodetic, stop, work)
                y2[0], y2[1] = work[0] - z_sm[r, fix, 0], work[1] - z_sm[r, fix, 1]
                ok = np.isfinite(y2[0]) and np.isfinite(y2[1]) and abs(y2[0]) <= limit[fix, 0] and abs(y2[1]) <= limit[fix, 1]
                accepted[r, fix] = ok
                if ok:
                    _gain(K_sm[fix], y2, n_states, dx)
                    _inject(mechanization, dx, has_gm, C, v, p, bias, gm, vo, rotation)
            if stop % ratio == 0:
                _record(mechanization, _vector(p), bias, truth_n, geodetic, stop, r, stop // ratio, error_n, bias_n)
        C_all[r, :, :] = C
        v_all[r, :] = v
        p_all[r, :] = p
        bias_all[r, :, :] = bias
        gm_all[r, :, :] = gm
        vo_all[r, :, :] = vo
        imu_gm_all[r, :, :] = imu_gm
        previous_all[r, :, :] = previous


@njit(cache=True)
def inject(state, mechanization, has_gm, dx):
    """Remove estimated errors dx (runs, n) from every run's state (an update made outside)."""
    C_all, v_all, p_all, bias_all, gm_all, vo_all = state[:6]
    rotation = np.empty((3, 3))
    for r in range(C_all.shape[0]):
        _inject(mechanization, dx[r], has_gm, C_all[r], v_all[r], p_all[r], bias_all[r], gm_all[r], vo_all[r], rotation)


SERIAL_ADVANCE = _serial(advance)
""":func:`advance` without threads, for one run (waking the thread pool costs more than its work)."""
