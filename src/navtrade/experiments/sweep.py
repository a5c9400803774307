"""Parameter sweeps: a grid of scenario keys x fusion models -> an xarray Dataset.

Cells that share the INS inputs (trajectory, IMU, mechanization, seed) share one
free-INS computation per chunk of runs; only per-run statistics are kept, never
(runs, time) arrays, so memory does not grow with flight length x runs x cells.
"""

from __future__ import annotations

import decimal
import itertools
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from navtrade import __version__, labels
from navtrade._files import atomic_write
from navtrade.analysis.metrics import METRICS, STANDARD_ERRORS, RunStats, summarize
from navtrade.config import FUSION_MODELS, Scenario, ScenarioError, parse_value, require_utf8
from navtrade.experiments import montecarlo as mc
from navtrade.experiments.engines import metrics_of

if TYPE_CHECKING:
    import xarray as xr

MAX_GRID_VALUES = 100_000
MAX_GRID_CELLS = 1_000_000  # each cell holds a validated Scenario (~12 kB): refuse before building


def parse_spec(key: str, spec: str, option: str = "--vary") -> list:
    """Values of a ``--vary KEY=SPEC``: a list ``10,50,150`` or a range ``start:stop:step``.

    Ranges include ``stop`` when it lies on the grid (``10:200:10`` has 20 values).
    ``option`` names the option in messages (``--vary KEY=SPEC`` by default; another
    option such as ``--interval-s`` passes ``key=""``).
    """
    label = f"{option} {key}" if key else option
    spec = spec.strip()
    head = f"{label}={spec}" if key else f"{label} {spec}"
    if not spec:
        raise ScenarioError(f"{label}: empty value list")
    if ":" in spec:
        parts = spec.split(":")
        try:
            start, stop, step = (float(p) for p in parts) if len(parts) == 3 else (None,) * 3
        except ValueError:
            start = None
        if start is None or not all(math.isfinite(v) for v in (start, stop, step)):
            raise ScenarioError(f"{head}: a range is start:stop:step with finite numbers")
        if step <= 0 or stop < start:
            raise ScenarioError(f"{head}: a range needs step > 0 and stop >= start")
        # exact decimal arithmetic on the numbers as written: 0:0.3:0.1 is 0, 0.1, 0.2, 0.3
        start_d, stop_d, step_d = (decimal.Decimal(p.strip()) for p in parts)
        ratio = (stop_d - start_d) / step_d
        if not ratio < MAX_GRID_VALUES:
            raise ScenarioError(f"{head}: more than the {MAX_GRID_VALUES} values allowed")
        values = [float(start_d + i * step_d) for i in range(int(ratio) + 1)]
        integral = all(d == d.to_integral_value() for d in (start_d, step_d))
        values = [int(v) if integral and abs(v) < 2**53 else v for v in values]
        _no_repeats(head, values, " (the step is below the numbers' float precision)")
        return values
    values = [parse_value(v.strip()) for v in spec.split(",")]
    for v in values:
        if not isinstance(v, (int, float, str)):  # a coordinate is one number or word
            raise ScenarioError(
                f"{head}: {v!r} is not a single number or word; vary one element "
                "of a list or table (e.g. trajectory.phases.0.duration_s), not the whole of it"
            )
    if len(values) > MAX_GRID_VALUES:
        raise ScenarioError(f"{label}: {len(values)} values, more than the {MAX_GRID_VALUES} allowed")
    _no_repeats(head, values)
    return values


def _no_repeats(head: str, values: list, hint: str = "") -> None:
    """A grid axis must not hold a value twice (1 and 1.0 are the same cell)."""
    seen = set()
    for v in values:
        mark = ("bool", v) if isinstance(v, bool) else v if isinstance(v, (int, float)) else (type(v).__name__, repr(v))
        if mark in seen:
            raise ScenarioError(f"{head}: value {v!r} appears twice{hint}")
        seen.add(mark)


def parse_vary(items: Sequence[str] | None) -> dict[str, list]:
    """``["sm.interval_s=10:50:10", ...]`` -> ordered ``{key: values}``."""
    axes: dict[str, list] = {}
    for item in items or []:
        require_utf8(item, "--vary")
        key, sep, spec = item.partition("=")
        key = key.strip()
        if not sep or not key:
            raise ScenarioError(f"--vary {item!r}: expected KEY=SPEC, e.g. sm.interval_s=10:200:10")
        if key in axes:
            raise ScenarioError(f"--vary {key}: given twice")
        if key == "fusion.model":
            raise ScenarioError("--vary fusion.model: use --model (repeatable) to compare models")
        axes[key] = parse_spec(key, spec)
    return axes


@dataclass(frozen=True)
class Cell:
    index: tuple[int, ...]
    model: str
    scenario: Scenario


@dataclass(frozen=True)
class Grid:
    """A validated sweep: every cell's scenario is checked before anything runs."""

    base: Scenario
    axes: dict[str, list]
    models: tuple[str, ...]
    cells: tuple[Cell, ...]

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(len(v) for v in self.axes.values()) + (len(self.models),)

    def definition(self) -> dict:
        return {"axes": self.axes, "models": list(self.models)}


def build_grid(base: Scenario, axes: dict[str, list], models: Sequence[str] | None = None) -> Grid:
    """All cells of ``axes`` x ``models``, each validated (errors name the key and value)."""
    models = tuple(models or (base.fusion.model,))
    for i, model in enumerate(models):
        if model not in FUSION_MODELS:
            raise ScenarioError(f"--model {model!r}: must be one of {', '.join(FUSION_MODELS)}")
        if model in models[:i]:
            raise ScenarioError(f"--model {model}: given twice (each model is one column of the grid)")
    count = math.prod(len(v) for v in axes.values()) * len(models)
    if count > MAX_GRID_CELLS:
        raise ScenarioError(f"--vary: {count} cells, more than the {MAX_GRID_CELLS} a sweep allows")
    cells = []
    for combo in itertools.product(*(range(len(v)) for v in axes.values())):
        overrides = {key: axes[key][i] for key, i in zip(axes, combo)}
        for m_index, model in enumerate(models):
            cells.append(Cell(combo + (m_index,), model, base.with_overrides(overrides | {"fusion.model": model})))
    return Grid(base, axes, models, tuple(cells))


def balanced_chunks(start: int, stop: int, size: int) -> list[np.ndarray]:
    """Runs ``[start, stop)`` in equal chunks of at most 1.5 ``size``: a remainder of a few
    runs joins the others (30 runs of the paper flight are one chunk, not 25 + 5; each
    chunk of each cell pays the same fixed cost per call, and results do not depend on
    the chunking)."""
    if stop <= start:
        return []
    return np.array_split(np.arange(start, stop), max(1, int((stop - start) / size + 0.5)))


def cell_stats(
    cells: Sequence[Cell], run_range: tuple[int, int] | None = None, progress: Callable[[int], None] | None = None
) -> list[RunStats]:
    """Per-run statistics of each cell for runs ``[start, stop)`` (all runs by default).

    Cells sharing INS inputs reuse one free-INS computation per chunk of runs.
    """
    groups: dict[str, list[int]] = {}
    for i, cell in enumerate(cells):
        groups.setdefault(mc.ins_key(cell.scenario), []).append(i)
    parts: list[list[RunStats]] = [[] for _ in cells]
    for members in groups.values():
        first = cells[members[0]].scenario
        start, stop = run_range or (0, first.montecarlo.runs)
        for runs in balanced_chunks(start, stop, mc.chunk_size(first)):
            linear = [i for i in members if cells[i].model != "eskf"]
            ins_errors = mc.ins_position_errors(first, runs) if linear else None
            for i in members:
                parts[i].append(mc.chunk_stats(cells[i].scenario, runs, ins_errors if cells[i].model != "eskf" else None))
                if progress:
                    progress(len(runs))
    return [RunStats.concat(p) for p in parts]


def to_dataset(grid: Grid, stats: Sequence[RunStats]) -> xr.Dataset:
    """Labelled Monte Carlo metrics: one dimension per varied key plus ``model``."""
    return metrics_dataset(grid, [summarize(st) for st in stats], "mc")


def lincov_sweep(grid: Grid, progress: Callable[[int], None] | None = None) -> xr.Dataset:
    """The same Dataset from linear covariance analysis (``se_*`` are 0: no sampling)."""
    metrics = []
    for cell in grid.cells:
        metrics.append(metrics_of(cell.scenario, "lincov", std=True))
        if progress:
            progress(1)
    return metrics_dataset(grid, metrics, "lincov")


def metrics_dataset(grid: Grid, metrics: Sequence[dict], engine: str) -> xr.Dataset:
    """Labelled metrics from one metrics dict per cell."""
    import xarray as xr  # the critical searches use the cells, not the labelled result

    dims = tuple(grid.axes) + ("model",)
    arrays = {name: np.full(grid.shape, np.nan) for name in METRICS + STANDARD_ERRORS}
    for cell, values in zip(grid.cells, metrics):
        for name in arrays:
            arrays[name][cell.index] = values[name]
    coords = {key: (key, values, {"units": labels.unit(key), "long_name": labels.long_name(key)})
              for key, values in grid.axes.items()}
    coords["model"] = ("model", list(grid.models), {"units": "1", "long_name": labels.long_name("model")})
    data_vars = {
        name: (dims, arr, {"units": labels.unit(name), "long_name": labels.long_name(name)}) for name, arr in arrays.items()
    }
    return xr.Dataset(
        data_vars,
        coords=coords,
        attrs={
            "navtrade_version": __version__,
            "scenario_json": grid.base.model_dump_json(),
            "sweep_json": json.dumps(grid.definition()),
            "runs": grid.base.montecarlo.runs,
            "seed": grid.base.montecarlo.seed,
            "engine": engine,
        },
    )


def run_sweep(grid: Grid, progress: Callable[[int], None] | None = None) -> xr.Dataset:
    """Simulate every cell and return the metrics Dataset."""
    return to_dataset(grid, cell_stats(grid.cells, progress=progress))


def run_sweeps(grids: Sequence[Grid], progress: Callable[[int], None] | None = None) -> list[xr.Dataset]:
    """:func:`run_sweep` of several grids at once: their cells that share INS inputs share
    one free INS (and VO stage), and a cell that several grids hold is simulated once."""
    first: dict[Scenario, Cell] = {}
    for grid in grids:
        for cell in grid.cells:
            first.setdefault(cell.scenario, cell)
    stats = dict(zip(first, cell_stats(list(first.values()), progress=progress)))
    return [to_dataset(grid, [stats[cell.scenario] for cell in grid.cells]) for grid in grids]


def total_work(grid: Grid) -> int:
    """Run-cells of the grid (the progress total)."""
    return sum(cell.scenario.montecarlo.runs for cell in grid.cells)


def write(ds: xr.Dataset, path) -> None:
    """Write a netCDF (``.nc``) or CSV (``.csv``: one row per cell) file atomically.

    The file is written to a temporary name beside it and renamed. Zarr stores are
    written by :mod:`navtrade.experiments.store` (checksummed, resumable, one writer).
    """
    path = str(path)
    if path.endswith(".csv"):
        names = list(METRICS + STANDARD_ERRORS)
        text = ds[names].to_dataframe().reset_index().to_csv(index=False, float_format="%.6g")
        atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))
    elif path.endswith(".nc"):
        atomic_write(path, lambda fh: fh.write(ds.to_netcdf(engine="h5netcdf")))
    else:
        raise ScenarioError(f"--out {path}: must end in .nc (netCDF) or .csv; a .zarr store comes from executors.run")
