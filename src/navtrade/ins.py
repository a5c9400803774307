"""Strapdown INS mechanizations, batched over Monte Carlo runs.

``kinematic``: the paper's recursion on measured body rates and kinematic
accelerations, integrated exactly like the truth (no gravity, so attitude errors
only misdirect the body velocity). ``local-level``: a flat-earth NED strapdown on
specific force, ``v[k+1] = v[k] + C_mid dv_b + g h``, so a tilt error phi couples
``g phi`` into acceleration as in a real INS. Both start from the true state.
"""

import numpy as np

from navtrade import kinematics
from navtrade.trajectory import Truth


def integrate(truth: Truth, mechanization: str, gyro_error: np.ndarray, accel_error: np.ndarray):
    """Navigate on erroneous IMU increments.

    Parameters
    ----------
    truth : the truth trajectory and its ideal increments.
    mechanization : ``kinematic`` or ``local-level``.
    gyro_error, accel_error : ndarray, shape (runs, steps, 3), rad and m/s
        increment errors added to the ideal increments.

    Returns
    -------
    C_nb : ndarray, shape (runs, steps + 1, 3, 3)
    velocity_n : ndarray, shape (runs, steps + 1, 3), m/s
    position_n : ndarray, shape (runs, steps + 1, 3), m
    """
    h = truth.imu_step_s
    delta_theta = truth.delta_theta_b + gyro_error
    C_nb = kinematics.attitude_chain(truth.C_nb[0], kinematics.rotation_matrices(delta_theta))
    if mechanization == "kinematic":
        velocity_n = kinematics.kinematic_velocity_n(C_nb, truth.velocity0_b, truth.delta_u_b + accel_error)
    elif mechanization == "local-level":
        velocity_n = kinematics.local_level_velocity_n(
            C_nb, truth.velocity_n[0], delta_theta, truth.delta_v_b + accel_error, h
        )
    else:
        raise ValueError(f"ins.mechanization = {mechanization!r}: must be kinematic or local-level")
    position_n = kinematics.trapezoid_positions(truth.position_n[0], velocity_n, h)
    return C_nb, velocity_n, position_n
