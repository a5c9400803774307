"""navtrade: trade studies for low-cost UAV integrated navigation.

Conventions, stated once for the whole package:

Frames
    ``n``  navigation frame, local-level NED: x north, y east, z down (metres).
    ``b``  body frame: x forward, y right, z down.
    ``c``  camera frame, ``m`` map frame (scene matching only).
Names
    ``vec_a`` is a vector expressed in frame ``a`` (``velocity_n``); ``mat_ab`` maps
    frame-``b`` vectors into frame ``a`` (``C_nb``).
Units
    SI (m, s, rad) inside the code; configuration and datasheet values carry their
    unit in their name (``gyro_bias_dph`` deg/h, ``accel_bias_ug`` micro-g,
    ``gyro_arw_dpsh`` deg/sqrt(h), ``accel_vrw_mpsph`` m/s/sqrt(h)); every conversion
    constant lives in :mod:`navtrade.units`.
Shapes
    Monte Carlo arrays are shaped ``(runs, time, ...)``; one truth trajectory is
    shaped ``(time, ...)`` and broadcasts against them.
Randomness
    Only through :func:`navtrade.sensors.noise.stream`, one ``numpy.random.Generator``
    per (noise source, run) from a ``SeedSequence``: a run's numbers depend only on
    the seed and the run index, never on how the runs are split into batches.
"""

import os

__version__ = "0.1.0"

# numba's OpenMP threads otherwise spin after each parallel loop, taking the cores from the
# draw threads and the rest that follows it: 1.4 instead of 2.4 ms of CPU a mems+sm run at a
# load of 3.7 (docs/performance.md). Read when numba first starts its threads; a value the
# user set stays.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

# The public API resolves on first access (PEP 562): ``import navtrade.cli`` must not pay
# for scipy, xarray and the simulation stack before a command needs them (docs/performance.md).
_LAZY = {
    "Scenario": "navtrade.config",
    "load_scenario": "navtrade.config",
    "simulate": "navtrade.experiments.montecarlo",
    "evaluate": "navtrade.experiments.montecarlo",
    "clear_caches": "navtrade._cache",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'navtrade' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(_LAZY))


__all__ = ["Scenario", "load_scenario", "simulate", "evaluate", "clear_caches", "__version__"]
