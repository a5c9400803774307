"""Sensor error models: statistics within bounds derived from the run count."""

import numpy as np
import pytest

from navtrade.config import SceneMatching, VisualOdometry
from navtrade.sensors import noise, scene_matching, visual_odometry


def test_vo_error_drifts_linearly_with_the_number_of_periods():
    runs = np.arange(2000)
    vo = VisualOdometry(period_s=1.0, error_m=4.0)
    errors = visual_odometry.vo_errors(vo, 100, seed=1, runs=runs)
    k = np.arange(101)
    mean = errors.mean(axis=0)[:, 0]
    se = errors.std(axis=0)[1:, 0] / np.sqrt(len(runs))
    # E[e_k] = eps k / 2; 5 standard errors keeps a false alarm below 1e-6 per point
    assert np.all(np.abs(mean[1:] - 2.0 * k[1:]) < 5 * se)
    # Var[e_k] = k eps^2 / 12: relative sd of a sample variance is sqrt(2 / runs) = 3.2 %
    var = errors.var(axis=0)[:, 0]
    np.testing.assert_allclose(var[10::10], k[10::10] * 16.0 / 12, rtol=5 * np.sqrt(2 / len(runs)))
    assert errors[:, 0].tolist() == [[0.0, 0.0]] * len(runs)


@pytest.mark.parametrize("distribution", ["uniform", "gaussian"])
def test_sm_error_has_the_stated_variance(distribution):
    sm = SceneMatching(interval_s=1.0, accuracy_m=30.0, distribution=distribution)
    idx = scene_matching.fix_indices(sm, 0.1, 10001)
    assert idx[0] == 10 and idx[-1] == 10000
    errors = scene_matching.sm_errors(sm, idx, 10001, seed=3, runs=np.arange(20))
    n = errors.size
    # centred, sigma = a / sqrt(12); bounds of 5 standard errors. The sample variance has
    # relative sd sqrt((kurtosis - 1) / n): kurtosis 3 (Gaussian) gives sqrt(2 / n),
    # 9/5 (uniform) sqrt(0.8 / n) = sqrt(0.4) sqrt(2 / n)
    kurtosis = 3.0 if distribution == "gaussian" else 1.8
    assert abs(errors.mean()) < 5 * (30 / np.sqrt(12)) / np.sqrt(n)
    assert errors.var() == pytest.approx(30**2 / 12, rel=5 * np.sqrt((kurtosis - 1.0) / n))
    if distribution == "uniform":
        assert np.abs(errors).max() <= 15.0


def test_outliers_occur_at_the_stated_rate():
    sm = SceneMatching(interval_s=0.1, accuracy_m=10.0, outlier_probability=0.2, outlier_error_m=1000.0)
    idx = scene_matching.fix_indices(sm, 0.1, 10001)
    errors = scene_matching.sm_errors(sm, idx, 10001, seed=3, runs=np.arange(5))
    share = (np.abs(errors[..., 0]) > 5.0).mean()
    n = errors[..., 0].size
    # an outlier is within +-5 m with probability 1 %: expected share 0.2 * 0.99
    assert share == pytest.approx(0.198, abs=5 * np.sqrt(0.2 * 0.8 / n))


def test_draws_depend_only_on_seed_stream_and_run():
    a = noise.draw(7, "sm", [0, 1, 2, 3], (5,))
    b = noise.draw(7, "sm", [2, 3], (5,))
    np.testing.assert_array_equal(a[2:], b)
    assert not np.array_equal(noise.draw(8, "sm", [0], (5,)), a[:1])
    assert not np.array_equal(noise.draw(7, "vo", [0], (5,)), a[:1])


@pytest.mark.parametrize("indices", [
    np.array([0, 5, 6, 40, 9999]),  # increasing: drawn in place
    np.array([7, 3, 3, 5000]),  # unordered, repeated
    np.array([[1, 3000, -1], [0, 2, 4], [9999, -1, -1]]),  # per run, -1 past the flight (read as 0)
])
def test_draws_at_samples_skip_nothing_they_return(indices):
    # advancing PCG64 over the draws in between gives the stream's own numbers, bit for bit
    # (10 000 samples: few enough fixes that draw_at skips, see noise._ADVANCED_DRAW_COST)
    runs = [4, 0, 9]
    assert indices.shape[-1] * noise._ADVANCED_DRAW_COST < 10_000 * 3
    stream = noise.draw(5, "sm_outlier", runs, (10_000, 3))
    skipped = noise.draw_at(5, "sm_outlier", runs, indices, (10_000, 3), shared=False)
    at = np.broadcast_to(np.maximum(indices, 0), (len(runs), indices.shape[-1]))
    np.testing.assert_array_equal(skipped, np.take_along_axis(stream, at[..., None], axis=1))
    np.testing.assert_array_equal(noise.draw_at(5, "sm_outlier", runs, indices, (10_000, 3)), skipped)


@pytest.mark.parametrize("distribution,outliers", [("uniform", 0.0), ("uniform", 0.3), ("gaussian", 0.3)])
def test_sm_errors_of_one_pass_are_those_of_sweeps(distribution, outliers):
    sm = SceneMatching(interval_s=100.0, accuracy_m=30.0, distribution=distribution,
                       outlier_probability=outliers, outlier_error_m=500.0)
    idx = scene_matching.fix_indices(sm, 0.1, 10001)
    runs = np.arange(3, 7)
    np.testing.assert_array_equal(scene_matching.sm_errors(sm, idx, 10001, 3, runs, shared=False),
                                  scene_matching.sm_errors(sm, idx, 10001, 3, runs))


def test_increment_statistics_are_the_moments_of_the_increment_errors():
    import navtrade
    from navtrade.sensors import imu as imu_model

    # physical preset: fixed bias here, uniform white term and ARW/VRW all non-zero; the
    # in-run Gauss-Markov bias is correlated in time, so not part of these per-sample moments
    imu = navtrade.load_scenario(preset="physical", overrides={
        "imu.bias_mode": "fixed", "imu.gyro_bias_instability_dph": 0.0, "imu.accel_bias_instability_ug": 0.0}).imu
    h, samples = 1.0 / imu.rate_hz, 4000
    stats = imu_model.increment_statistics(imu, h)
    ideal = np.zeros((samples, 3))  # no scale-factor terms here: the errors do not depend on the motion
    gyro, accel = imu_model.increment_errors(imu, ideal, ideal, h, seed=5, runs=np.arange(4))
    n = gyro.size
    for errors, mean, sd, psd in ((gyro, stats.gyro_mean_rad, stats.gyro_sd_rad, stats.gyro_psd),
                                  (accel, stats.accel_mean_mps, stats.accel_sd_mps, stats.accel_psd)):
        # n = 48 000 independent samples: 5 standard errors of the mean and of the variance
        # (the uniform and normal parts have kurtosis <= 3, so sd(var) <= sd^2 sqrt(2 / n))
        assert abs(errors.mean() - mean) < 5 * sd / np.sqrt(n)
        assert abs(errors.var() / sd**2 - 1) < 5 * np.sqrt(2 / n)
        assert psd * h == pytest.approx(sd**2, rel=1e-12)  # the same variance as a density


def test_threaded_draws_equal_each_run_generator_alone():
    """A fill large enough for the draw threads equals each run's generator drawn on its own."""
    runs = [3, 0, 11, 5, 8]
    out = np.empty((len(runs), 3 * noise._THREADED_DRAWS // len(runs)))
    noise.fill(4, "gyro_white", runs, out, kind="normal")
    for i, r in enumerate(runs):
        np.testing.assert_array_equal(out[i], noise.generator(4, "gyro_white", r).standard_normal(out.shape[1]))
