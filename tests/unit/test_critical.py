"""Critical-value machinery on synthetic curves with known answers."""

import numpy as np
import pytest

from navtrade.analysis import critical

CROSSING_RTOL = 1e-6  # relative, s: brentq's default xtol (2e-12 s) and rounding are far below


def test_direct_crossing_interpolates_the_first_down_crossing():
    x = np.array([10.0, 20.0, 30.0, 40.0, 50.0])
    diff = np.array([-1.0, 2.0, 1.0, -1.0, -3.0])  # first + -> - between 30 and 40
    assert critical.first_down_crossing(x, diff) == pytest.approx(35.0)
    assert critical.first_down_crossing(x, -np.abs(diff)) is None
    # the first of several, a zero counts as down, NaN as neither side, a crossing into the last point
    assert critical.first_down_crossing(x, np.array([1.0, -1.0, 1.0, -1.0, 1.0])) == 15.0
    assert critical.first_down_crossing(x, np.array([1.0, 0.0, 1.0, 1.0, 1.0])) == 20.0
    assert critical.first_down_crossing(x, np.array([1.0, np.nan, 1.0, 1.0, -1.0])) == 45.0


def test_poly4_recovers_a_known_crossing():
    t = np.linspace(10, 250, 25)
    reference = 0.01 * t**2  # grows quadratically (MEMS+SM between fixes)
    candidate = 1.35 * t  # grows linearly (VO drift): equal at t = 135 s
    # a quartic fits the quadratic and linear data exactly: only the root finder's tolerance is left
    assert critical.poly4_crossing(t, reference, candidate) == pytest.approx(135.0, rel=CROSSING_RTOL)
    assert critical.poly4_crossing(t, reference, reference + 1.0) is None


def test_bootstrap_interval_brackets_the_crossing_of_noisy_runs():
    rng = np.random.default_rng(0)
    t = np.linspace(10, 250, 25)
    runs = 200
    reference = 0.01 * t**2 + rng.normal(0, 5, (runs, 25))
    candidate = 1.35 * t + rng.normal(0, 5, (runs, 25))
    data = critical.CrossingData(t, reference, candidate)
    poly, direct = data.crossings()
    boot_poly, boot_direct = critical._bootstrap(data, seed=1, resamples=200)
    for value, boot in ((poly, boot_poly), (direct, boot_direct)):
        low, high = critical._interval(boot)
        assert low <= value <= high
        # per-point noise 5 m / sqrt(200) against a slope difference ~1.35 m/s: width < 5 s;
        # linear interpolation of the direct method across a 10 s cell biases it by < 1 s
        assert low - 1.0 < 135.0 < high + 1.0 and high - low < 5.0


def test_accuracy_root_finding_inverts_a_monotone_curve():
    curve = lambda a: 5.0 + 0.02 * a**1.5  # noqa: E731 - a known increasing curve
    value = critical._solve_accuracy(curve, 30.0, upper_m=10_000)
    assert value == pytest.approx((25.0 / 0.02) ** (2 / 3), rel=1e-4)
    assert critical._solve_accuracy(curve, 4.0, upper_m=10_000) is None  # below the floor
    assert critical._solve_accuracy(curve, 1e9, upper_m=10_000) is None  # beyond the bracket


def test_critical_time_says_to_trust_direct_where_the_methods_disagree():
    from navtrade.cli import _trust_direct

    far = [critical.Critical({"imu.grade": 100}, "poly4", 150.0, None, None), critical.Critical({"imu.grade": 100}, "direct", 120.0, None, None)]
    near = [critical.Critical({"imu.grade": 150}, "poly4", 137.0, None, None), critical.Critical({"imu.grade": 150}, "direct", 126.0, None, None)]
    _trust_direct(far + near, json_=True)
    assert "trust direct" in far[0].extra["note"] and "25%" in far[1].extra["note"]  # 30 s of 120 s
    assert "note" not in near[0].extra and "note" not in near[1].extra  # 11 s of 126 s: within 10 %


def test_a_critical_figure_with_nothing_found_says_so_without_a_legend_warning():
    import warnings

    import matplotlib

    matplotlib.use("Agg")
    from navtrade import plots

    rows = [{"sm.accuracy_m": 10.0, "method": "direct", "engine": "mc", "critical_time_s": None,
             "mc_critical_time_s": None, "ci_low": None, "ci_high": None}]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # matplotlib warns on stderr for a legend of nothing
        fig = plots.critical_time(rows)
    assert fig.axes[0].get_legend() is None
    assert any("range searched" in t.get_text() for t in fig.axes[0].texts)
