"""Compiled recursions of the per-axis linear filters (numba, cached on disk).

The one implementation of :func:`navtrade.fusion.linear.gain_sequence`'s covariance
recursion (:func:`gains`) and of :func:`navtrade.fusion.linear.filtered`'s state
recursion (:func:`filter_epochs`). Compiled on the first call of an installation and
cached next to this file; imported on first use, never by the CLI start-up.

Small matrices (n <= 2 states, one position observation) are written out as loops in
the order numpy's ``@`` sums them, so the results match the numpy formulation in the
equation comments to rounding.
"""

import numpy as np
from numba import njit, prange

_AXES_PER_TASK = 8
"""Axes one thread filters together: 8 float64 fill a cache line of a (runs, samples,
axes) array, so a task reads each line of its samples once (lincov filters hundreds of
axes of one run)."""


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


@njit(cache=True, parallel=True)
def filter_epochs(x, observations, start, Phi, K, limit_m, extrapolation, errors, out, first, last):
    """Epochs ``first..last-1`` of every run and axis, writing ``errors - estimate``.

    Parameters
    ----------
    x : (runs, axes, n) prior state at epoch ``first``, updated in place to the prior at ``last``.
    observations : (runs, epochs, axes) observed error z at each epoch, m; an observation
        that is not finite (no fix) or whose innovation exceeds ``limit_m[j]`` is not used.
    start : (runs,) output sample of each run's epoch 0 (epoch j at ``start + j * stride``).
    Phi, K, extrapolation : :class:`navtrade.fusion.linear.GainSequence` arrays (stride = len(extrapolation)).
    errors, out : (runs, samples, axes), m: ``out = errors - position estimate`` at the samples
        of these epochs (each epoch's stride of samples inside the flight), and before epoch 0
        (no estimate) when ``first`` is 0.
    """
    runs, axes, n = x.shape
    samples = errors.shape[1]
    stride = extrapolation.shape[0]
    blocks = (axes + _AXES_PER_TASK - 1) // _AXES_PER_TASK
    for task in prange(runs * blocks):
        r = task // blocks
        a0 = (task % blocks) * _AXES_PER_TASK
        a1 = min(a0 + _AXES_PER_TASK, axes)
        prior = np.empty(n)
        if first == 0:
            for s in range(min(start[r], samples)):
                for a in range(a0, a1):
                    out[r, s, a] = errors[r, s, a]
        for j in range(first, last):
            s0 = start[r] + j * stride
            if s0 >= samples:  # past the flight: nothing left to write
                break
            # x = x + K (z - H x)
            for a in range(a0, a1):
                innovation = observations[r, j, a] - x[r, a, 0]
                if np.isfinite(innovation) and abs(innovation) <= limit_m[j]:
                    for k in range(n):
                        x[r, a, k] = x[r, a, k] + innovation * K[j, k]
            # position i samples after the epoch: sum_k extrapolation[i, k] x_k
            for i in range(min(stride, samples - s0)):
                for a in range(a0, a1):
                    estimate = x[r, a, 0] * extrapolation[i, 0]
                    for k in range(1, n):
                        estimate += x[r, a, k] * extrapolation[i, k]
                    out[r, s0 + i, a] = errors[r, s0 + i, a] - estimate
            # x = Phi x
            for a in range(a0, a1):
                for k in range(n):
                    prior[k] = x[r, a, k]
                for i in range(n):
                    acc = prior[0] * Phi[i, 0]
                    for k in range(1, n):
                        acc += prior[k] * Phi[i, k]
                    x[r, a, i] = acc
