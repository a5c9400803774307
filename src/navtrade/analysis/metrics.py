"""Error metrics, accumulated per run so that a sweep never keeps (runs, time) arrays.

Definitions (horizontal error e = (e_x, e_y), NED, m):

mean_error_m    mean over runs and output samples of |e|
mean_error_x_m  mean of |e_x| (and y)
rms_error_m     sqrt of the mean of |e|^2
std_error_m     standard deviation across runs of each run's time-mean |e| (ddof 1)
max_error_m     largest |e| of any run at any time
final_error_m   mean over runs of |e| at the last sample
se_*            standard error of the corresponding mean across runs
"""

from dataclasses import dataclass

import numpy as np

from navtrade.choices import METRICS, STANDARD_ERRORS


@dataclass
class RunStats:
    """Per-run time statistics, each ndarray of shape (runs,)."""

    mean_norm: np.ndarray
    mean_abs_x: np.ndarray
    mean_abs_y: np.ndarray
    mean_sq: np.ndarray
    max_norm: np.ndarray
    final_norm: np.ndarray

    @classmethod
    def from_errors(cls, errors_n: np.ndarray) -> "RunStats":
        """From position errors of shape (runs, samples, >=2), m (one compiled pass,
        :mod:`navtrade.analysis._metrics_kernel`)."""
        from navtrade.analysis import _metrics_kernel  # numba loads on first use, not at import

        if errors_n.shape[1] == 0:
            raise ValueError("errors_n has no samples: the statistics need at least one")
        return cls.from_array(_metrics_kernel.run_stats(errors_n))

    @classmethod
    def from_array(cls, stats: np.ndarray) -> "RunStats":
        """From the compiled statistics (runs, 6), a column per field in order."""
        return cls(*(np.ascontiguousarray(column) for column in stats.T))

    @classmethod
    def concat(cls, parts: list["RunStats"]) -> "RunStats":
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in cls.__dataclass_fields__))


def _se(values: np.ndarray) -> float:
    return float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else float("nan")


def summarize(stats: RunStats) -> dict[str, float]:
    """The metrics and their Monte Carlo standard errors."""
    runs = len(stats.mean_norm)
    rms = float(np.sqrt(stats.mean_sq.mean()))
    return {
        "mean_error_m": float(stats.mean_norm.mean()),
        "mean_error_x_m": float(stats.mean_abs_x.mean()),
        "mean_error_y_m": float(stats.mean_abs_y.mean()),
        "std_error_m": float(stats.mean_norm.std(ddof=1)) if runs > 1 else 0.0,
        "rms_error_m": rms,
        "max_error_m": float(stats.max_norm.max()),
        "final_error_m": float(stats.final_norm.mean()),
        "se_mean_error_m": _se(stats.mean_norm),
        "se_mean_error_x_m": _se(stats.mean_abs_x),
        "se_mean_error_y_m": _se(stats.mean_abs_y),
        # delta method: se(sqrt(m)) = se(m) / (2 sqrt(m))
        "se_rms_error_m": _se(stats.mean_sq) / (2 * rms) if rms > 0 else 0.0,
    }
