"""Visual odometry position with accumulating error, and barometric altitude.

VO gives a horizontal position every ``period_s``; each solution adds
``error_m * U`` per axis (U ~ uniform[0, 1), the paper's rand) to the error of the
one before, in the navigation frame: e_k = sum_{j<=k} error_m U_j. Its mean grows
linearly (error_m / 2 per period, the paper's "linear divergence"), its spread as
a random walk (error_m / sqrt(12) per sqrt(period)). The barometer gives the
altitude with white N(0, noise_m^2) error at the same epochs.
"""

import numpy as np

from navtrade.config import Baro, VisualOdometry
from navtrade.sensors import noise


def vo_errors(vo: VisualOdometry, periods: int, seed: int, runs: np.ndarray) -> np.ndarray:
    """Horizontal VO position errors at epochs 0..periods, m, NED x/y, (runs, periods + 1, 2)."""
    out = np.zeros((len(runs), periods + 1, 2))
    if vo.error_m:
        steps = vo.error_m * noise.draw(seed, "vo", runs, (periods, 2))
        np.cumsum(steps, axis=1, out=out[:, 1:])
    return out


def baro_errors(baro: Baro, periods: int, seed: int, runs: np.ndarray) -> np.ndarray:
    """Altitude errors (down axis), m, (runs, periods + 1)."""
    if not baro.noise_m:
        return np.zeros((len(runs), periods + 1))
    return baro.noise_m * noise.draw(seed, "baro", runs, (periods + 1,), kind="normal")
