"""MEMS IMU error model: bias, the paper's rand(0..1) uniform white term, white noise,
scale factor, misalignment and a Gauss-Markov in-run bias.

Per IMU sample k of length h, per triad (gyro: ideal increment dtheta; accelerometer:
the increment the mechanization consumes, a_b h or the specific-force dv_b):

    d_meas[k] = (I + E) d[k] + (b + w U[k] + g[k]) h + N sqrt(h) n[k]

with U ~ uniform[0, 1) drawn per sample and axis (the paper's rand), n ~ N(0, 1),
b the turn-on bias, w the uniform white amplitude (``*_uniform_white_*``), N the
white-noise density (ARW / VRW), E = diag(s) + M the scale-factor and misalignment
error matrix (constant per run; M has zero diagonal: axis i senses m_ij of axis j),
and g a first-order Gauss-Markov bias of sigma ``*_bias_instability_*`` and
correlation time T, exact in discrete time and stationary from the start:

    g[0] ~ N(0, sigma^2),  g[k+1] = exp(-h/T) g[k] + sigma sqrt(1 - exp(-2h/T)) n'[k].

``imu.bias_mode = "fixed"``: b = +bias, s = +scale, m_ij = +misalignment on every
axis of every run (the paper's convention); ``"random"``: each N(0, value^2) per run
and element (a datasheet 1-sigma). g is random in both modes.
"""

import math
from dataclasses import dataclass

import numpy as np

from navtrade.config import Imu
from navtrade.sensors import noise
from navtrade.sensors.datasheets import IMU_PRESETS, ImuTerms, resolve_terms
from navtrade.units import DPH, DPSH, MPSPH, UG

__all__ = ["IMU_PRESETS", "ImuTerms", "resolve_terms", "bias_draws", "error_matrices", "gauss_markov", "error_model",
           "increment_errors", "IncrementErrors"]

PPM = 1e-6
MRAD = 1e-3


def bias_draws(imu: Imu, terms: ImuTerms, seed: int, runs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Gyro and accelerometer turn-on biases, rad/s and m/s^2, each shape (runs, 3).

    ``fixed``: the same positive bias on every axis in every run (the paper).
    ``random``: N(0, bias^2) per run and axis, as a datasheet 1-sigma means.
    """
    scale_g = terms.gyro_bias_dph * DPH
    scale_a = terms.accel_bias_ug * UG
    if imu.bias_mode == "fixed":
        unit = np.ones((len(runs), 2, 3))
    else:
        unit = noise.draw(seed, "imu_bias", runs, (2, 3), kind="normal")
    return scale_g * unit[:, 0], scale_a * unit[:, 1]


def error_matrices(imu: Imu, terms: ImuTerms, seed: int, runs: np.ndarray) -> np.ndarray | None:
    """Scale-factor and misalignment error matrices E (gyro, accel), (runs, 2, 3, 3), or
    None when both triads have neither term. Measured = (I + E) ideal."""
    scale = np.array([terms.gyro_scale_factor_ppm, terms.accel_scale_factor_ppm]) * PPM
    misalignment = np.array([terms.gyro_misalignment_mrad, terms.accel_misalignment_mrad]) * MRAD
    if not (scale.any() or misalignment.any()):
        return None
    eye = np.eye(3)
    size = scale[:, None, None] * eye + misalignment[:, None, None] * (1.0 - eye)  # (2, 3, 3)
    if imu.bias_mode == "fixed":
        return np.broadcast_to(size, (len(runs), 2, 3, 3))
    return size * noise.draw(seed, "imu_scale", runs, (2, 3, 3), kind="normal")


@dataclass(frozen=True)
class IncrementErrors:
    """The IMU error model of a batch of runs, ready for the compiled per-sample error
    (:func:`navtrade.sensors._imu_kernel.sample_error`): the per-run constants and the
    noise sources, drawn inside the loops that use them (never a (runs, steps, 3) error
    or draw array). The free INS adds the errors inside its loop
    (:func:`navtrade.ins.navigate`); :meth:`materialize` writes them out.

    Attributes
    ----------
    bias_step : (runs, 2, 3), gyro rad and accelerometer m/s: turn-on bias times h.
    scale : (runs, 2, 3, 3) scale-factor and misalignment matrices E, or (0, 2, 3, 3) without.
    seed, run_indices : the Monte Carlo seed and the runs' indices (they key every draw).
    streams : the noise stream of each source, in slot order (:data:`navtrade.sensors.noise.STREAMS`).
    slots : (2, 3) int, the source of the (uniform, white, Gauss-Markov) term of each triad, -1 if none.
    coef : (2, 6) ``w h``, ``N sqrt(h)``, ``exp(-h/T)``, ``sigma sqrt(1 - exp(-2h/T))``, ``sigma``, ``h``.
    """

    bias_step: np.ndarray
    scale: np.ndarray
    seed: int
    run_indices: np.ndarray
    streams: tuple[str, ...]
    slots: np.ndarray
    coef: np.ndarray

    @property
    def runs(self) -> int:
        return self.bias_step.shape[0]

    def kernel_args(self) -> tuple[np.ndarray, ...]:
        """The kernel's tuple (:mod:`navtrade.sensors._imu_kernel`) with fresh generators
        (each call's draws start at the beginning of the runs' streams; the tuple holds them)."""
        return self.bias_step, self.scale, noise.bit_generators(self.seed, self.streams, self.run_indices), self.slots, self.coef

    def materialize(self, ideal_delta_theta_b: np.ndarray, ideal_delta_v_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Gyro (rad) and accelerometer (m/s) increment errors (runs, steps, 3) along ideal
        increments (steps, 3) or (runs, steps, 3) (the scale-factor term acts on them)."""
        from navtrade.sensors import _imu_kernel  # numba loads on first use, not at import

        def lead(x):
            x = np.asarray(x, dtype=float)
            return np.ascontiguousarray(x if x.ndim == 3 else x[None])

        return _imu_kernel.materialize(self.kernel_args(), lead(ideal_delta_theta_b), lead(ideal_delta_v_b))


# the noise streams of a triad's (uniform, white, Gauss-Markov) terms; uniform draws are
# Generator.random's, the others standard_normal's (navtrade.sensors._imu_kernel)
_SOURCES = (("gyro_uniform", "gyro_white", "gyro_bias_gm"), ("accel_uniform", "accel_white", "accel_bias_gm"))


def _error_model(bias_step, scale, amplitudes, h: float, seed: int, runs, streams=_SOURCES) -> IncrementErrors:
    """Draw the sources whose amplitude is non-zero. ``amplitudes[t]`` = (uniform ``w``,
    white ``N``, Gauss-Markov ``(sigma, T)`` or None) of triad t, SI."""
    slots = np.full((2, 3), -1, dtype=np.int64)
    coef = np.zeros((2, 6))
    used = []
    for t, (uniform, white, gm) in enumerate(amplitudes):
        if uniform:
            slots[t, 0], coef[t, 0] = len(used), uniform * h
            used.append(streams[t][0])
        if white:
            slots[t, 1], coef[t, 1] = len(used), white * np.sqrt(h)
            used.append(streams[t][1])
        if gm is not None:
            sigma, correlation_s = gm
            # exact discretization; sqrt(1 - a^2) as -expm1, accurate for h << T
            slots[t, 2] = len(used)
            coef[t, 2:] = np.exp(-h / correlation_s), sigma * np.sqrt(-np.expm1(-2.0 * h / correlation_s)), sigma, h
            used.append(streams[t][2])
    return IncrementErrors(np.ascontiguousarray(bias_step, dtype=float), scale, seed, np.asarray(runs), tuple(used),
                           slots, coef)


def gauss_markov(sigma: float, correlation_s: float, h: float, samples: int, seed: int, stream: str, runs) -> np.ndarray:
    """Stationary first-order Gauss-Markov sequences, (runs, samples, 3), unit of ``sigma``.

    ``g[k+1] = a g[k] + sigma sqrt(1 - a^2) n[k]`` with ``a = exp(-h / T)``, ``g[0] ~ N(0, sigma^2)``:
    the exact discretization of ``dg/dt = -g / T + w``, so ``E[g[k] g[k+j]] = sigma^2 a^j``
    for every k. The in-run bias term of :func:`increment_errors` (times h there).
    """
    model = _error_model(np.zeros((len(runs), 2, 3)), np.zeros((0, 2, 3, 3)), ((0.0, 0.0, (sigma, correlation_s)), (0.0, 0.0, None)),
                         h, seed, runs, streams=((None, None, stream),) * 2)
    model.coef[0, 5] = 1.0  # g itself, not g h
    return model.materialize(np.zeros((samples, 3)), np.zeros((samples, 3)))[0]


def error_model(imu: Imu, h: float, seed: int, runs: np.ndarray) -> IncrementErrors:
    """The IMU error model of runs ``runs`` at IMU samples of length ``h`` s
    (see the module docstring; :func:`increment_errors` writes its errors out)."""
    terms = resolve_terms(imu)
    bias_g, bias_a = bias_draws(imu, terms, seed, runs)
    E = error_matrices(imu, terms, seed, runs)
    scale = np.zeros((0, 2, 3, 3)) if E is None else np.ascontiguousarray(E, dtype=float)
    gm_g = (terms.gyro_bias_instability_dph * DPH, terms.gyro_bias_correlation_s) if terms.gyro_bias_instability_dph else None
    gm_a = (terms.accel_bias_instability_ug * UG, terms.accel_bias_correlation_s) if terms.accel_bias_instability_ug else None
    amplitudes = (
        (terms.gyro_uniform_white_dph * DPH, terms.gyro_arw_dpsh * DPSH, gm_g),
        (terms.accel_uniform_white_ug * UG, terms.accel_vrw_mpsph * MPSPH, gm_a),
    )
    return _error_model(np.stack([bias_g * h, bias_a * h], axis=1), scale, amplitudes, h, seed, runs)


def increment_errors(
    imu: Imu, ideal_delta_theta_b: np.ndarray, ideal_delta_v_b: np.ndarray, h: float, seed: int, runs: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Gyro and accelerometer increment errors of the IMU along a flight.

    Parameters
    ----------
    imu : the IMU sub-config.
    ideal_delta_theta_b : ndarray, shape (steps, 3) or (runs, steps, 3), rad, body,
        ideal gyro increments (scale factor and misalignment act on them).
    ideal_delta_v_b : ndarray, same shape, m/s, body, the ideal accelerometer
        increment the mechanization consumes.
    h : IMU sampling interval, s.
    seed, runs : Monte Carlo seed and run indices (they key every draw).

    Returns
    -------
    gyro : ndarray, shape (runs, steps, 3), rad, measured minus ideal increment.
    accel : ndarray, shape (runs, steps, 3), m/s.
    """
    return error_model(imu, h, seed, runs).materialize(ideal_delta_theta_b, ideal_delta_v_b)


@dataclass(frozen=True)
class IncrementStatistics:
    """Moments of the per-sample increment errors of :func:`increment_errors`, per axis (SI).

    The uniform white term ``w h U`` has mean ``w h / 2`` and variance ``(w h)^2 / 12``;
    white noise ``N sqrt(h) n`` adds ``N^2 h``. The same variance seen by a filter as
    a white density is ``N^2 + w^2 h / 12`` (its per-sample variance over ``h``).

    Attributes
    ----------
    step_s : sample length h, s.
    gyro_sd_rad, accel_sd_mps : sd of the zero-mean part of one increment error.
    gyro_psd, accel_psd : the same as white densities, (rad/s)^2 s and (m/s^2)^2 s.
    gyro_uniform_mean_rps, accel_uniform_mean_mps2 : mean rate of the uniform term, w/2.
    gyro_bias_mean_rps, accel_bias_mean_mps2 : the bias all runs share (``fixed``), else 0.
    """

    step_s: float
    gyro_sd_rad: float
    accel_sd_mps: float
    gyro_psd: float
    accel_psd: float
    gyro_uniform_mean_rps: float
    accel_uniform_mean_mps2: float
    gyro_bias_mean_rps: float
    accel_bias_mean_mps2: float

    @property
    def gyro_mean_rad(self) -> float:
        """Mean gyro increment error, rad."""
        return (self.gyro_bias_mean_rps + self.gyro_uniform_mean_rps) * self.step_s

    @property
    def accel_mean_mps(self) -> float:
        """Mean accelerometer increment error, m/s."""
        return (self.accel_bias_mean_mps2 + self.accel_uniform_mean_mps2) * self.step_s


def increment_statistics(imu: Imu, h: float) -> IncrementStatistics:
    """The moments of :func:`increment_errors` at sample length ``h`` s (the one place
    the ESKF's noise model and lincov read them from)."""
    terms = resolve_terms(imu)
    wg, wa = terms.gyro_uniform_white_dph * DPH, terms.accel_uniform_white_ug * UG
    ng, na = terms.gyro_arw_dpsh * DPSH, terms.accel_vrw_mpsph * MPSPH
    fixed = imu.bias_mode == "fixed"
    # sd and psd are the one variance; each keeps the rounding the recorded baseline has
    return IncrementStatistics(
        step_s=h,
        gyro_sd_rad=math.sqrt((wg * h) ** 2 / 12.0 + ng**2 * h),
        accel_sd_mps=math.sqrt((wa * h) ** 2 / 12.0 + na**2 * h),
        gyro_psd=ng**2 + wg**2 * h / 12.0,
        accel_psd=na**2 + wa**2 * h / 12.0,
        gyro_uniform_mean_rps=0.5 * wg,
        accel_uniform_mean_mps2=0.5 * wa,
        gyro_bias_mean_rps=terms.gyro_bias_dph * DPH if fixed else 0.0,
        accel_bias_mean_mps2=terms.accel_bias_ug * UG if fixed else 0.0,
    )
