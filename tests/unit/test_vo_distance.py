"""Distance-driven VO: error grows with the distance flown and turns with the track."""

import numpy as np
import pytest

import navtrade
from navtrade import trajectory
from navtrade.config import ScenarioError, VisualOdometry
from navtrade.sensors import visual_odometry

KM = 1000.0
ROTATION_M = 1e-9  # rounding of a rotation applied to errors of a few hundred metres
DISTANCE = VisualOdometry(model="distance", scale_error_percent=1.0, heading_drift_deg_per_sqrt_km=0.2)


def _displacements(heading_deg, speed_mps=100.0, periods=600, turns=True):
    """True displacement per 1 s period of a path flight starting on ``heading_deg``."""
    h = np.radians(heading_deg)
    phases = [{"duration_s": 200.0, "turn_rate_dps": 0.0}]
    if turns:
        phases += [{"duration_s": 90.0, "turn_rate_dps": 1.0}, {"duration_s": 310.0, "turn_rate_dps": -0.5}]
    else:
        phases[0]["duration_s"] = float(periods)
    scenario = navtrade.load_scenario(overrides={
        "trajectory.phases": phases,
        "trajectory.initial_velocity_mps": [speed_mps * np.cos(h), speed_mps * np.sin(h), 0.0],
    })
    flight = trajectory.kinematic_flight(scenario.trajectory, scenario.imu.rate_hz)
    stride = round(1.0 / flight.imu_step_s)
    return visual_odometry.displacements_n(flight.position_n[::stride])


def test_straight_flight_errors_have_the_analytic_along_and_cross_track_spread():
    d = _displacements(0.0, turns=False)  # north at 100 m/s, 600 periods: 60 km
    runs = np.arange(4000)
    e = visual_odometry.vo_errors(DISTANCE, len(d), seed=3, runs=runs, displacement_n=d)
    n, step = len(d), 100.0
    along, cross = e[:, -1, 0], e[:, -1, 1]
    # along: s D; cross: sum_j psi_j step with psi a random walk of variance q^2 step per period,
    # Var = q^2 step^3 n (n + 1) (2n + 1) / 6 (sin psi ~ psi: psi is ~1.5 deg here)
    q2 = np.radians(0.2) ** 2 / KM
    expected_cross = np.sqrt(q2 * step**3 * n * (n + 1) * (2 * n + 1) / 6)
    # a sample RMS of 4000 normal draws has relative sd 1 / sqrt(2 * 4000) = 1.1 %: 5 sd
    tolerance = 5 / np.sqrt(2 * len(runs))
    assert np.sqrt((along**2).mean()) == pytest.approx(0.01 * n * step, rel=tolerance)
    assert np.sqrt((cross**2).mean()) == pytest.approx(expected_cross, rel=tolerance)
    # the error grows with distance: at half the distance both spreads are smaller by 2 and 2^1.5
    half = e[:, n // 2]
    assert np.sqrt((half[:, 0] ** 2).mean()) == pytest.approx(0.5 * np.sqrt((along**2).mean()), rel=2 * tolerance)
    assert np.sqrt((half[:, 1] ** 2).mean()) == pytest.approx(expected_cross / 2**1.5, rel=2 * tolerance)


def test_the_error_turns_with_the_track():
    runs = np.arange(50)
    north, east = _displacements(0.0), _displacements(90.0)
    e_n = visual_odometry.vo_errors(DISTANCE, len(north), 7, runs, north)
    e_e = visual_odometry.vo_errors(DISTANCE, len(east), 7, runs, east)
    # same draws: the east flight's errors are the north flight's turned by +90 deg (x -> y)
    np.testing.assert_allclose(e_e[..., 0], -e_n[..., 1], atol=ROTATION_M * 1e3)
    np.testing.assert_allclose(e_e[..., 1], e_n[..., 0], atol=ROTATION_M * 1e3)


def test_north_and_east_flights_have_the_same_mean_error_within_monte_carlo_noise():
    runs = np.arange(3000)
    north, east = _displacements(0.0), _displacements(90.0)
    norm_n = np.linalg.norm(visual_odometry.vo_errors(DISTANCE, len(north), 1, runs, north), axis=-1)
    norm_e = np.linalg.norm(visual_odometry.vo_errors(DISTANCE, len(east), 2, runs, east), axis=-1)
    # independent seeds: the difference of two means of 3000 runs, 5 standard errors
    for k in (150, 300, 600):
        se = np.hypot(norm_n[:, k].std(), norm_e[:, k].std()) / np.sqrt(len(runs))
        assert abs(norm_n[:, k].mean() - norm_e[:, k].mean()) < 5 * se
    mean = norm_n.mean(axis=0)
    assert mean[150] < mean[300] < mean[600]  # grows with the distance flown


def test_paper_model_ignores_the_track_and_distance_model_needs_it():
    paper = VisualOdometry(error_m=4.0)
    a = visual_odometry.vo_errors(paper, 10, 1, np.arange(3))
    b = visual_odometry.vo_errors(paper, 10, 1, np.arange(3), np.ones((10, 2)))
    np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="needs the true displacement"):
        visual_odometry.vo_errors(DISTANCE, 10, 1, np.arange(3))


@pytest.mark.parametrize("model", ["vn+mems+sm", "eskf"])
def test_filters_fuse_distance_vo(model):
    from navtrade.experiments import montecarlo

    # the physical preset's MEMS IMU (free INS: km) with distance VO on a banked flight
    base = {"trajectory.phases": [{"duration_s": 200.0, "turn_rate_dps": 0.0}, {"duration_s": 90.0, "turn_rate_dps": 1.0},
                                  {"duration_s": 110.0, "turn_rate_dps": 0.0}],
            "trajectory.initial_velocity_mps": [100.0, 0.0, 0.0],
            "vo.model": "distance", "vo.scale_error_percent": 1.0, "vo.heading_drift_deg_per_sqrt_km": 0.5,
            "sm.interval_s": 400.0, "montecarlo.runs": 20}
    scenario = navtrade.load_scenario(preset="physical", overrides=base | {"fusion.model": model})
    fused = navtrade.evaluate(scenario)["mean_error_m"]
    free = navtrade.evaluate(scenario.with_overrides({"fusion.model": "mems"}))["mean_error_m"]
    truth = montecarlo.truth_of(scenario)
    d = visual_odometry.displacements_n(truth.position_n[:: truth.step_ratio * 10])  # 1 s VO periods
    vo = visual_odometry.vo_errors(scenario.vo, len(d), scenario.montecarlo.seed, np.arange(20), d)
    vo_alone = np.linalg.norm(vo, axis=-1).mean()
    # the aided solution beats the free INS by far and is no worse than its aiding VO (5 % slack:
    # the mean over samples vs over VO epochs, and the filters' own lag)
    assert fused < 0.25 * free and fused < 1.05 * vo_alone


def test_vo_model_keys_are_checked_in_one_line():
    for overrides, fragment in (
        ({"vo.model": "optical"}, "vo.model = 'optical'"),
        ({"vo.scale_error_percent": -1.0}, "vo.scale_error_percent = -1.0"),
        ({"vo.heading_drift_deg_per_sqrt_km": -0.1}, "vo.heading_drift_deg_per_sqrt_km = -0.1"),
    ):
        with pytest.raises(ScenarioError) as err:
            navtrade.load_scenario(overrides=overrides)
        assert str(err.value).startswith(fragment) and "\n" not in str(err.value)


def test_lincov_refuses_distance_vo_in_one_line():
    from navtrade.analysis import lincov

    scenario = navtrade.load_scenario(overrides={"vo.model": "distance", "vo.scale_error_percent": 1.0})
    with pytest.raises(ScenarioError) as err:
        lincov.evaluate(scenario)
    assert str(err.value).startswith("vo.model = 'distance': lincov") and "\n" not in str(err.value)


def test_eskf_stays_consistent_with_distance_vo():
    from navtrade.experiments import montecarlo
    from navtrade.fusion import eskf
    from tests.conftest import PAPER_PATH

    runs = np.arange(40)
    scenario = navtrade.load_scenario(preset="physical", overrides={
        "trajectory.phases": PAPER_PATH, "vo.model": "distance", "vo.scale_error_percent": 1.0,
        "vo.heading_drift_deg_per_sqrt_km": 0.5, "sm.interval_s": 1000.0, "imu.grade": 15.0,
    })
    truth = montecarlo.truth_of(scenario)
    error = eskf.run(scenario, truth, runs).position_error_n[..., :2]
    sd = np.sqrt(np.diagonal(eskf.schedule(scenario).P_position, axis1=1, axis2=2))[:, :2]
    normalized_rms = np.sqrt(((error / sd) ** 2).mean(axis=(0, 2)))
    # pyins' consistency bound rms(error / sd) < 1.5; 80 normalized errors per sample give the
    # RMS a relative sd of 8 %, so a consistent filter (1.0) stays below 1.5 with 6 sd to spare
    assert normalized_rms[100:].max() < 1.5
