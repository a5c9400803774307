"""Strapdown INS against analytic references."""

import numpy as np
import pytest

from navtrade.experiments import montecarlo as mc
from navtrade.units import DPH, G0_MPS2, UG
from tests.conftest import level_flight

# 10 000 steps of positions ~1e5 m: rounding accumulates to ~1e-7 m; 1e-5 m leaves margin.
ATOL_IDEAL_M = 1e-5
# velocities ~1e2 m/s rebuilt from 10 000 increments: rounding ~1e-12 m/s; 1e-9 m/s leaves margin
ATOL_IDEAL_MPS = 1e-9
# attitude matrix entries (dimensionless) from the same rotation code as the truth: bit-near
ATOL_IDEAL_C = 1e-12
# C_nb after 10 000 rotation products of the paper's turns: rounding ~1e-13 per entry
ATOL_TURNED_C = 1e-9
# accelerometer-bias position error b t^2 / 2 ~ 50 m: float64 rounding ~1e-12 m, 1 um tolerance
ATOL_BIAS_M = 1e-6


@pytest.mark.parametrize("mechanization", ["kinematic", "local-level"])
def test_ideal_imu_reproduces_truth(paper, mechanization):
    scenario = paper.with_overrides({"imu.grade": 0.0, "ins.mechanization": mechanization})
    truth = mc.truth_of(scenario)
    gyro, accel = mc.imu_errors(scenario, np.arange(1))
    assert not gyro.any() and not accel.any()
    from navtrade import ins

    nav = ins.integrate(truth, gyro, accel)
    np.testing.assert_allclose(nav.position[0], truth.position_n, rtol=0, atol=ATOL_IDEAL_M)
    np.testing.assert_allclose(nav.velocity_n[0], truth.velocity_n, rtol=0, atol=ATOL_IDEAL_MPS)
    np.testing.assert_allclose(nav.C_nb[0], truth.C_nb, rtol=0, atol=ATOL_IDEAL_C)


def test_ideal_imu_at_higher_rate_reproduces_truth(paper):
    scenario = paper.with_overrides({"imu.grade": 0.0, "imu.rate_hz": 100.0, "ins.mechanization": "local-level"})
    errors = mc.ins_position_errors(scenario, np.arange(1))
    assert errors.shape == (1, 10001, 3)
    assert np.abs(errors).max() < ATOL_IDEAL_M


def test_paper_flight_shape(paper):
    truth = mc.truth_of(paper)
    assert truth.output_time_s[-1] == pytest.approx(1000.0)
    # turns -90 + 180 + 180 - 90 deg: the flight ends heading south, level
    np.testing.assert_allclose(truth.C_nb[-1], np.diag([-1.0, -1.0, 1.0]), atol=ATOL_TURNED_C)
    speed = np.linalg.norm(truth.velocity_n, axis=1)
    assert speed[0] == pytest.approx(50.0) and speed[-1] == pytest.approx(100.0)


@pytest.mark.parametrize("mechanization", ["kinematic", "local-level"])
def test_accelerometer_bias_gives_half_b_t_squared(mechanization):
    bias_ug = 1000.0
    scenario = level_flight(100.0, **{"imu.accel_bias_ug": bias_ug, "ins.mechanization": mechanization})
    errors = mc.ins_position_errors(scenario, np.arange(1))[0]
    t = mc.truth_of(scenario).output_time_s
    expected = 0.5 * bias_ug * UG * t**2
    # level flight, attitude exact: the trapezoid rule is exact for linear velocity error
    for axis in range(3):
        np.testing.assert_allclose(errors[:, axis], expected, rtol=0, atol=ATOL_BIAS_M)


def test_horizontal_gyro_bias_gives_g_eps_t_cubed_over_six():
    bias_dph = 10.0
    scenario = level_flight(
        300.0, speed_mps=0.0, **{"imu.gyro_bias_dph": bias_dph, "ins.mechanization": "local-level"}
    )
    errors = mc.ins_position_errors(scenario, np.arange(1))[0]
    t = mc.truth_of(scenario).output_time_s
    expected = G0_MPS2 * bias_dph * DPH * t**3 / 6
    late = t >= 50.0
    # Flat earth (no Schuler feedback): the cubic law holds to O(tilt) = eps t ~ 1.5e-2
    # rad at 300 s, plus yaw-tilt cross coupling of the same order: 2 % tolerance.
    for axis in (0, 1):
        np.testing.assert_allclose(np.abs(errors[late, axis]), expected[late], rtol=0.02)


def test_kinematic_gyro_bias_does_not_couple_gravity():
    """In the paper's recursion a tilt only misdirects the velocity: error ~ V eps t^2 / 2."""
    bias_dph = 10.0
    scenario = level_flight(300.0, speed_mps=50.0, **{"imu.gyro_bias_dph": bias_dph})
    errors = mc.ins_position_errors(scenario, np.arange(1))[0]
    t = mc.truth_of(scenario).output_time_s
    expected = 50.0 * bias_dph * DPH * t**2 / 2
    # yaw error psi = eps t turns the north velocity east; small-angle, 1 % tolerance
    np.testing.assert_allclose(np.abs(errors[100:, 1]), expected[100:], rtol=0.01)


@pytest.mark.parametrize("mechanization", ["kinematic", "local-level"])
def test_loop_stored_errors_equal_positions_minus_truth(paper, mechanization):
    """The flat-earth loop stores each position minus the reference as it goes: the same
    numbers, bit for bit, as the positions (no reference: zeros subtracted) minus the truth
    afterwards, at the paper's IMU errors; a reference of another length is refused (the
    loop reads it unchecked)."""
    from navtrade.sensors import imu as imu_model

    scenario = paper.with_overrides({"ins.mechanization": mechanization})
    truth = mc.truth_of(scenario)
    every = truth.step_ratio
    reference_n = truth.position_n[::every]

    def errors():  # fresh generators each call: a model's draws are taken once
        return imu_model.error_model(scenario.imu, truth.imu_step_s, scenario.montecarlo.seed, np.arange(3))

    stored = truth.mechanization.navigate(truth, errors(), every, False, reference_n).position
    positions = truth.mechanization.navigate(truth, errors(), every, False).position
    np.testing.assert_array_equal(stored, positions - reference_n)
    with pytest.raises(ValueError, match="reference_n of shape"):
        truth.mechanization.navigate(truth, errors(), every, False, reference_n[:-1])
