"""Compiled per-run statistics of :class:`navtrade.analysis.metrics.RunStats` (numba, cached on disk).

One pass over each run's errors instead of a numpy pass per statistic. The means sum
in numpy's pairwise order (``pairwise_sum`` of its add reduction: blocks of up to 128
values in 8 interleaved partial sums, halved above), so the statistics are bit for bit
those of ``np.mean`` over the time axis. Imported on first use, never by the CLI start-up.

:func:`record_sample` and :func:`summarize` are also compiled into the fused filter pass of
:mod:`navtrade.fusion._linear_kernel`, whose numba disk cache checks that file only: after
editing this one, delete ``navtrade/fusion/__pycache__/_linear_kernel.*.nbi/nbc``.
"""

import numpy as np
from numba import njit, prange

_BLOCK = 128  # numpy's PW_BLOCKSIZE


@njit(cache=True, inline="always")
def _block_sum(a, lo, n):
    """numpy's sum of a block of n <= 128 values: 8 interleaved partial sums. Indexed
    through a view of the block from 0, by unsigned indices: a signed one costs each
    access numba's negative-index wraparound (a compare and a select), which took 3/4 of the time."""
    b = a[lo : lo + n]
    if n < 8:
        total = 0.0
        for i in range(n):
            total += b[i]
        return total
    r0, r1, r2, r3, r4, r5, r6, r7 = b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]
    one = np.uint64(1)
    for row in range(1, n // 8):
        i = np.uint64(8 * row)
        r0 += b[i]
        r1 += b[i + one]
        r2 += b[i + 2 * one]
        r3 += b[i + 3 * one]
        r4 += b[i + 4 * one]
        r5 += b[i + 5 * one]
        r6 += b[i + 6 * one]
        r7 += b[i + 7 * one]
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for i in range(n - n % 8, n):
        total += b[i]
    return total


@njit(cache=True)
def _pairwise_sum(a):
    """``a.sum()`` as numpy sums a contiguous float64 array: blocks halved (at a multiple
    of 8) down to 128 values, ``sum(left) + sum(right)``. An explicit stack instead of
    recursion: numba's disk cache does not load recursive functions safely."""
    lo_stack = np.empty(3 * 64, np.int64)
    n_stack = np.empty(3 * 64, np.int64)
    split = np.empty(3 * 64, np.bool_)  # the node's halves are already summed (on sums)
    sums = np.empty(64)
    top, summed = 1, 0
    lo_stack[0], n_stack[0], split[0] = 0, len(a), False
    while top > 0:
        top -= 1
        lo, n = lo_stack[top], n_stack[top]
        if n <= _BLOCK:
            sums[summed] = _block_sum(a, lo, n)
            summed += 1
        elif split[top]:
            summed -= 1
            sums[summed - 1] = sums[summed - 1] + sums[summed]
        else:
            half = n // 2
            half -= half % 8
            lo_stack[top], n_stack[top], split[top] = lo, n, True
            lo_stack[top + 1], n_stack[top + 1], split[top + 1] = lo + half, n - half, False
            lo_stack[top + 2], n_stack[top + 2], split[top + 2] = lo, half, False
            top += 3
    return sums[0]


@njit(cache=True, inline="always")
def _largest(a):
    """The largest of ``a`` (any NaN aside: :func:`summarize` takes NaN from the sum) in 8
    interleaved maxima held in registers: a running maximum with a NaN test in one chain
    kept the whole per-sample pass from vectorizing (a fifth more a run)."""
    n = len(a)
    if n < 8:
        largest = -np.inf
        for i in range(n):
            largest = a[i] if a[i] > largest else largest
        return largest
    r0, r1, r2, r3, r4, r5, r6, r7 = a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7]
    one = np.uint64(1)  # unsigned indices: see _block_sum
    for row in range(1, n // 8):
        i = np.uint64(8 * row)
        r0 = a[i] if a[i] > r0 else r0
        r1 = a[i + one] if a[i + one] > r1 else r1
        r2 = a[i + 2 * one] if a[i + 2 * one] > r2 else r2
        r3 = a[i + 3 * one] if a[i + 3 * one] > r3 else r3
        r4 = a[i + 4 * one] if a[i + 4 * one] > r4 else r4
        r5 = a[i + 5 * one] if a[i + 5 * one] > r5 else r5
        r6 = a[i + 6 * one] if a[i + 6 * one] > r6 else r6
        r7 = a[i + 7 * one] if a[i + 7 * one] > r7 else r7
    largest = max(max(max(r0, r1), max(r2, r3)), max(max(r4, r5), max(r6, r7)))
    for i in range(n - n % 8, n):
        largest = a[i] if a[i] > largest else largest
    return largest


@njit(cache=True, inline="always")
def record_sample(s, x, y, norm, abs_x, abs_y, square):
    """Sample ``s`` of a run's horizontal error (x, y), m, into the per-sample arrays
    (samples,) that :func:`summarize` reduces."""
    q = x * x + y * y
    square[s] = q
    norm[s] = np.sqrt(q)
    abs_x[s], abs_y[s] = abs(x), abs(y)


@njit(cache=True, inline="always")
def summarize(norm, abs_x, abs_y, square, out):
    """Mean |e|, mean |e_x|, mean |e_y|, mean |e|^2, max |e|, final |e| of a run from the
    arrays :func:`record_sample` filled, into ``out`` (6,). The maximum is taken of the
    squares: the square root is monotone and correctly rounded, so it is the same number.
    All arrays the same length (samples > 0)."""
    samples = len(norm)
    out[0] = _pairwise_sum(norm) / samples
    out[1] = _pairwise_sum(abs_x) / samples
    out[2] = _pairwise_sum(abs_y) / samples
    out[3] = _pairwise_sum(square) / samples
    # a sum of squares is NaN exactly where a square is (no -inf to cancel an inf), as np.max
    out[4] = out[3] if np.isnan(out[3]) else np.sqrt(_largest(square))
    out[5] = norm[samples - 1]


@njit(cache=True, inline="always")
def run_statistics(errors, out):
    """:func:`summarize` of one run's horizontal errors ``errors[:, :2]`` (samples, >= 2), m, into ``out`` (6,)."""
    samples = errors.shape[0]
    norm, abs_x, abs_y, square = np.empty(samples), np.empty(samples), np.empty(samples), np.empty(samples)
    for s in range(samples):
        record_sample(s, errors[s, 0], errors[s, 1], norm, abs_x, abs_y, square)
    summarize(norm, abs_x, abs_y, square, out)


@njit(cache=True, parallel=True)
def run_stats(errors_n):
    """(runs, 6) :func:`run_statistics` of each run of ``errors_n`` (runs, samples, >= 2), m."""
    out = np.empty((errors_n.shape[0], 6))
    for r in prange(errors_n.shape[0]):
        run_statistics(errors_n[r], out[r])
    return out


_ENVELOPE_BLOCK = 256  # samples a thread takes at a time: each run's part of the block is read contiguously


@njit(cache=True, parallel=True)
def envelope_add(errors_n, horizontal_sum_m, abs_sum_n, kept, column):
    """Add a chunk of position errors ``errors_n`` (runs, samples, 3), m, NED, to the
    per-time sums over runs: ``horizontal_sum_m`` (samples,) of the horizontal error
    ``sqrt(e_x^2 + e_y^2)`` (as :func:`run_stats`; ``hypot`` cost 27 ns a value here, 3/4 of
    the pass, for a rescaling against overflow that errors under 1e150 m do not need) and
    ``abs_sum_n`` (samples, 3) of ``|e|``; write the horizontal errors of the first runs that
    fit into ``kept[:, column:]`` (samples, kept runs, float32).
    Returns how many runs were written.

    Bit for bit the numpy of ``montecarlo._Envelope``: ``x.sum(axis=0)`` over the chunk's
    runs adds them in order, and that chunk sum is added to the running total. The samples
    go in blocks, run by run inside a block: reading one sample of every run in turn (25
    strided streams) cost 3x the arithmetic.
    """
    runs, samples = errors_n.shape[0], errors_n.shape[1]
    taken = min(runs, kept.shape[1] - column)
    for block in prange((samples + _ENVELOPE_BLOCK - 1) // _ENVELOPE_BLOCK):
        lo = block * _ENVELOPE_BLOCK
        hi = min(lo + _ENVELOPE_BLOCK, samples)
        h_sum, a_sum = np.zeros(hi - lo), np.zeros((hi - lo, 3))
        one = np.uint64(1)  # unsigned indices: see _block_sum (a fifth of this pass)
        for r in range(runs):
            run, keep, kept_column = np.uint64(r), r < taken, np.uint64(column + r)
            for offset in range(hi - lo):
                i = np.uint64(offset)
                s = np.uint64(lo) + i
                x, y, z = errors_n[run, s, 0 * one], errors_n[run, s, one], errors_n[run, s, 2 * one]
                horizontal = np.sqrt(x * x + y * y)
                if keep:
                    kept[s, kept_column] = horizontal
                # from zero: 0 + v is v for the values >= 0 (or NaN) summed here, as numpy's first term
                h_sum[i] += horizontal
                a_sum[i, 0 * one] += abs(x)
                a_sum[i, one] += abs(y)
                a_sum[i, 2 * one] += abs(z)
        for s in range(lo, hi):
            horizontal_sum_m[s] += h_sum[s - lo]
            for i in range(3):
                abs_sum_n[s, i] += a_sum[s - lo, i]
    return taken
