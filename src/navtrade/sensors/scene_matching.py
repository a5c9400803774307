"""Scene-matching fixes: absolute horizontal position = truth + error.

A fix arrives at every multiple of ``interval_s`` (not at t = 0). Its error per
axis is ``accuracy_m * (U - 1/2)`` for ``uniform`` (the paper's form, centred:
sigma = accuracy_m / sqrt(12)) or N(0, (accuracy_m / sqrt(12))^2) for ``gaussian``
(same variance). With probability ``outlier_probability`` a fix is an outlier whose
error is uniform over +-outlier_error_m / 2 instead.

Draws are made for every output sample and picked at the fix samples, so sweeps
over the interval share their random numbers (a single pass may draw the fixes' alone:
the same numbers, :func:`navtrade.sensors.noise.draw_at`).
"""

import numpy as np

from navtrade.config import SceneMatching
from navtrade.sensors import noise


def fix_indices(sm: SceneMatching, step_s: float, samples: int) -> np.ndarray:
    """Output-sample indices of the aligned fixes (k * interval, k >= 1, inside the flight)."""
    stride = round(sm.interval_s / step_s)
    return np.arange(stride, samples, stride)


def first_fix_samples(sm: SceneMatching, step_s: float, seed: int, runs: np.ndarray) -> np.ndarray:
    """Output-sample index of each run's first fix, (runs,): one interval, or uniform in
    (0, interval] for ``phase = "random"``."""
    stride = round(sm.interval_s / step_s)
    if sm.phase == "aligned":
        return np.full(len(runs), stride)
    u = noise.draw(seed, "sm_phase", runs, ())
    return 1 + np.minimum((u * stride).astype(int), stride - 1)


def run_fix_indices(sm: SceneMatching, step_s: float, samples: int, seed: int, runs: np.ndarray) -> np.ndarray:
    """Per-run fix sample indices, (runs, fixes); indices past the flight are set to -1."""
    stride = round(sm.interval_s / step_s)
    first = first_fix_samples(sm, step_s, seed, runs)
    count = max(0, (samples - 1 - int(first.min())) // stride + 1)
    idx = first[:, None] + stride * np.arange(count)
    return np.where(idx < samples, idx, -1)


def sm_errors(
    sm: SceneMatching, indices: np.ndarray, samples: int, seed: int, runs: np.ndarray, shared: bool = True
) -> np.ndarray:
    """Horizontal fix errors, m, NED x/y, shape (runs, fixes, 2).

    ``indices``: fix sample indices shared by all runs (fixes,) or per run (runs, fixes).
    ``shared``: the draws of every sample are kept for other calls (sweeps over the
    interval); False draws only the fixes' where that is cheaper (:func:`noise.draw_at`).
    """
    if sm.distribution == "uniform":
        unit = noise.draw_at(seed, "sm", runs, indices, (samples, 2), shared=shared) - 0.5
    else:
        unit = noise.draw_at(seed, "sm", runs, indices, (samples, 2), "normal", shared) / np.sqrt(12.0)
    errors = sm.accuracy_m * unit
    if sm.outlier_probability > 0:
        draws = noise.draw_at(seed, "sm_outlier", runs, indices, (samples, 3), shared=shared)
        outlier = draws[..., :1] < sm.outlier_probability
        errors = np.where(outlier, sm.outlier_error_m * (draws[..., 1:] - 0.5), errors)
    return errors


def sm_sigma_m(sm: SceneMatching) -> float:
    """Per-axis 1-sigma of an inlier fix, m."""
    return sm.accuracy_m / np.sqrt(12.0)
