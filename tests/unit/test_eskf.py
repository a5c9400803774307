"""The closed-loop error-state Kalman filter (``fusion.model = "eskf"``)."""

import numpy as np
import pytest
from scipy.stats import chi2

import navtrade
from navtrade.errors import ScenarioError
from navtrade.experiments import montecarlo as mc
from navtrade.fusion import eskf, kalman
from navtrade.mechanization import MECHANIZATIONS
from navtrade.units import DPH, UG

# both are exact (polynomial Phi, Gauss-Legendre exact for degree <= 6) against scipy's
# expm: what is left is rounding, ~1e-15 relative; 1e-12 (Phi entries are O(1)) leaves margin
DISCRETIZE_ATOL = 1e-12
IDEAL_ATOL_M = 1e-6  # see test_ideal_sensors_give_zero_error


def short_flight(preset: str = "paper", duration_3_s: float = 60.0, **overrides):
    """The preset's first three phases (acceleration, left turn, part of the right turn)."""
    base = navtrade.load_scenario(preset=preset)
    phases = base.to_dict()["trajectory"]["phases"][:3]
    phases[2]["duration_s"] = duration_3_s
    return base.with_overrides({"trajectory.phases": phases, "fusion.model": "eskf"} | overrides)


def run_eskf(scenario, runs, record_biases=False):
    runs = np.asarray(runs)
    return eskf.run(scenario, mc.truth_of(scenario), runs, record_biases=record_biases)


@pytest.mark.parametrize("mechanization", MECHANIZATIONS)
def test_discretize_matches_van_loan(mechanization):
    scenario = short_flight(**{"ins.mechanization": mechanization})
    truth = mc.truth_of(scenario)
    F = eskf.system_matrices(truth, 1000, 1004)  # inside the left turn
    rng = np.random.default_rng(0)
    A = rng.standard_normal((eskf.N_STATES, eskf.N_STATES))
    Qc = A @ A.T  # a full Qc checks the quadrature, not only the diagonal
    Phi, Qd = eskf.discretize(F, Qc, truth.imu_step_s)
    for k in range(len(F)):
        Phi_ref, Qd_ref = kalman.van_loan(F[k], Qc, truth.imu_step_s)
        np.testing.assert_allclose(Phi[k], Phi_ref, rtol=0, atol=DISCRETIZE_ATOL)
        np.testing.assert_allclose(Qd[k], Qd_ref, rtol=0, atol=DISCRETIZE_ATOL * np.abs(Qd_ref).max())


@pytest.mark.parametrize("mechanization", MECHANIZATIONS)
@pytest.mark.parametrize("grid", [{"sm.interval_s": 20.0}, {"sm.interval_s": 2.5, "imu.rate_hz": 20.0}])
def test_ideal_sensors_give_zero_error(mechanization, grid):
    # second grid: SM fixes between VO epochs, two IMU samples per output sample
    scenario = short_flight(
        **{"ins.mechanization": mechanization, "imu.grade": 0.0, "sm.accuracy_m": 0.0, "vo.error_m": 0.0,
           "baro.noise_m": 0.0} | grid
    )
    errors = run_eskf(scenario, [0, 1]).position_error_n
    # The filter's INS is the free INS's code (navtrade.kinematics) on exact increments,
    # so only rounding is left: ~1e-16 relative on ~1e4 m positions over 2500 steps is
    # ~1e-9 m; 1e-6 m leaves margin while any modelling error would show metres.
    assert np.abs(errors).max() < IDEAL_ATOL_M


@pytest.mark.parametrize("mechanization", MECHANIZATIONS)
def test_covariance_stays_symmetric_positive_definite(mechanization):
    scenario = short_flight(preset="physical", **{"ins.mechanization": mechanization, "sm.interval_s": 20.0})
    sched = eskf.covariance_pass(scenario, mc.truth_of(scenario), diagnostics=True)
    # (P is symmetric by construction: kalman.predict / correct symmetrize) after every IMU step (prior, or posterior at updates), over the whole flight
    assert sched.min_eigenvalue.min() > 0
    assert sched.min_correlation_eigenvalue.min() > 0  # scale-free: biases are ~1e-8 of positions
    np.linalg.cholesky(sched.P)  # raises unless every output-sample P is positive definite


GAUSS_MARKOV = {"imu.gyro_bias_instability_dph": 20.0, "imu.gyro_bias_correlation_s": 100.0,
                "imu.accel_bias_instability_ug": 500.0, "imu.accel_bias_correlation_s": 300.0}


def test_discretize_with_gauss_markov_bias_matches_van_loan():
    # F_bb = -1/T: not nilpotent any more, so the series runs on (and 13 nodes integrate Qd)
    scenario = short_flight(**{"ins.mechanization": "wgs84"} | GAUSS_MARKOV)
    truth = mc.truth_of(scenario)
    model = eskf.noise_model(scenario, truth.imu_step_s)
    F = eskf.system_matrices(truth, 1000, 1004, model.gauss_markov)
    assert F.shape[1:] == (model.n_states, model.n_states) == (25, 25)
    np.testing.assert_array_equal(F[:, eskf.GM_G, eskf.GM_G], np.broadcast_to(-np.eye(3) / 100.0, (4, 3, 3)))
    A = np.random.default_rng(1).standard_normal(F.shape[1:])
    Qc = A @ A.T
    Phi, Qd = eskf.discretize(F, Qc, truth.imu_step_s)
    for k in range(len(F)):
        Phi_ref, Qd_ref = kalman.van_loan(F[k], Qc, truth.imu_step_s)
        np.testing.assert_allclose(Phi[k], Phi_ref, rtol=0, atol=1e-12)
        np.testing.assert_allclose(Qd[k], Qd_ref, rtol=0, atol=1e-12 * np.abs(Qd_ref).max())


@pytest.mark.parametrize("mechanization, imu", [("local-level", {}), ("wgs84", {}), ("wgs84", GAUSS_MARKOV)],
                         ids=["local-level", "wgs84", "wgs84-gauss-markov"])
def test_position_nees_is_consistent(mechanization, imu):
    runs = 200
    # the paper's VO: the filter's model of it is exact, so this tests the INS and bias models
    # (distance VO enters the filter through a first-order stand-in, tested in test_vo_distance)
    scenario = short_flight(preset="physical", duration_3_s=60.0, **{"sm.interval_s": 50.0, "montecarlo.runs": runs,
                                                                     "ins.mechanization": mechanization,
                                                                     "vo.model": "paper"} | imu)
    assert scenario.imu.bias_mode == "random"
    errors = run_eskf(scenario, np.arange(runs)).position_error_n
    sched = eskf.schedule(scenario)
    time_s = mc.truth_of(scenario).output_time_s
    late = time_s >= 100.0  # the INS starts at the truth, so the prior is conservative at first
    P_inv = np.linalg.inv(sched.P_position[late])
    nees = np.einsum("rti,tij,rtj->rt", errors[:, late], P_inv, errors[:, late])
    # If the filter is consistent, the run-mean NEES at one time is chi2(3 N) / N for
    # N independent runs. The time average of such (correlated) means has a variance no
    # larger than the largest single-time variance, so the two-sided 99 % single-time
    # bounds are (conservative) bounds for the time average too.
    low, high = chi2.ppf([0.005, 0.995], 3 * runs) / runs
    mean_nees = nees.mean()
    assert low < mean_nees < high, (low, mean_nees, high)


@pytest.mark.parametrize("mechanization", MECHANIZATIONS)
def test_bias_is_estimated_and_error_bounded(mechanization):
    runs = 4
    scenario = short_flight(
        duration_3_s=180.0,
        **{"ins.mechanization": mechanization, "imu.gyro_bias_dph": 20.0, "imu.accel_bias_ug": 1000.0,
           "imu.gyro_uniform_white_dph": 0.0, "imu.accel_uniform_white_ug": 0.0, "sm.interval_s": 50.0, "montecarlo.runs": runs}
    )
    result = run_eskf(scenario, np.arange(runs), record_biases=True)
    free = navtrade.evaluate(scenario.with_overrides({"fusion.model": "mems"}))
    horizontal = np.hypot(result.position_error_n[..., 0], result.position_error_n[..., 1])
    assert horizontal.max() < 0.05 * free["max_error_m"]
    assert horizontal.mean() < 0.05 * free["mean_error_m"]

    sched = eskf.schedule(scenario)
    true_g, true_a = 20.0 * DPH, 1000.0 * UG  # fixed mode: every axis, every run
    for est, true, states in ((result.gyro_bias_rps, true_g, eskf.BG), (result.accel_bias_mps2, true_a, eskf.BA)):
        final, sig, prior = est[:, -1], sched.sigma[-1, states], sched.sigma[0, states]
        assert np.all(np.abs(final - true) < 4 * sig)  # consistent with the filter's sigma
        # axes this flight makes observable (gyro x/y, accel z at least; yaw rate vs
        # lateral accel and tilt vs horizontal accel are nearly confounded)
        observed = sig < 0.05 * prior
        assert observed.sum() >= 1
        assert np.all(np.abs(final[:, observed] - true) < 0.15 * true)  # ~3 sigma of 0.05 prior
        # convergence: the estimate moved from the prior (0) to near the truth
        assert np.all(np.abs(est[:, -1, observed] - true) < np.abs(est[:, 0, observed] - true))


def test_same_seed_same_result_and_chunks_do_not_matter():
    scenario = short_flight(preset="physical", duration_3_s=10.0, **{"sm.interval_s": 20.0})
    whole = run_eskf(scenario, np.arange(6)).position_error_n
    again = run_eskf(scenario, np.arange(6)).position_error_n
    split = np.concatenate([run_eskf(scenario, [0, 1]).position_error_n,
                            run_eskf(scenario, [2, 3, 4, 5]).position_error_n])
    alone = run_eskf(scenario, [4]).position_error_n
    assert np.array_equal(whole, again)
    assert np.array_equal(whole, split)
    assert np.array_equal(whole[4:5], alone)
    other = run_eskf(scenario.with_overrides({"montecarlo.seed": 7}), np.arange(6)).position_error_n
    assert not np.array_equal(whole, other)


def test_sm_gate_rejects_outliers():
    scenario = short_flight(
        duration_3_s=180.0,
        **{"sm.interval_s": 10.0, "sm.outlier_probability": 0.2, "sm.outlier_error_m": 2000.0, "montecarlo.runs": 8}
    )
    gated = scenario.with_overrides({"fusion.sm_gate_sigma": 4.0})
    plain = run_eskf(scenario, np.arange(8))
    result = run_eskf(gated, np.arange(8))
    rejected = ~result.sm_accepted
    assert 0.1 < rejected.mean() < 0.3  # about the outlier probability
    assert plain.sm_accepted.all()
    assert navtrade.evaluate(gated)["mean_error_m"] < 0.5 * navtrade.evaluate(scenario)["mean_error_m"]


@pytest.mark.parametrize("mechanization", MECHANIZATIONS)
def test_fixes_in_the_loop_equal_the_same_fixes_drawn(mechanization):
    # the loop stops before each fix and resumes after Python supplied it: handing it the
    # statistical model's own fixes must give the uninterrupted run bit for bit (gate included)
    scenario = short_flight(duration_3_s=20.0, **{
        "ins.mechanization": mechanization, "sm.interval_s": 10.0, "sm.outlier_probability": 0.3,
        "sm.outlier_error_m": 500.0, "fusion.sm_gate_sigma": 4.0})
    truth, runs = mc.truth_of(scenario), np.arange(3)
    drawn = eskf._Errors.draw(scenario, truth, runs).sm_m
    seen = []

    def sm_fixes(fix, sample, predicted_n, C_nb, prior_cov_m2):
        seen.append((predicted_n.shape, C_nb.shape, prior_cov_m2.shape))
        return truth.position_n[sample * truth.step_ratio, :2] + drawn[:, fix]

    plain = run_eskf(scenario, runs, record_biases=True)
    looped = eskf.run(scenario, truth, runs, record_biases=True, sm_fixes=sm_fixes)
    assert seen == [((3, 3), (3, 3, 3), (2, 2))] * drawn.shape[1]
    assert not plain.sm_accepted.all()  # the gate acted
    for field in ("position_error_n", "gyro_bias_rps", "accel_bias_mps2", "vo_drift_mps", "sm_accepted"):
        assert np.array_equal(getattr(plain, field), getattr(looped, field))


def test_evaluate_dispatches_to_eskf():
    scenario = short_flight(**{"montecarlo.runs": 3})
    metrics = navtrade.evaluate(scenario)
    expected = run_eskf(scenario, np.arange(3)).position_error_n
    assert metrics["final_error_m"] == pytest.approx(np.hypot(*expected[:, -1, :2].T).mean())
    assert metrics["mean_error_m"] == pytest.approx(np.hypot(expected[..., 0], expected[..., 1]).mean())


def test_vo_disabled_is_a_vo_period_longer_than_the_flight():
    on = short_flight(**{"sm.interval_s": 20.0, "montecarlo.runs": 8})
    off = on.with_overrides({"vo.enabled": False})
    # the old workaround: the first VO epoch would fall after the flight
    beyond = on.with_overrides({"vo.period_s": on.trajectory.duration_s + 10 * on.trajectory.step_s})
    runs = np.arange(8)
    sched = eskf.schedule(off)
    assert len(sched.K_vo) == 0 and np.all(sched.vo_epoch == -1)  # no VO (nor baro) update in the pass
    e_off, e_beyond, e_on = (run_eskf(s, runs).position_error_n for s in (off, beyond, on))
    # the VO states differ (their Q reads the period) but are never observed and stay uncorrelated
    # with the INS states, so the position solutions are equal to rounding (1e-9 m on ~1e4 m)
    np.testing.assert_allclose(e_off, e_beyond, rtol=0, atol=1e-9)
    # common random numbers (same seed, same IMU draws): the difference is VO alone, and the
    # ESKF without VO drifts on the INS between the 20 s fixes where VO bounds it every second
    horizontal = lambda e: np.linalg.norm(e[..., :2], axis=-1).mean(axis=1)  # noqa: E731  per-run mean
    assert np.all(horizontal(e_off) > horizontal(e_on))


def test_vo_disabled_refuses_the_vo_cascade():
    with pytest.raises(ScenarioError, match=r"^vo.enabled = false: fusion.model = 'vn\+mems\+sm'"):
        short_flight(**{"fusion.model": "vn+mems+sm", "vo.enabled": False})
