"""Scene-matching fixes: absolute horizontal position = truth + error.

A fix arrives at every multiple of ``interval_s`` (not at t = 0). Its error per
axis is ``accuracy_m * (U - 1/2)`` for ``uniform`` (the paper's form, centred:
sigma = accuracy_m / sqrt(12)) or N(0, (accuracy_m / sqrt(12))^2) for ``gaussian``
(same variance). With probability ``outlier_probability`` a fix is an outlier whose
error is uniform over +-outlier_error_m / 2 instead.

Draws are made for every output sample and picked at the fix samples, so sweeps
over the interval share their random numbers.
"""

import numpy as np

from navtrade.config import SceneMatching
from navtrade.sensors import noise


def fix_indices(sm: SceneMatching, step_s: float, samples: int) -> np.ndarray:
    """Output-sample indices of the fixes (k * interval, k >= 1, inside the flight)."""
    stride = round(sm.interval_s / step_s)
    return np.arange(stride, samples, stride)


def sm_errors(sm: SceneMatching, indices: np.ndarray, samples: int, seed: int, runs: np.ndarray) -> np.ndarray:
    """Horizontal fix errors, m, NED x/y, shape (runs, fixes, 2)."""
    if sm.distribution == "uniform":
        unit = noise.draw(seed, "sm", runs, (samples, 2))[:, indices] - 0.5
    else:
        unit = noise.draw(seed, "sm", runs, (samples, 2), kind="normal")[:, indices] / np.sqrt(12.0)
    errors = sm.accuracy_m * unit
    if sm.outlier_probability > 0:
        draws = noise.draw(seed, "sm_outlier", runs, (samples, 3))[:, indices]
        outlier = draws[..., :1] < sm.outlier_probability
        errors = np.where(outlier, sm.outlier_error_m * (draws[..., 1:] - 0.5), errors)
    return errors


def sm_sigma_m(sm: SceneMatching) -> float:
    """Per-axis 1-sigma of an inlier fix, m."""
    return sm.accuracy_m / np.sqrt(12.0)
