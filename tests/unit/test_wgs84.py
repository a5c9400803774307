"""The WGS-84 strapdown INS (``ins.mechanization = "wgs84"``) against analytic references."""

import numpy as np
import pytest

import navtrade
from navtrade import earth, ins
from navtrade.config import ScenarioError
from navtrade.experiments import montecarlo as mc
from navtrade.units import DPH
from tests.conftest import level_flight

ATOL_IDEAL_M = 0.01  # the bound: 1 cm over the 1000 s flight
LAT_RAD = np.radians(45.0)


def schuler_rate_rps(height_m: float) -> float:
    """omega_s = sqrt(g / R), R the Gaussian mean radius sqrt(M N) plus the height."""
    meridian, prime_vertical = earth.radii_m(LAT_RAD)
    return float(np.sqrt(earth.normal_gravity_mps2(LAT_RAD, height_m) / (np.sqrt(meridian * prime_vertical) + height_m)))


def stationary(duration_s: float, **overrides):
    """At rest 1000 m above the ellipsoid at 45 deg N, 1 s steps (nothing moves fast)."""
    return level_flight(duration_s, speed_mps=0.0, **{"ins.mechanization": "wgs84", "trajectory.step_s": 1.0,
                                                      "imu.rate_hz": 1.0} | overrides)


def climbing_turns():
    """The paper flight's acceleration and left turn, then a pitch-up, climb, pitch-down and a turn."""
    phases = navtrade.load_scenario().to_dict()["trajectory"]["phases"][:2] + [
        {"duration_s": 10.0, "body_rate_dps": [0.0, 0.5, 0.0]},   # pitch up to 5 deg
        {"duration_s": 60.0},                                     # climb at 5 deg
        {"duration_s": 10.0, "body_rate_dps": [0.0, -0.5, 0.0]},  # level off
        {"duration_s": 45.0, "body_rate_dps": [0.5, 0.0, 1.0]},   # rolling turn
    ]
    return {"trajectory.phases": phases}


def banked_climbs():
    """Coordinated banked turns (roll atan(V w / g)), a climbing turn and a descent with deceleration."""
    return {"trajectory.phases": [
        {"duration_s": 100.0, "speed_rate_mps2": 0.5},
        {"duration_s": 90.0, "turn_rate_dps": -1.0},
        {"duration_s": 60.0, "vertical_speed_mps": 5.0, "turn_rate_dps": 2.0},
        {"duration_s": 60.0, "climb_angle_deg": -3.0, "speed_rate_mps2": -0.2, "roll_rate_dps": 5.0},
    ]}


@pytest.mark.parametrize("rate_hz, flight", [(10.0, {}), (100.0, {}), (10.0, climbing_turns()), (10.0, banked_climbs())],
                         ids=["paper-10Hz", "paper-100Hz", "climbs-turns", "banked-climbs"])
def test_ideal_imu_reproduces_the_truth(paper, rate_hz, flight):
    scenario = paper.with_overrides({"imu.grade": 0.0, "imu.rate_hz": rate_hz, "ins.mechanization": "wgs84"} | flight)
    truth = mc.truth_of(scenario)
    zero = np.zeros((1,) + truth.delta_theta_b.shape)
    nav = ins.integrate(truth, zero, zero)
    errors = ins.position_errors_n(truth, zero, zero)
    assert np.abs(errors).max() < ATOL_IDEAL_M
    # the increments are a real IMU's: Earth rate in the gyros, gravity in the accelerometers
    speed = np.linalg.norm(truth.velocity_n, axis=-1).mean()
    rate = np.linalg.norm(truth.delta_theta_b[:20], axis=-1) / truth.imu_step_s
    assert np.all(np.abs(rate - np.hypot(earth.RATE_RPS, speed / 6.4e6)) < 2e-5)  # level start, no body rate
    np.testing.assert_allclose(nav.C_nb[0, -1], truth.C_nb[-1], rtol=0, atol=1e-9)


def test_stationary_one_hour_at_45_degrees_stays_within_a_metre():
    scenario = stationary(3600.0)
    truth = mc.truth_of(scenario)
    h = truth.imu_step_s
    # the analytic perfect IMU at rest (not the truth generator's inversion): the gyros
    # sense Earth rate, the accelerometers the normal-gravity reaction
    C_bn = truth.C_nb[0].T
    gyro = np.broadcast_to(C_bn @ earth.earth_rate_n(LAT_RAD) * h, truth.delta_theta_b.shape)
    accel = np.broadcast_to(-C_bn @ [0.0, 0.0, earth.normal_gravity_mps2(LAT_RAD, 1000.0)] * h, gyro.shape)
    errors = ins.position_errors_n(truth, (gyro - truth.delta_theta_b)[None], (accel - truth.delta_v_b)[None])
    assert np.abs(errors).max() < 1.0


def test_schuler_oscillation_of_an_initial_velocity_error():
    v0 = 0.1  # m/s north
    omega_s = schuler_rate_rps(1000.0)
    period_s = 2 * np.pi / omega_s
    assert period_s / 60 == pytest.approx(84.4, rel=0.001)
    # 1.25 periods: the unaided vertical channel (unstable, e-folding ~570 s) stays < 1 km
    truth = mc.truth_of(stationary(round(1.25 * period_s)))
    mech = truth.mechanization
    C_nb0, velocity0, position0 = mech.initial_state(truth)
    nav = mech.propagate(C_nb0, velocity0 + [v0, 0.0, 0.0], position0, truth.delta_theta_b, truth.delta_v_b,
                         truth.imu_step_s)
    error = mech.position_n(nav.position, truth, np.arange(len(truth.time_s))) - truth.position_n
    # horizontal error |dp| = (v0 / omega_s) |sin(omega_s t)|: Earth rate turns the plane of
    # the oscillation (Foucault) but leaves its magnitude and zeros
    horizontal = np.hypot(error[:, 0], error[:, 1])
    t = truth.time_s
    half = (t > 0.25 * period_s) & (t < 0.75 * period_s)
    full = (t > 0.75 * period_s) & (t < 1.25 * period_s)
    zeros = t[half][np.argmin(horizontal[half])], t[full][np.argmin(horizontal[full])]
    assert 2 * zeros[0] == pytest.approx(84.4 * 60, rel=0.01)
    assert zeros[1] == pytest.approx(84.4 * 60, rel=0.01)
    assert horizontal[t < 0.5 * period_s].max() == pytest.approx(v0 / omega_s, rel=0.02)


def test_horizontal_gyro_bias_follows_the_schuler_loop_below_the_cubic_law():
    eps = 10.0 * DPH  # x (north) gyro
    truth = mc.truth_of(stationary(1200.0))
    gyro = np.zeros((1,) + truth.delta_theta_b.shape)
    gyro[..., 0] = eps * truth.imu_step_s
    error = ins.position_errors_n(truth, gyro, np.zeros_like(gyro))[0]
    horizontal = np.hypot(error[:, 0], error[:, 1])
    t = truth.output_time_s
    omega_s = schuler_rate_rps(1000.0)
    radius_m = earth.normal_gravity_mps2(LAT_RAD, 1000.0) / omega_s**2
    # tilt phi' = eps - dv / R, dv' = g phi  ->  dp = R eps (t - sin(omega_s t) / omega_s)
    #                                        = g eps t^3 / 6 (1 - omega_s^2 t^2 / 20 + ...)
    schuler = radius_m * eps * (t - np.sin(omega_s * t) / omega_s)
    cubic = radius_m * omega_s**2 * eps * t**3 / 6
    late = t >= 60.0
    # Earth rate couples the tilt into heading and back at Omega t ~ 1e-3 per 10 s: 0.5 %
    np.testing.assert_allclose(horizontal[late], schuler[late], rtol=0.005)
    assert horizontal[t == 100.0] == pytest.approx(cubic[t == 100.0], rel=0.002)  # 1 - (w t)^2/20 = 0.9992
    assert horizontal[-1] < 0.92 * cubic[-1]  # at 1200 s the Schuler term takes 1 - (w t)^2/20 = 0.89


@pytest.mark.parametrize("overrides, key", [
    ({"trajectory.initial_latitude_deg": 91.0}, "trajectory.initial_latitude_deg = 91.0"),
    ({"trajectory.initial_longitude_deg": -181.0}, "trajectory.initial_longitude_deg = -181.0"),
    ({"trajectory.initial_latitude_deg": -89.5}, "trajectory.initial_latitude_deg = -89.5"),  # at the margin
    ({"trajectory.initial_latitude_deg": 88.5}, "trajectory.initial_latitude_deg = 88.5"),  # 100 km: the pole
])
def test_bad_latitudes_are_refused_in_one_line(overrides, key):
    with pytest.raises(ScenarioError) as err:
        level_flight(1000.0, speed_mps=100.0, **{"ins.mechanization": "wgs84"} | overrides)
    assert str(err.value).startswith(key) and "\n" not in str(err.value)


def test_a_flight_away_from_the_poles_is_accepted():
    # 100 km at most from 87.9 deg: 1.0 deg of margin left (the bound is the distance flown)
    truth = mc.truth_of(level_flight(1000.0, speed_mps=100.0, **{"ins.mechanization": "wgs84",
                                                                  "trajectory.initial_latitude_deg": 87.9}))
    assert np.degrees(truth.position_geodetic[:, 0].max()) < 89.0


def test_cli_refuses_a_pole_crossing_with_exit_2():
    from typer.testing import CliRunner

    from navtrade.cli import app

    result = CliRunner().invoke(app, ["run", "--set", "ins.mechanization=wgs84", "--set",
                                      "trajectory.initial_latitude_deg=89.5", "--runs", "1", "--json"])
    assert result.exit_code == 2 and len(result.stderr.strip().splitlines()) == 1, result.stderr
    assert "latitude" in result.stderr


def test_compiled_coning_and_sculling_equal_the_numpy_corrections():
    """The loop's per-step corrections (``_strapdown.coning_sculling``, from the carried
    previous increment) against ``Wgs84.corrected_increments`` on whole arrays."""
    from numba import njit

    from navtrade import _strapdown
    from navtrade.mechanization import Wgs84

    @njit
    def corrected(theta, dv):
        sigma, du = np.empty_like(theta), np.empty_like(dv)
        previous_theta, previous_v = (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
        for k in range(len(theta)):
            t, v = (theta[k, 0], theta[k, 1], theta[k, 2]), (dv[k, 0], dv[k, 1], dv[k, 2])
            s, u = _strapdown.coning_sculling(t, v, previous_theta, previous_v)
            previous_theta, previous_v = t, v
            for i in range(3):
                sigma[k, i], du[k, i] = s[i], u[i]
        return sigma, du

    rng = np.random.default_rng(5)
    theta, dv = 1e-2 * rng.normal(size=(500, 3)), rng.normal(size=(500, 3))
    expected = Wgs84().corrected_increments(theta, dv)
    for got, want in zip(corrected(theta, dv), expected):
        np.testing.assert_array_equal(got, want)  # the same products and sums in the same order: exact
