"""Per-axis linear filters with data-independent gains, shared by all runs and axes.

The paper's filters estimate an error (INS or VO-filter position error) from
position observations ``z = error - fix_error`` at uniformly spaced epochs. Their
gains depend only on the model, the epoch spacing and R, never on the data, so
they are computed once and applied to every run and axis at once; between epochs
the estimate is propagated by the model's transition (open loop: the navigation
output is ``position - estimated error``). Both recursions, over epochs, are compiled
loops (:mod:`navtrade.fusion._linear_kernel`): the filter writes ``errors - estimate``
at every output sample in one pass over the errors, parallel over runs.
"""

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from navtrade._cache import cached


@dataclass(frozen=True)
class AxisFilter:
    """A position-observed filter on one axis: a chain of ``order`` integrators driven by
    white noise on the last state (``dx/dt = F x + w``, F the shift matrix, ``E[w w'] =
    q e_n e_n' delta(t)``).

    Attributes
    ----------
    order : 1 (position random walk, q in m^2/s) or 2 (position-velocity with white
        acceleration, q in m^2/s^3).
    q : process noise density.
    r_m2 : observation variance, m^2.
    p0 : prior variances per state (m^2, (m/s)^2).
    """

    order: int
    q: float
    r_m2: float
    p0: tuple[float, ...]

    def continuous(self) -> tuple[np.ndarray, np.ndarray]:
        """F (the shift matrix) and Qc, (n, n) each."""
        F = np.diag(np.ones(self.order - 1), 1)
        Qc = np.zeros((self.order, self.order))
        Qc[-1, -1] = self.q
        return F, Qc

    def discrete(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Transition Phi and process noise covariance Qd over ``dt_s``, (n, n) each.

        F is nilpotent, so ``Phi = sum_k F^k t^k / k!`` and ``Qd = q int_0^t Phi(s) e_n
        e_n' Phi(s)' ds`` are finite sums: ``Phi[i, j] = t^(j-i) / (j-i)!`` (j >= i) and
        ``Qd[i, j] = q t^(2n-1-i-j) / ((n-1-i)! (n-1-j)! (2n-1-i-j))`` (Van Loan's
        exponential in closed form).
        """
        n = self.order
        Phi = np.zeros((n, n))
        Qd = np.empty((n, n))
        for i in range(n):
            for j in range(n):
                if j >= i:
                    Phi[i, j] = dt_s ** (j - i) / math.factorial(j - i)
                power = 2 * n - 1 - i - j
                Qd[i, j] = self.q * dt_s**power / (math.factorial(n - 1 - i) * math.factorial(n - 1 - j) * power)
        return Phi, Qd


@dataclass(frozen=True)
class GainSequence:
    """Everything the estimator applies, for epochs every ``stride`` samples.

    Attributes
    ----------
    Phi : (n, n) epoch-to-epoch transition.
    gains : (epochs, n) gain per epoch.
    innovation_var : (epochs,) innovation variance per epoch, m^2.
    P_prior, P_post : (epochs, n, n) filter covariances.
    extrapolation : (stride, n) first row of Phi(i * step) for i = 0..stride-1:
        the position estimate ``i`` samples after an epoch is ``extrapolation[i] @ x``.
    """

    Phi: np.ndarray
    gains: np.ndarray
    innovation_var: np.ndarray
    P_prior: np.ndarray
    P_post: np.ndarray
    extrapolation: np.ndarray


@cached(max_bytes=256 * 2**20)
def gain_sequence(spec: AxisFilter, step_s: float, stride: int, epochs: int) -> GainSequence:
    """Gains of ``spec`` for ``epochs`` observations ``stride * step_s`` apart (first at one stride)."""
    from navtrade.fusion import _linear_kernel  # numba loads on the first filter, not at import

    Phi, Qd = spec.discrete(stride * step_s)
    gains, svar, P_prior, P_post = _linear_kernel.gains(Phi, Qd, float(spec.r_m2), np.diag(spec.p0).astype(float),
                                                        int(epochs))
    # the first row of Phi(i * step_s) (see AxisFilter.discrete)
    offsets_s = np.arange(stride) * step_s
    extrapolation = np.stack([offsets_s**k / math.factorial(k) for k in range(spec.order)], axis=1)
    return GainSequence(Phi, gains, svar, P_prior, P_post, extrapolation)


def filtered(
    seq: GainSequence,
    errors: np.ndarray,
    fix_errors: np.ndarray,
    gate_sigma: float | None = None,
    first_sample: np.ndarray | None = None,
    observe: Callable[[int, np.ndarray], np.ndarray] | None = None,
    out: np.ndarray | None = None,
) -> np.ndarray:
    """``errors - estimate``: the errors less the filter's estimate of them at every output
    sample, from observations ``z = error - fix_error`` at epochs ``stride, 2 stride, ...``
    (stride = ``len(seq.extrapolation)``).

    Parameters
    ----------
    errors : ndarray, shape (runs, samples, total axes), m: the errors; the first ``axes``
        (those of ``fix_errors``) are filtered, the others copied (unaided).
    fix_errors : ndarray, shape (runs, epochs, axes), m: the fix error at each epoch; a
        non-finite one (no fix) is not used.
    gate_sigma : reject an observation whose innovation exceeds this many sigma.
    first_sample : ndarray, shape (runs,), optional: each run's first epoch sample
        (epoch j at ``first_sample + j * stride``); the gains stay shared, as if every
        filter had started one stride before its first epoch.
    observe : optional, for fixes that depend on the estimate so far (SM in the loop):
        ``observe(j, predicted)`` gets the predicted output error at epoch j (the error
        less the predicted estimate, (runs, axes)) and returns the fix errors (runs, axes),
        NaN where no fix is used; they are written into ``fix_errors[:, j]`` (whose values
        before are not read).
    out : ndarray, shape (runs, samples, total axes), optional: where to write the result
        (a view, e.g. the horizontal axes of a (runs, samples, 3) array, may be).

    Returns
    -------
    ndarray, shape (runs, samples, total axes), m: ``errors`` where there is no estimate yet
    (before each run's first epoch) and on the unfiltered axes, ``errors`` minus the
    position component of the estimate on the filtered axes from then on.
    """
    from navtrade.fusion import _linear_kernel  # numba loads on the first filter, not at import

    runs, samples, _ = errors.shape
    _, epochs, axes = fix_errors.shape
    x, args = _kernel_args(seq, errors, fix_errors, gate_sigma, first_sample)
    out = np.empty_like(errors) if out is None else out
    if observe is None:
        _linear_kernel.filter_epochs(x, errors, fix_errors, *args, out, 0, epochs)
        return out
    start, stride = args[0], len(seq.extrapolation)
    for j in range(epochs):  # the fix of epoch j needs the prediction from epochs before it
        at_epoch = errors[np.arange(runs), np.minimum(start + j * stride, samples - 1), :axes]
        fix_errors[:, j] = observe(j, at_epoch - x[..., 0])
        _linear_kernel.filter_epochs(x, errors, fix_errors, *args, out, j, j + 1)
    return out


def filtered_statistics(
    seq: GainSequence,
    errors: np.ndarray,
    fix_errors: np.ndarray,
    gate_sigma: float | None = None,
    first_sample: np.ndarray | None = None,
) -> np.ndarray:
    """The per-run statistics of :func:`filtered`'s errors, for fixes of the two horizontal
    axes: the columns of :class:`navtrade.analysis.metrics.RunStats`, (runs, 6), without
    forming the errors (one compiled pass a run: its filter, then its statistics).
    Parameters as :func:`filtered`."""
    from navtrade.fusion import _linear_kernel  # numba loads on the first filter, not at import

    if fix_errors.shape[2] != 2:
        raise ValueError(f"fix errors on {fix_errors.shape[2]} axes: the statistics are of the two horizontal ones")
    x, args = _kernel_args(seq, errors, fix_errors, gate_sigma, first_sample)
    return _linear_kernel.filter_statistics(x, errors, fix_errors, *args)


def _kernel_args(
    seq: GainSequence, errors: np.ndarray, fix_errors: np.ndarray, gate_sigma: float | None,
    first_sample: np.ndarray | None,
) -> tuple[np.ndarray, tuple]:
    """The zero prior state (runs, axes, 2) and the padded gain arguments of
    :mod:`navtrade.fusion._linear_kernel`'s filters, checked against the errors."""
    runs, samples, _ = errors.shape
    _, epochs, axes = fix_errors.shape
    n = seq.Phi.shape[0]
    if n > 2:
        raise ValueError(f"filter order = {n}: the compiled filter has 1 or 2 states")
    stride = len(seq.extrapolation)
    start = np.full(runs, stride) if first_sample is None else np.asarray(first_sample, dtype=np.int64)
    if runs and int(start.min()) + epochs * stride < samples:
        raise ValueError(f"{epochs} epochs every {stride} samples end before the {samples} output samples")
    limit_m = np.full(epochs, np.inf) if gate_sigma is None else gate_sigma * np.sqrt(seq.innovation_var)
    # an order-1 filter as two states: a second one that its padded arrays never touch
    Phi, gains, extrapolation = np.eye(2), np.zeros((epochs, 2)), np.zeros((stride, 2))
    Phi[:n, :n], gains[:, :n], extrapolation[:, :n] = seq.Phi, seq.gains, seq.extrapolation
    return np.zeros((runs, axes, 2)), (start, Phi, gains, limit_m, extrapolation)
