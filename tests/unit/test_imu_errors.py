"""Datasheet IMU errors: Gauss-Markov in-run bias, scale factor, misalignment."""

import numpy as np
import pytest

import navtrade
from navtrade.analysis import lincov
from navtrade.config import Imu, ScenarioError
from navtrade.experiments import montecarlo
from navtrade.sensors import imu as imu_model
from navtrade.units import DPH, UG

ROUNDING = 1e-12  # relative: a three-term sum of float64 products


def _autocorrelation(g: np.ndarray, lag: int) -> float:
    """Ratio estimator sum g[k] g[k+lag] / sum g[k]^2 over runs, time origins and axes (mean is 0)."""
    return float((g[:, :-lag] * g[:, lag:]).sum() / (g[:, :-lag] ** 2).sum())


def test_gauss_markov_autocorrelation_is_exp_minus_tau_over_t():
    T, h, samples, runs = 2.0, 0.1, 4000, np.arange(400)
    g = imu_model.gauss_markov(3.0, T, h, samples, seed=5, stream="gyro_bias_gm", runs=runs)
    # Bartlett: an AR(1) (a = exp(-h/T)) estimator over n = runs * samples * 3 = 4.8e6 products has
    # sd 0.0013 / 0.0016 / 0.0019 at lags T/2, T, 2T: 5 % of exp(-tau/T) is 23 / 11 / 3.5 sd there
    for tau in (0.5 * T, T, 2 * T):
        assert _autocorrelation(g, round(tau / h)) == pytest.approx(np.exp(-tau / T), rel=0.05)
    # stationary from the first sample: variance sigma^2 at k = 0 and at the end (1200 draws each,
    # relative sd of a sample variance sqrt(2 / 1200) = 4 %: 5 sd)
    for k in (0, samples - 1):
        assert g[:, k].var() == pytest.approx(9.0, rel=5 * np.sqrt(2 / g[:, k].size))


def test_gauss_markov_bias_enters_the_increments_in_every_bias_mode():
    imu = Imu(grade=0.0, gyro_bias_instability_dph=4.0, gyro_bias_correlation_s=5.0,
              accel_bias_instability_ug=30.0, accel_bias_correlation_s=8.0)
    ideal = np.zeros((3000, 3))
    gyro, accel = imu_model.increment_errors(imu, ideal, ideal, 0.1, seed=2, runs=np.arange(200))
    # increment error g h. A sample variance of n = 600 000 AR(1) draws has relative sd
    # sqrt(2 / n * (1 + a^2) / (1 - a^2)) ~ sqrt(4 T / (n h)): 1.8 % / 2.3 % of the variance,
    # 0.9 % / 1.2 % of the sd (T = 5 s / 8 s); 10 % is 8 sd or more
    assert (gyro / 0.1).std() == pytest.approx(4.0 * DPH, rel=0.1)
    assert (accel / 0.1).std() == pytest.approx(30.0 * UG, rel=0.1)


def test_scale_factor_and_misalignment_give_the_analytic_increment_errors():
    s_g, m_g, s_a, m_a = 500.0, 2.0, 300.0, 0.5
    imu = Imu(grade=0.0, gyro_scale_factor_ppm=s_g, gyro_misalignment_mrad=m_g,
              accel_scale_factor_ppm=s_a, accel_misalignment_mrad=m_a)
    rng = np.random.default_rng(0)
    dtheta, dv = rng.normal(0, 1e-2, (50, 3)), rng.normal(0, 1.0, (50, 3))
    gyro, accel = imu_model.increment_errors(imu, dtheta, dv, 0.1, seed=1, runs=np.arange(2))
    # fixed mode: error_i = s d_i + m sum_{j != i} d_j, identical in every run
    for error, d, s, m in ((gyro, dtheta, s_g * 1e-6, m_g * 1e-3), (accel, dv, s_a * 1e-6, m_a * 1e-3)):
        expected = s * d + m * (d.sum(axis=1, keepdims=True) - d)
        np.testing.assert_allclose(error, np.broadcast_to(expected, error.shape), rtol=ROUNDING)


def test_random_mode_draws_scale_and_misalignment_per_run_with_the_datasheet_sigma():
    imu = Imu(grade=0.0, bias_mode="random", gyro_scale_factor_ppm=800.0, gyro_misalignment_mrad=3.0)
    runs = np.arange(2000)
    basis = np.eye(3)  # one unit increment per axis: the errors are the columns of E
    gyro, accel = imu_model.increment_errors(imu, basis, basis, 0.1, seed=4, runs=runs)
    E = np.swapaxes(gyro, 1, 2)  # (runs, i, j) = E_ij
    diag, off = E[:, [0, 1, 2], [0, 1, 2]], E[:, ~np.eye(3, dtype=bool)]
    # sample sd of n normal draws: relative sd 1 / sqrt(2 n) (0.9 % / 0.6 %); 5 sd
    assert diag.std() == pytest.approx(800e-6, rel=5 / np.sqrt(2 * diag.size))
    assert off.std() == pytest.approx(3e-3, rel=5 / np.sqrt(2 * off.size))
    assert not accel.any()


def test_paper_terms_do_not_depend_on_the_ideal_increments(paper):
    runs = np.arange(3)
    zero = np.zeros((100, 3))
    big = np.full((100, 3), 5.0)
    a = imu_model.increment_errors(paper.imu, zero, zero, 0.1, paper.montecarlo.seed, runs)
    b = imu_model.increment_errors(paper.imu, big, big, 0.1, paper.montecarlo.seed, runs)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_fixed_bias_mode_with_gauss_markov_runs_differ():
    scenario = navtrade.load_scenario(overrides={
        "imu.grade": 0.0, "imu.gyro_bias_instability_dph": 50.0, "imu.gyro_bias_correlation_s": 100.0,
        "fusion.model": "mems", "montecarlo.runs": 2,
    })
    errors = montecarlo.ins_position_errors(scenario, np.arange(2))
    assert np.abs(errors[0, -1] - errors[1, -1]).max() > 1.0  # metres apart after 1000 s


@pytest.mark.parametrize("preset", list(imu_model.IMU_PRESETS))
def test_presets_carry_every_datasheet_term(preset):
    terms = imu_model.resolve_terms(Imu(preset=preset))
    assert set(terms.datasheet_only) == {
        "gyro_scale_factor_ppm", "accel_scale_factor_ppm", "gyro_misalignment_mrad", "accel_misalignment_mrad",
        "gyro_bias_instability_dph", "accel_bias_instability_ug",
    }
    assert terms.gyro_bias_correlation_s > 0 and terms.accel_bias_correlation_s > 0


@pytest.mark.parametrize(
    ("overrides", "fragment"),
    [
        ({"imu.gyro_bias_correlation_s": -5.0}, "imu.gyro_bias_correlation_s = -5.0"),
        ({"imu.accel_bias_correlation_s": 0.0}, "imu.accel_bias_correlation_s = 0.0"),
        ({"imu.gyro_bias_instability_dph": 1.0}, "imu.gyro_bias_correlation_s is unset"),
        ({"imu.accel_bias_instability_ug": -1.0}, "imu.accel_bias_instability_ug = -1.0"),
        ({"imu.gyro_scale_factor_ppm": -3.0}, "imu.gyro_scale_factor_ppm = -3.0"),
        ({"imu.accel_misalignment_mrad": 1e4}, "imu.accel_misalignment_mrad = 10000.0"),
    ],
)
def test_bad_datasheet_terms_are_refused_in_one_line(overrides, fragment):
    with pytest.raises(ScenarioError) as err:
        navtrade.load_scenario(overrides=overrides)
    assert fragment in str(err.value) and "\n" not in str(err.value)


def test_lincov_refuses_the_datasheet_terms_in_one_line():
    scenario = navtrade.load_scenario(overrides={"imu.gyro_scale_factor_ppm": 100.0, "fusion.model": "mems"})
    with pytest.raises(ScenarioError) as err:
        lincov.evaluate(scenario)
    assert str(err.value).startswith("imu.gyro_scale_factor_ppm = 100.0: lincov") and "\n" not in str(err.value)


def test_errors_drawn_in_the_loop_equal_the_model_on_numpy_draws():
    """The compiled loop draws each source from its run's generator (numpy's PCG64 through
    its C functions, numba's port of numpy's ziggurat) a block of steps at a time: the
    errors equal the model's formula on ``Generator.random`` / ``standard_normal`` draws of
    the same generators, bit for bit, over several blocks and a partial last one."""
    from navtrade.sensors import _imu_kernel, noise

    imu = Imu(grade=0.0, gyro_bias_dph=3.0, gyro_uniform_white_dph=2.0, gyro_arw_dpsh=0.5, gyro_bias_instability_dph=4.0,
              gyro_bias_correlation_s=5.0, accel_uniform_white_ug=40.0, accel_vrw_mpsph=0.2,
              accel_bias_instability_ug=30.0, accel_bias_correlation_s=8.0)
    h, steps, runs = 0.01, 3 * _imu_kernel.BLOCK_STEPS + 17, np.array([4, 0, 9])
    ideal = np.zeros((steps, 3))
    model = imu_model.error_model(imu, h, seed=6, runs=runs)
    measured = model.materialize(ideal, ideal)
    for t, stream in enumerate(("gyro", "accel")):
        (w_h, n_sqrt_h, a, drive, sigma, h_), slots = model.coef[t], model.slots[t]
        for i, r in enumerate(runs):
            uniform = noise.generator(6, f"{stream}_uniform", r).random((steps, 3))
            white = noise.generator(6, f"{stream}_white", r).standard_normal((steps, 3))
            drive_draws = noise.generator(6, f"{stream}_bias_gm", r).standard_normal((steps, 3))
            expected = np.empty((steps, 3))
            g = sigma * drive_draws[0]
            for k in range(steps):
                g = g if k == 0 else a * g + drive * drive_draws[k]
                expected[k] = model.bias_step[i, t] + w_h * uniform[k] + n_sqrt_h * white[k] + h_ * g
            assert (slots >= 0).all()
            np.testing.assert_array_equal(measured[t][i], expected)


def test_kernel_args_hold_their_generators():
    """The addresses of a kernel tuple stay valid once its error model is gone: the address
    array's buffer holds the generators (freed generators would make the loop read freed
    memory: other numbers, or a crash)."""
    import gc

    from navtrade.sensors import _imu_kernel

    imu = Imu(grade=0.0, gyro_uniform_white_dph=2.0, gyro_arw_dpsh=0.5, accel_uniform_white_ug=40.0)
    ideal = np.zeros((1, 2 * _imu_kernel.BLOCK_STEPS, 3))
    expected = imu_model.error_model(imu, 0.01, seed=2, runs=np.arange(3)).materialize(ideal, ideal)
    args = imu_model.error_model(imu, 0.01, seed=2, runs=np.arange(3)).kernel_args()
    gc.collect()
    for got, want in zip(_imu_kernel.materialize(args, ideal, ideal), expected):
        np.testing.assert_array_equal(got, want)
