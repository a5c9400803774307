"""Per-run statistics: the compiled pass equals numpy's formulation bit for bit."""

import numpy as np
import pytest

from navtrade.analysis.metrics import RunStats


def _numpy_stats(errors_n):
    """The statistics in numpy (one pass per statistic): the kernel's oracle."""
    x, y = errors_n[..., 0], errors_n[..., 1]
    square = x * x + y * y
    norm = np.sqrt(square)
    return (norm.mean(axis=1), np.abs(x).mean(axis=1), np.abs(y).mean(axis=1), square.mean(axis=1),
            norm.max(axis=1), norm[:, -1])


# sample counts across numpy's pairwise-summation branches (< 8, <= 128, halved above) and the paper's 10001
@pytest.mark.parametrize("samples", [1, 7, 8, 129, 1000, 10_001])
def test_run_stats_equal_numpy_bit_for_bit(samples):
    rng = np.random.default_rng(samples)
    errors_n = rng.normal(size=(9, samples, 3)) * 10.0 ** rng.uniform(-2, 4, size=(9, samples, 3))
    stats = RunStats.from_errors(errors_n)
    for name, expected in zip(RunStats.__dataclass_fields__, _numpy_stats(errors_n)):
        # the same pairwise sums in the same order: exact
        np.testing.assert_array_equal(getattr(stats, name), expected, err_msg=name)


# the first sample, one inside the 8-wide maxima, one in the tail after them
@pytest.mark.parametrize("sample", [0, 20, 49])
def test_a_nan_error_makes_its_run_statistics_nan(sample):
    errors_n = np.ones((3, 50, 3))
    errors_n[1, sample, 0] = np.nan
    errors_n[2, sample, 1] = np.inf
    stats = RunStats.from_errors(errors_n)
    assert np.isnan(stats.mean_norm[1]) and np.isnan(stats.max_norm[1])
    assert stats.max_norm[2] == np.inf and stats.mean_norm[2] == np.inf  # inf is a value, not a NaN
    assert stats.mean_norm[0] == stats.max_norm[0] == np.sqrt(2.0)


def test_envelope_equals_numpy_bit_for_bit(monkeypatch):
    """The compiled per-time pass (montecarlo._Envelope) against its numpy formulation, over
    chunks of unequal size and a quantile store that fills up part-way through a chunk."""
    from navtrade.experiments import montecarlo as mc

    rng = np.random.default_rng(3)
    chunks = [rng.normal(size=(runs, 1001, 3)) * 10.0 ** rng.uniform(-2, 4, size=(runs, 1001, 3)) for runs in (7, 5, 9)]
    monkeypatch.setattr(mc, "ENVELOPE_BYTES", 4 * 1001 * 10)  # room for 10 of the 21 runs
    envelope = mc._Envelope(1001, 21)
    horizontal_sum, abs_sum = np.zeros(1001), np.zeros((1001, 3))
    for errors_n in chunks:
        envelope.add(errors_n)
        horizontal_sum += np.sqrt(errors_n[..., 0] ** 2 + errors_n[..., 1] ** 2).sum(axis=0)
        abs_sum += np.abs(errors_n).sum(axis=0)
    kept = np.sqrt((np.concatenate(chunks)[:10, :, :2] ** 2).sum(axis=2)).astype(np.float32)
    # the same operations in the same order: exact
    np.testing.assert_array_equal(envelope.sum_m, horizontal_sum)
    np.testing.assert_array_equal(envelope.abs_sum_n, abs_sum)
    assert envelope.count == 21 and envelope.kept_runs == 10
    np.testing.assert_array_equal(envelope.quantiles(), np.quantile(kept.T, mc.ENVELOPE_QUANTILES, axis=1))


@pytest.mark.parametrize("runs", [1, 2, 3, 21, 838])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_sorted_quantiles_equal_numpy_bit_for_bit(runs, dtype):
    """The envelope's quantiles of sorted rows (two order statistics each) against
    ``np.quantile`` of the unsorted rows: ties, infinities, a NaN, the ends q = 0 and 1."""
    from navtrade.experiments import montecarlo as mc

    rng = np.random.default_rng(runs)
    rows = (rng.random((40, runs)) * 100).astype(dtype)
    rows[3, : runs // 2 + 1] = 7.0
    rows[5, 0] = np.nan
    rows[6, -1] = np.inf
    rows[7, 0] = -np.inf
    for probabilities in (mc.ENVELOPE_QUANTILES, (0.0, 0.25, 0.999, 1.0)):
        with np.errstate(invalid="ignore"):  # inf - inf in both interpolations
            expected = np.quantile(rows, probabilities, axis=1)
            got = mc.sorted_quantiles(np.sort(rows, axis=1), probabilities)
        assert got.dtype == expected.dtype
        np.testing.assert_array_equal(got, expected)
