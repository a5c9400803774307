"""Kalman filters: covariance properties, consistency, and error-free fixes."""

import numpy as np
import pytest

from navtrade.experiments import montecarlo as mc
from navtrade.fusion import kalman
from navtrade.fusion.linear import AxisFilter, filtered, gain_sequence
from navtrade.fusion.models import mems_sm_filter, sm_stage_filter, vo_filter

EXPM_RTOL = 1e-10  # relative (Phi entries are O(1)): scipy expm is accurate to ~1e-15
# the compiled recursions against their numpy formulation: a few hundred epochs of O(1e-16)
# roundings each (numpy's matmul may fuse multiply-adds where the loops do not)
KERNEL_RTOL = 1e-12


def _numpy_gains(spec, step_s, stride, epochs):
    """The gain recursion in numpy (kalman.predict / correct): the kernel's oracle."""
    Phi, Qd = kalman.van_loan(*spec.continuous(), stride * step_s)
    H, R, P = np.eye(1, spec.order), np.array([[spec.r_m2]]), np.diag(spec.p0).astype(float)
    rows = []
    for _ in range(epochs):
        P = kalman.predict(P, Phi, Qd)
        K, P_post, S = kalman.correct(P, H, R)
        rows.append((K[:, 0], S[0, 0], P, P_post))
        P = P_post
    return [np.array(column) for column in zip(*rows)]


def _numpy_filtered(seq, errors, fix_errors, first_sample=None, gate_sigma=None, observe=None):
    """``errors - estimate`` one epoch at a time in numpy: the kernel's oracle (the axes
    beyond the fixes' unfiltered)."""
    runs, samples, _ = errors.shape
    axes = fix_errors.shape[2]
    stride = len(seq.extrapolation)
    start = np.full(runs, stride) if first_sample is None else first_sample
    x = np.zeros((runs, axes, seq.Phi.shape[0]))
    out = errors.copy()
    for j in range(fix_errors.shape[1]):
        at = errors[np.arange(runs), np.minimum(start + j * stride, samples - 1), :axes]
        x = x @ seq.Phi.T
        fix = fix_errors[:, j] if observe is None else observe(j, at - x[..., 0])
        innovation = at - fix - x[..., 0]
        used = np.isfinite(innovation)
        if gate_sigma is not None:
            used &= np.abs(innovation) <= gate_sigma * np.sqrt(seq.innovation_var[j])
        x = x + np.where(used, innovation, 0.0)[..., None] * seq.gains[j]
        for r in range(runs):
            span = np.arange(start[r] + j * stride, min(start[r] + (j + 1) * stride, samples))
            out[r, span, :axes] -= np.einsum("ik,ak->ia", seq.extrapolation[: len(span)], x[r])
    return out


@pytest.mark.parametrize("spec", [AxisFilter(2, 0.5, 4.0, (9.0, 1.0)), AxisFilter(1, 3.0, 200.0, (100.0,))],
                         ids=["order2", "order1"])
def test_compiled_gains_match_the_numpy_recursion(spec):
    seq = gain_sequence(spec, 0.1, 17, 300)
    Phi, Qd = spec.discrete(1.7)
    np.testing.assert_allclose(Phi, kalman.van_loan(*spec.continuous(), 1.7)[0], rtol=EXPM_RTOL, atol=EXPM_RTOL)
    np.testing.assert_allclose(Qd, kalman.van_loan(*spec.continuous(), 1.7)[1], rtol=EXPM_RTOL)
    for compiled, oracle in zip((seq.gains, seq.innovation_var, seq.P_prior, seq.P_post), _numpy_gains(spec, 0.1, 17, 300)):
        np.testing.assert_allclose(compiled, oracle, rtol=KERNEL_RTOL, atol=KERNEL_RTOL * np.abs(oracle).max())


@pytest.mark.parametrize("case", ["aligned", "per-run first epochs", "gate", "observe"])
@pytest.mark.parametrize("spec", [AxisFilter(2, 0.5, 4.0, (9.0, 1.0)), AxisFilter(1, 3.0, 200.0, (100.0,))],
                         ids=["order2", "order1"])
def test_compiled_filter_matches_the_numpy_recursion(spec, case):
    rng = np.random.default_rng(5)
    runs, stride, epochs = 6, 17, 40
    samples = epochs * stride + 1  # the last span ends inside the flight; later first epochs past it
    seq = gain_sequence(spec, 0.1, stride, epochs)
    errors = np.cumsum(rng.normal(size=(runs, samples, 3)), axis=1)
    first = rng.integers(1, stride + 1, size=runs) if case == "per-run first epochs" else None
    fix_errors = 3.0 * rng.normal(size=(runs, epochs, 2))  # two axes filtered, the third copied
    gate = 1.0 if case == "gate" else None
    observe = None
    if case == "observe":  # fixes that depend on the prediction; NaN: no fix at some epochs
        def observe(j, predicted):
            return np.where(np.abs(predicted) < 4.0, 0.1 * predicted, np.nan)
    expected = _numpy_filtered(seq, errors, fix_errors, first, gate, observe)
    out = filtered(seq, errors, fix_errors.copy(), gate, first, observe)
    np.testing.assert_allclose(out, expected, rtol=0, atol=KERNEL_RTOL * np.abs(errors).max())
    np.testing.assert_array_equal(out[..., 2], errors[..., 2])
    if case == "gate":
        assert (np.abs(out - errors) < 1e-9).any() and (np.abs(out - errors) > 1e-3).any()  # some rejected, some not


def _assert_spd(P):
    # symmetric by construction (kalman.predict / correct symmetrize): only definiteness can fail
    assert np.linalg.eigvalsh(P).min() > 0


@pytest.mark.parametrize("interval_s", [0.1, 10.0, 100.0, 1000.0])
@pytest.mark.parametrize("accuracy_m", [0.1, 50.0, 10_000.0])
def test_covariances_stay_symmetric_positive_definite(paper, interval_s, accuracy_m):
    scenario = paper.with_overrides({"sm.interval_s": interval_s, "sm.accuracy_m": accuracy_m})
    epochs = max(1, round(1000.0 / interval_s))
    stride = round(interval_s / 0.1)
    sm, fusion = scenario.sm, scenario.fusion
    for spec in (mems_sm_filter(sm, fusion), sm_stage_filter(sm, fusion), vo_filter(fusion, scenario.vo.error_m)):
        seq = gain_sequence(spec, 0.1, stride, epochs)
        _assert_spd(seq.P_prior)
        _assert_spd(seq.P_post)


def test_van_loan_matches_closed_form_white_acceleration():
    q, dt = 0.3, 2.0
    Phi, Qd = kalman.van_loan(np.array([[0.0, 1.0], [0.0, 0.0]]), np.diag([0.0, q]), dt)
    # scipy's expm against the closed form: rounding only (~1e-15 relative)
    np.testing.assert_allclose(Phi, [[1.0, dt], [0.0, 1.0]], atol=EXPM_RTOL)
    np.testing.assert_allclose(Qd, q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]]), rtol=EXPM_RTOL)


def test_normalized_errors_match_the_filter_covariance():
    """Data drawn from the filter's own model: position NEES averages to 1 at every epoch."""
    spec = AxisFilter(2, q=0.5, r_m2=4.0, p0=(9.0, 1.0))
    stride, epochs, runs = 10, 60, 4000
    seq = gain_sequence(spec, 0.1, stride, epochs)
    Phi, Qd = kalman.van_loan(*spec.continuous(), stride * 0.1)
    rng = np.random.default_rng(11)
    x = rng.multivariate_normal([0, 0], np.diag(spec.p0), size=runs)
    truth = np.empty((runs, epochs))
    for j in range(epochs):
        x = x @ Phi.T + rng.multivariate_normal([0, 0], Qd, size=runs)
        truth[:, j] = x[:, 0]
    z = truth + rng.normal(0, 2.0, size=truth.shape)
    errors = np.zeros((runs, (epochs + 1) * stride, 1))
    errors[:, stride::stride, 0] = truth
    # z = error - fix error = truth + noise
    residual = filtered(seq, errors, (truth - z)[..., None])[:, stride::stride, 0]
    nees = residual**2 / seq.P_post[:, 0, 0]
    # mean of `runs` chi2(1) has sd sqrt(2 / runs) = 0.022; 5 sd per epoch
    assert np.all(np.abs(nees.mean(axis=0) - 1.0) < 5 * np.sqrt(2 / runs))


@pytest.mark.parametrize("model", ["mems+sm", "vn+mems+sm"])
def test_error_free_fixes_pull_the_error_to_the_fix_error(paper, model):
    scenario = paper.with_overrides(
        {"fusion.model": model, "sm.accuracy_m": 0.0, "sm.interval_s": 10.0, "montecarlo.runs": 2}
    )
    runs = np.arange(2)
    ins_errors = mc.ins_position_errors(scenario, runs)
    fused = mc.position_errors(scenario, runs)
    fix = np.arange(100, 10001, 100)
    # R is only the 1e-12 m^2 floor, so the gain on position is 1 - 1e-9 relative
    assert np.abs(fused[:, fix, :2]).max() < 1e-3
    assert np.abs(ins_errors[:, fix, :2]).max() > 100.0


def test_fix_error_passes_through_when_the_filter_trusts_fixes(paper):
    """Filter 2 of the cascade (q = 1e4) nearly resets to each fix: error at a fix ~ fix error."""
    scenario = paper.with_overrides({"fusion.model": "vn+mems+sm", "sm.interval_s": 100.0, "montecarlo.runs": 3})
    runs = np.arange(3)
    fused = mc.position_errors(scenario, runs)
    from navtrade.sensors import scene_matching

    idx = scene_matching.fix_indices(scenario.sm, 0.1, 10001)
    fix_errors = scene_matching.sm_errors(scenario.sm, idx, 10001, scenario.montecarlo.seed, runs)
    # K = P/(P+R) with P >= q T = 1e6 m^2 and R = 208 m^2: K > 0.9998, residual < 0.1 m + lag
    np.testing.assert_allclose(fused[:, idx, :2], fix_errors, atol=0.5)


def test_random_fix_phase_spreads_first_fixes_and_keeps_fix_errors(paper):
    scenario = paper.with_overrides(
        {"fusion.model": "mems+sm", "sm.accuracy_m": 0.0, "sm.interval_s": 50.0, "sm.phase": "random", "montecarlo.runs": 200}
    )
    runs = np.arange(200)
    from navtrade.sensors import scene_matching

    first = scene_matching.first_fix_samples(scenario.sm, 0.1, scenario.montecarlo.seed, runs)
    assert first.min() >= 1 and first.max() <= 500
    # uniform on 1..500: mean 250.5, sd 144 / sqrt(200) = 10 samples; 5 sd
    assert abs(first.mean() - 250.5) < 50
    fused = mc.position_errors(scenario, runs)
    fixes = scene_matching.run_fix_indices(scenario.sm, 0.1, 10001, scenario.montecarlo.seed, runs)
    at_fix = np.take_along_axis(fused[..., :2], np.maximum(fixes, 0)[..., None], axis=1)[fixes >= 0]
    # error-free fixes: the filter output equals the truth at every run's own fix epochs
    assert np.abs(at_fix).max() < 1e-3
    before = np.arange(10001)[None, :] < first[:, None]
    ins = mc.ins_position_errors(scenario, runs)
    np.testing.assert_array_equal(fused[..., :2][before], ins[..., :2][before])


@pytest.mark.parametrize("overrides", [
    {"fusion.model": "mems+sm"},
    {"fusion.model": "mems+sm", "sm.phase": "random", "fusion.sm_gate_sigma": 3.0, "sm.outlier_probability": 0.3},
    {"fusion.model": "vn+mems+sm", "sm.interval_s": 7.3},
    {"fusion.model": "vn+mems+sm", "sm.interval_s": 2000.0},  # no fix inside the flight
    {"fusion.model": "mems"},
])
def test_statistics_without_the_errors_are_those_of_the_errors(paper, overrides):
    """The fused pass (the SM filter and the statistics of a run in one compiled loop, the
    errors never formed) gives the statistics of the errors that the filter writes, bit for bit."""
    from navtrade.analysis.metrics import RunStats

    scenario = paper.with_overrides(overrides | {"montecarlo.runs": 7})
    runs = np.arange(3, 10)
    fused, formed = mc.chunk_stats(scenario, runs), RunStats.from_errors(mc.position_errors(scenario, runs))
    for field in RunStats.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(fused, field), getattr(formed, field))
