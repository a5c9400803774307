"""Inverse critical values: the longest SM interval, the worst IMU grade, that meet a target.

``critical accuracy`` asks "how good must the matcher be for this interval"; these ask
the design question the other way round: for a target mean error, how long may the
fixes be apart (``sm.interval_s``), how poor may the IMU be (``imu.grade``)?

The error e(x) of the swept key x is evaluated on a grid; the answer is the largest x
that still meets the target before the *first* grid point that misses it, refined by
bisection inside that grid cell down to a resolution (the simulation step for an
interval). It is a value the model was evaluated at, never an interpolation. Where
e(x) is not non-decreasing on the grid (fixes aligned with the turns make the mean
error lumpy in the interval) the result says so, and names the grid points beyond the
first crossing that meet the target again: the first crossing is still the answer,
because a design whose neighbours on both sides fail is not a design margin.

Intervals follow :func:`navtrade.analysis.critical.critical_accuracy`: the crossings
of ``mean +- 1.96 se`` (Monte Carlo), none for ``lincov``; ``both`` gives the lincov
value with the Monte Carlo interval and value beside it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from navtrade.analysis.critical import Critical, error_curves
from navtrade.config import Scenario, ScenarioError
from navtrade.experiments.engines import ENGINES, metrics_of

MONOTONE_RTOL = 1e-9
"""A decrease of e(x) on the grid smaller than this fraction of max |e| is rounding, not a lump."""


@dataclass(frozen=True)
class Crossing:
    """Where a curve first exceeds a target on a grid.

    ``value``: the largest x meeting the target before the first miss (None when no
    grid point meets it or every grid point does: ``status`` says which);
    ``later_meets``: grid points past the first miss that meet the target again.
    """

    value: float | None
    status: str  # "crossing" | "all meet" | "none meet"
    monotone: bool
    later_meets: tuple[float, ...]


def first_crossing(curve: Callable[[float], float], grid: Sequence[float], target: float, resolution: float) -> Crossing:
    """The longest x meeting ``curve(x) <= target`` before the first grid miss.

    Parameters
    ----------
    curve : the error as a function of x (same unit as ``target``).
    grid : increasing x values searched.
    target : the error bound.
    resolution : bisection stops when the bracket is this narrow; bisection points
        are ``grid[i] + k * resolution`` (an interval stays on the simulation step).
    """
    x = np.asarray(grid, float)
    values = np.array([curve(float(v)) for v in x])
    scale = max(float(np.nanmax(np.abs(values))), 1e-300) if np.isfinite(values).any() else 1.0
    monotone = bool(np.all(np.diff(values) >= -MONOTONE_RTOL * scale))
    meets = values <= target  # NaN (undefined metric) counts as a miss
    if not meets[0]:
        return Crossing(None, "none meet", monotone, ())
    misses = np.flatnonzero(~meets)
    if len(misses) == 0:
        return Crossing(None, "all meet", monotone, ())
    i = misses[0] - 1
    later = tuple(float(v) for v in x[misses[0] + 1:][meets[misses[0] + 1:]])
    # bisection on k in [0, n]: curve(lo + k r) meets at k_lo, misses at k_hi
    lo, n = x[i], max(1, int(round((x[i + 1] - x[i]) / resolution)))
    k_lo, k_hi = 0, n
    while k_hi - k_lo > 1:
        k = (k_lo + k_hi) // 2
        if curve(_on_grid(lo, k, resolution)) <= target:
            k_lo = k
        else:
            k_hi = k
    return Crossing(_on_grid(lo, k_lo, resolution), "crossing", monotone, later)


def _on_grid(start: float, k: int, resolution: float) -> float:
    """``start + k resolution`` without the float residue (14.6, not 14.600000000000001)."""
    return float(round(start + k * resolution, 9))


def describe(key: str, unit: str, grid: Sequence[float], found: Crossing) -> str | None:
    """The one-line explanation a reader needs beside the value (None: nothing to say)."""
    span = f"{key} = {grid[0]:g}-{grid[-1]:g} {unit}".rstrip()  # the grade has no unit
    if found.status == "none meet":
        return f"no value in {span} meets the target"
    if found.status == "all meet":
        return f"every value in {span} meets the target (the answer lies beyond the range)"
    if not found.monotone:
        again = f"; {', '.join(f'{v:g}' for v in found.later_meets)} meet it again" if found.later_meets else ""
        return f"mean error not monotone over {span}: the first crossing is reported{again}"
    return None


SWEPT = {"interval": ("sm.interval_s", "s"), "grade": ("imu.grade", "")}
"""The swept key and its unit of each inverse command."""
VALUE_KEYS = {"interval": "critical_interval_s", "grade": "critical_grade"}
"""The result key of each inverse command (as ``critical_accuracy_m``)."""


def critical_inverse(
    base: Scenario,
    kind: str,
    cases: Sequence[dict],
    models: Sequence[str],
    targets_m: Sequence[float],
    grid: Sequence[float],
    engine: str = "mc",
    progress: Callable[[int], None] | None = None,
) -> list[Critical]:
    """Longest ``sm.interval_s`` (``kind="interval"``) or largest ``imu.grade``
    (``kind="grade"``) whose mean error meets each target, per case and model.

    Every scenario is validated before anything runs. Results carry ``model``,
    ``target_error_m``, ``engine``, ``monotone``, ``status`` (``crossing``, ``none meet`` or
    ``all meet``: the answer lies beyond the range) and, where there is one, a ``note``.
    """
    if engine not in ENGINES:
        raise ScenarioError(f"--engine {engine!r}: must be one of {', '.join(ENGINES)}")
    key, unit = SWEPT[kind]
    grid = sorted(float(v) for v in grid)
    resolution = base.trajectory.step_s if kind == "interval" else min(np.diff(grid)) / 64
    scenarios = {}
    for case in cases:
        for model in models:
            scenario = base.with_overrides(dict(case) | {"fusion.model": model})
            for x in (grid[0], grid[-1]):
                scenario.with_overrides({key: x})
            if kind == "grade" and scenario.imu.preset is not None:
                raise ScenarioError(
                    f"imu.preset = {scenario.imu.preset!r}: a preset fixes every IMU term, so imu.grade "
                    "has no effect; unset the preset to search the grade"
                )
            if engine != "mc":  # refusals (eskf, datasheet terms, ...) before the long work
                metrics_of(scenario.with_overrides({key: grid[0]}), "lincov")
            scenarios[tuple(case.items()), model] = scenario
    curves = {pair: error_curves(scenario, key, progress) for pair, scenario in scenarios.items()}
    if engine != "lincov":
        # the grid value by value, a case's models in turn: they share the value's free INS (an
        # imu.grade's own), which the per-run caches' budget does not keep over a whole grid
        for case_items in dict.fromkeys(c for c, _ in curves):
            for x in grid:
                for model in models:
                    curves[case_items, model](0.0, "mc")(x)
    results = []
    for (case_items, model), curve in curves.items():
        for target in targets_m:
            value_engine = "lincov" if engine != "mc" else "mc"
            found = first_crossing(curve(0.0, value_engine), grid, target, resolution)
            extra = {"model": model, "target_error_m": float(target), "engine": engine, "monotone": found.monotone,
                     "status": found.status}
            low = high = None
            if engine != "lincov":
                # a larger error misses the target sooner: mean + 1.96 se gives the low end
                low = first_crossing(curve(+1.0, "mc"), grid, target, resolution).value
                high = first_crossing(curve(-1.0, "mc"), grid, target, resolution).value
            if engine == "both":
                extra[f"mc_{VALUE_KEYS[kind]}"] = first_crossing(curve(0.0, "mc"), grid, target, resolution).value
            note = describe(key, unit, grid, found)
            if note:
                extra["note"] = note
            results.append(Critical(dict(case_items), "first crossing", found.value, low, high, extra))
    return results
