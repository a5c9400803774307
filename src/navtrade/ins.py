"""Strapdown INS, batched over Monte Carlo runs.

The mechanization (:mod:`navtrade.mechanization`) is the truth's own: the INS
starts from the true state and integrates the ideal increments plus the IMU errors
with the very update the truth's ideal increments invert, so an ideal IMU
reproduces the truth to rounding.
"""

import numpy as np

from navtrade.mechanization import Strapdown
from navtrade.sensors.imu import IncrementErrors
from navtrade.trajectory import Truth


def integrate(truth: Truth, gyro_error: np.ndarray, accel_error: np.ndarray, every: int = 1) -> Strapdown:
    """Navigate on erroneous IMU increments with the truth's mechanization.

    Parameters
    ----------
    truth : the truth trajectory and its ideal increments.
    gyro_error, accel_error : ndarray, shape (runs, steps, 3), rad and m/s
        increment errors added to ``truth.delta_theta_b`` and ``truth.delta_v_b``.
    every : keep every ``every``-th IMU sample (``truth.step_ratio``: the output samples).

    Returns
    -------
    The navigation solution, arrays shaped (runs, steps // every + 1, ...).
    """
    mechanization = truth.mechanization
    C_nb0, velocity0, position0 = mechanization.initial_state(truth)
    return mechanization.propagate(C_nb0, velocity0, position0, truth.delta_theta_b + gyro_error,
                                   truth.delta_v_b + accel_error, truth.imu_step_s, every)


def navigate(truth: Truth, errors: IncrementErrors, every: int = 1, attitude: bool = True,
             reference_n: np.ndarray | None = None) -> Strapdown:
    """:func:`integrate` on the IMU error model of a batch of runs: the flat-earth
    mechanizations generate the errors inside their compiled loop, so no (runs, steps, 3)
    array exists (``attitude`` False: positions only; ``reference_n``: positions minus it,
    :meth:`navtrade.mechanization.Mechanization.navigate`)."""
    return truth.mechanization.navigate(truth, errors, every, attitude, reference_n)


def position_errors_n(truth: Truth, gyro_error: np.ndarray, accel_error: np.ndarray) -> np.ndarray:
    """Free-INS position errors at the output samples, m, NED, (runs, output samples, 3).

    See :func:`integrate` for the parameters.
    """
    return _output_errors_n(truth, integrate(truth, gyro_error, accel_error, every=truth.step_ratio).position)


def model_position_errors_n(truth: Truth, errors: IncrementErrors) -> np.ndarray:
    """:func:`position_errors_n` of an IMU error model (:func:`navtrade.sensors.imu.error_model`),
    the errors generated inside the loop (:func:`navigate`); flat earth: the loop stores each
    position minus the truth (no second pass over the runs' positions)."""
    every = truth.step_ratio
    if truth.mechanization.positions_n:
        return navigate(truth, errors, every, attitude=False, reference_n=truth.position_n[::every]).position
    return _output_errors_n(truth, navigate(truth, errors, every, attitude=False).position)


def _output_errors_n(truth: Truth, position: np.ndarray) -> np.ndarray:
    every = slice(None, None, truth.step_ratio)
    samples = np.arange(len(truth.time_s))[every]
    errors = truth.mechanization.position_n(position, truth, samples)  # a new array or the kernel's own
    errors -= truth.position_n[every]  # in place: no second (runs, samples, 3) array
    return errors
