"""Compiled recursions of the per-axis linear filters (numba, cached on disk).

The one implementation of :func:`navtrade.fusion.linear.gain_sequence`'s covariance
recursion (:func:`gains`) and of :func:`navtrade.fusion.linear.filtered`'s state
recursion (:func:`filter_epochs`). Compiled on the first call of an installation and
cached next to this file; imported on first use, never by the CLI start-up.

Small matrices (n <= 2 states, one position observation) are written out as loops in
the order numpy's ``@`` sums them, so the results match the numpy formulation in the
equation comments to rounding. The runs of a filter pass run in parallel (``prange``).
"""

import numpy as np
from numba import njit, prange

from navtrade.analysis._metrics_kernel import record_sample, summarize


@njit(cache=True, inline="always")
def _sandwich(A, P, B, out, tmp):
    """``out = A P B'`` for (n, n) matrices."""
    n = P.shape[0]
    for i in range(n):
        for m in range(n):
            acc = A[i, 0] * P[0, m]
            for k in range(1, n):
                acc += A[i, k] * P[k, m]
            tmp[i, m] = acc
    for i in range(n):
        for m in range(n):
            acc = tmp[i, 0] * B[m, 0]
            for k in range(1, n):
                acc += tmp[i, k] * B[m, k]
            out[i, m] = acc


@njit(cache=True)
def gains(Phi, Qd, r_m2, P0, epochs):
    """Gains (epochs, n), innovation variances (epochs,), prior and posterior covariances
    (epochs, n, n) of a filter observing state 0 with variance ``r_m2`` every epoch."""
    n = Phi.shape[0]
    K = np.empty((epochs, n))
    S = np.empty(epochs)
    P_prior = np.empty((epochs, n, n))
    P_post = np.empty((epochs, n, n))
    P = P0.copy()
    A = np.empty((n, n))
    M = np.empty((n, n))
    tmp = np.empty((n, n))
    for j in range(epochs):
        # P = Phi P Phi' + Qd, symmetrized
        _sandwich(Phi, P, Phi, M, tmp)
        for i in range(n):
            for m in range(n):
                M[i, m] += Qd[i, m]
        for i in range(n):
            for m in range(n):
                P[i, m] = 0.5 * (M[i, m] + M[m, i])
        P_prior[j] = P
        # S = H P H' + R ;  K = P H' / S  (H = e_0')
        S[j] = P[0, 0] + r_m2
        for i in range(n):
            K[j, i] = P[0, i] / S[j]
        # P = (I - K H) P (I - K H)' + K R K', symmetrized
        for i in range(n):
            for m in range(n):
                A[i, m] = (1.0 if i == m else 0.0) - (K[j, i] if m == 0 else 0.0)
        _sandwich(A, P, A, M, tmp)
        for i in range(n):
            for m in range(n):
                M[i, m] += K[j, i] * r_m2 * K[j, m]
        for i in range(n):
            for m in range(n):
                P[i, m] = 0.5 * (M[i, m] + M[m, i])
        P_post[j] = P
    return K, S, P_prior, P_post


@njit(cache=True, inline="always")
def _filter_run(r, x, errors, fix_m, start, Phi, K, limit_m, extrapolation, out_r, first, last):
    """Epochs ``first..last-1`` of run ``r`` of :func:`filter_epochs`, written to ``out_r``
    (samples, written axes): the filtered axes, then the others up to ``out_r``'s count."""
    axes = x.shape[1]
    samples, total = errors.shape[1], out_r.shape[1]
    stride = extrapolation.shape[0]
    state = np.empty((axes, 2))  # the run's posterior while its span is written
    if first == 0:
        for s in range(min(start[r], samples)):
            for a in range(total):
                out_r[s, a] = errors[r, s, a]
    for j in range(first, last):
        s0 = start[r] + j * stride
        if s0 >= samples:  # past the flight: nothing left to write
            break
        # x = x + K (z - H x),  z = e - e_fix
        for a in range(axes):
            x0, x1 = x[r, a, 0], x[r, a, 1]
            innovation = (errors[r, s0, a] - fix_m[r, j, a]) - x0
            if np.isfinite(innovation) and abs(innovation) <= limit_m[j]:
                x0 = x0 + innovation * K[j, 0]
                x1 = x1 + innovation * K[j, 1]
            state[a, 0], state[a, 1] = x0, x1
            # x = Phi x
            x[r, a, 0] = x0 * Phi[0, 0] + x1 * Phi[0, 1]
            x[r, a, 1] = x0 * Phi[1, 0] + x1 * Phi[1, 1]
        # position i samples after the epoch: extrapolation[i] . x; an axis at a time,
        # its state in registers (a loop over the axes inside one over the samples
        # reloaded it at each store), by unsigned indices (numba's negative-index
        # wraparound of signed ones cost a quarter of the pass)
        span = min(stride, samples - s0)
        one, run, first_sample = np.uint64(1), np.uint64(r), np.uint64(s0)
        for a in range(axes):
            x0, x1 = state[a, 0], state[a, 1]
            axis = np.uint64(a)
            for offset in range(span):
                i = np.uint64(offset)
                s = first_sample + i
                out_r[s, axis] = errors[run, s, axis] - (x0 * extrapolation[i, 0 * one] + x1 * extrapolation[i, one])
        for a in range(axes, total):
            axis = np.uint64(a)
            for offset in range(span):
                s = first_sample + np.uint64(offset)
                out_r[s, axis] = errors[run, s, axis]


@njit(cache=True, parallel=True)
def filter_epochs(x, errors, fix_m, start, Phi, K, limit_m, extrapolation, out, first, last):
    """Epochs ``first..last-1`` of every run, writing ``errors - estimate``.

    Parameters
    ----------
    x : (runs, axes, 2) prior state at epoch ``first`` of the filtered axes (an order-1 filter
        padded with a zero second state that its gains, transition and extrapolation never
        touch), updated in place to the prior at ``last``.
    errors, out : (runs, samples, total axes >= axes), m: ``out = errors - position estimate``
        on the filtered axes (the first ``axes``), ``out = errors`` on the others, at the
        samples of these epochs (each epoch's stride of samples inside the flight), and before
        epoch 0 (no estimate yet) when ``first`` is 0.
    fix_m : (runs, epochs, axes) fix error at each epoch, m: the observation of epoch j is
        ``z = errors[r, epoch sample] - fix_m[r, j]``; one that is not finite (no fix) or
        whose innovation exceeds ``limit_m[j]`` is not used.
    start : (runs,) output sample of each run's epoch 0 (epoch j at ``start + j * stride``).
    Phi (2, 2), K (epochs, 2), extrapolation (stride, 2) : the gain sequence (padded).
    """
    for r in prange(x.shape[0]):
        _filter_run(r, x, errors, fix_m, start, Phi, K, limit_m, extrapolation, out[r], first, last)


@njit(cache=True, inline="always")
def _statistics_run(r, x, errors, fix_m, start, Phi, K, limit_m, extrapolation, out):
    """:func:`filter_statistics` of run ``r`` into ``out`` (6,). :func:`_filter_run` writes
    the filtered horizontal errors into the rows of ``filtered`` (2, samples) through its
    transpose, and those rows are then the statistics' |e_x|, |e_y| arrays, which one
    contiguous pass turns into the per-sample values in place (a pass that vectorizes)."""
    samples = errors.shape[1]
    filtered = np.empty((2, samples))
    _filter_run(r, x, errors, fix_m, start, Phi, K, limit_m, extrapolation, filtered.T, 0, K.shape[0])
    abs_x, abs_y = filtered[0], filtered[1]
    norm, square = np.empty(samples), np.empty(samples)
    for s in range(samples):
        record_sample(s, abs_x[s], abs_y[s], norm, abs_x, abs_y, square)
    summarize(norm, abs_x, abs_y, square, out)


@njit(cache=True, parallel=True)
def filter_statistics(x, errors, fix_m, start, Phi, K, limit_m, extrapolation):
    """The per-run statistics (runs, 6) of :func:`navtrade.analysis._metrics_kernel.run_stats`
    of the horizontal errors that :func:`filter_epochs` over all epochs writes, for a filter
    of the two horizontal axes, without writing them: each run's filtered errors go to the
    statistics' per-sample arrays of its own (320 kB for 10 001 samples, in the core's cache).
    Same arguments as :func:`filter_epochs`; ``x`` is the prior at epoch 0.
    """
    stats = np.empty((x.shape[0], 6))
    for r in prange(x.shape[0]):
        _statistics_run(r, x, errors, fix_m, start, Phi, K, limit_m, extrapolation, stats[r])
    return stats
