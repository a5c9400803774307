"""Design answers: the cheapest sensors and filter that meet an error budget.

A catalog (TOML) lists options with a cost in the user's units: IMUs (a preset or
datasheet keys), scene matchers (accuracy, latency, outlier probability, or an
``sm eval`` JSON), VO options (on or off, with their keys), fusion models, and the SM
intervals to try. A *combination* is one of each plus an interval; its error is one
metric of :data:`METRICS`. :func:`run_design` evaluates every combination and returns

- every combination meeting the target, with its margin and Monte Carlo interval,
- the cheapest of them, the Pareto front of cost against error,
- for each feasible IMU/matcher pair and fusion option, the longest SM interval
  meeting the target (the first crossing, :mod:`navtrade.analysis.inverse`).

Engines. A combination is *screened* with linear covariance analysis where that is
exact (a linear fusion model, aligned fixes, paper IMU terms, no outliers, no gate,
a ``mean`` or ``final`` metric) and with Monte Carlo otherwise. Every feasible
combination and every front point is then *confirmed* by Monte Carlo; where the
lincov value lies outside the Monte Carlo interval the row says so (``disagree``).
All Monte Carlo cells share one seed: common random numbers, so two combinations
with the same IMU see the same IMU noise, and differences between them are not
sampling noise. Feasibility and the front use the screening value (exact where
lincov screened); the Monte Carlo value and interval stand beside it.

Work. Every evaluation is independent of the others (each run's numbers depend only
on the seed, the noise source and the run index), so :func:`run_design` spreads them
over worker processes (``workers``; by default the cores this process may use, for a
design estimated above :data:`POOL_ABOVE_S` on one core): the
combinations sharing an IMU go to one task (they share the truth, the free INS and
the IMU draws), an ESKF task holds the combinations of one IMU and VO option (their
covariance passes differ only in the SM settings), and each pair's longest-interval
bisection is one task. The answers are the same to the bit for any number of workers.

Pairing rules: a VO option that is on goes with the models that use VO
(:data:`VO_MODELS`), off (``vo.enabled = false``) with those that run without it (all
but ``vn+mems+sm``, the VO cascade: the ESKF then fuses the SM fixes alone); an SM
interval shorter than the matcher's latency is not a design (a fix cannot come faster
than it is computed).
"""

from __future__ import annotations

import itertools
import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator
from scipy.stats import binom

from navtrade.analysis.critical import Z95
from navtrade.analysis.inverse import Crossing, describe, first_crossing
from navtrade.analysis.metrics import RunStats
from navtrade.config import FUSION_MODELS, Scenario, ScenarioError, load_scenario, read_toml, sm_overrides_from_eval
from navtrade.experiments import plan
from navtrade.experiments.engines import metrics_of
from navtrade.experiments.sweep import Cell, cell_stats, parse_spec

METRICS = {"mean": "mean_error_m", "p95": "p95_error_m", "final": "final_error_m", "max": "max_error_m"}
"""Design metric -> result key. ``p95``: the 95th percentile over runs of each run's
time-mean horizontal error (95 % of flights do better); ``max``: the largest error of
any run at any time (grows with the run count; it has no interval)."""
LINCOV_METRICS = ("mean", "final")
"""Metrics lincov gives exactly (its ``max_error_m`` is a 3-sigma bound, not the MC max)."""
VO_MODELS = ("vn+mems+sm", "eskf")
"""Fusion models that use VO (paired with the VO options that are on)."""
NEEDS_VO = ("vn+mems+sm",)
"""Fusion models that cannot run without VO (never paired with a VO option that is off)."""
MAX_COMBINATIONS = 20_000
Cost = Annotated[float, Field(ge=0, le=1e12, strict=True)]
Name = Annotated[str, Field(min_length=1, max_length=80)]


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True, strict=True)


class ImuOption(_Entry):
    """An IMU: ``preset`` and/or any ``imu.*`` keys (datasheet terms), a cost, a source."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False, frozen=True, strict=True)
    name: Name
    cost: Cost
    source: str | None = None

    def overrides(self) -> dict[str, Any]:
        return {f"imu.{k}": v for k, v in (self.model_extra or {}).items()}


class MatcherOption(_Entry):
    """A scene matcher: accuracy (uniform full width, m), latency, outliers, or an ``sm eval`` JSON."""

    name: Name
    cost: Cost
    cost_per_fix_hz: Cost = 0.0
    accuracy_m: Annotated[float, Field(ge=0, le=1e9, strict=True)] | None = None
    latency_s: Annotated[float, Field(ge=0, le=1e9, strict=True)] = 0.0
    outlier_probability: Annotated[float, Field(ge=0, le=1, strict=True)] = 0.0
    distribution: Literal["uniform", "gaussian"] = "uniform"
    eval: str | None = None

    @model_validator(mode="after")
    def _one_source(self) -> "MatcherOption":
        if (self.eval is None) == (self.accuracy_m is None):
            raise ValueError(f"matcher {self.name!r}: give accuracy_m (and latency_s, outlier_probability) or eval, not both")
        return self


class VoOption(_Entry):
    """VO on (with any ``vo.*`` keys) or off."""

    model_config = ConfigDict(extra="allow", allow_inf_nan=False, frozen=True, strict=True)
    name: Name
    cost: Cost
    enabled: Annotated[bool, Field(strict=True)]


class FusionOption(_Entry):
    model: Literal[tuple(FUSION_MODELS)]
    cost: Cost = 0.0


class Settings(_Entry):
    preset: str = "paper"
    scenario: str | None = None
    runs: Annotated[int, Field(ge=2, le=100_000, strict=True)] = 30
    seed: Annotated[int, Field(ge=0, lt=2**63, strict=True)] = 2024
    sm_interval_s: list[Annotated[float, Field(gt=0, strict=True)]] | str = Field(min_length=1)
    set: dict[str, Any] = {}


class Catalog(_Entry):
    design: Settings
    imu: list[ImuOption] = Field(min_length=1)
    matcher: list[MatcherOption] = Field(min_length=1)
    vo: list[VoOption] = Field(min_length=1)
    fusion: list[FusionOption] = Field(min_length=1)

    @model_validator(mode="after")
    def _unique_names(self) -> "Catalog":
        for table in ("imu", "matcher", "vo"):
            names = [o.name for o in getattr(self, table)]
            twice = {n for n in names if names.count(n) > 1}
            if twice:
                raise ValueError(f"[[{table}]] name {sorted(twice)[0]!r}: appears twice")
        models = [f.model for f in self.fusion]
        if len(set(models)) < len(models):
            raise ValueError("[[fusion]]: a model appears twice")
        return self


@dataclass(frozen=True)
class Combination:
    """One design: an option of each table and an SM interval, validated."""

    imu: str
    matcher: str
    vo: str
    model: str
    sm_interval_s: float
    cost: float
    scenario: Scenario = field(repr=False, compare=False)

    @property
    def pair(self) -> tuple[str, str, str, str]:
        """Everything but the interval: the curve the longest interval is searched on."""
        return self.imu, self.matcher, self.vo, self.model


def load_catalog(path: str | Path) -> Catalog:
    """Read and validate a catalog TOML (errors: one line naming the entry and key)."""
    path = Path(path)
    data = read_toml(path, "catalog")  # regular file, size-limited, nesting bounded
    try:
        return Catalog.model_validate(data)
    except ValidationError as err:
        first = err.errors()[0]
        loc = ".".join(str(p) for p in first["loc"])
        message = first["msg"].removeprefix("Value error, ")
        shown = f" = {first['input']!r}" if first["type"] not in ("missing", "extra_forbidden") and not isinstance(first.get("input"), dict) else ""
        raise ScenarioError(f"catalog {path}: {loc}{shown}: {message}") from None


def combinations(catalog: Catalog, folder: Path) -> list[Combination]:
    """Every valid combination, each scenario validated before anything runs.

    ``folder``: where relative paths of the catalog (scenario, matcher eval) start.
    """
    settings = catalog.design
    scenario_path = folder / settings.scenario if settings.scenario else None
    base = load_scenario(scenario_path, preset=settings.preset, overrides=dict(settings.set)
                         | {"montecarlo.runs": settings.runs, "montecarlo.seed": settings.seed})
    intervals = settings.sm_interval_s
    if isinstance(intervals, str):
        intervals = parse_spec("design.sm_interval_s", intervals)
    intervals = sorted(float(v) for v in intervals)
    step = base.trajectory.step_s
    matchers = {m.name: _matcher_keys(m, folder, step) for m in catalog.matcher}
    count = len(catalog.imu) * len(catalog.matcher) * len(catalog.vo) * len(catalog.fusion) * len(intervals)
    if count > MAX_COMBINATIONS:
        raise ScenarioError(f"catalog: {count} combinations, more than the {MAX_COMBINATIONS} allowed")
    out = []
    for imu, matcher, vo, fusion in itertools.product(catalog.imu, catalog.matcher, catalog.vo, catalog.fusion):
        if (fusion.model not in VO_MODELS) if vo.enabled else (fusion.model in NEEDS_VO):
            continue
        latency_s, keys = matchers[matcher.name]
        entry = f"imu {imu.name!r}, matcher {matcher.name!r}, vo {vo.name!r}"
        try:
            hardware = base.with_overrides(imu.overrides() | keys | {f"vo.{k}": v for k, v in (vo.model_extra or {}).items()}
                                           | {"vo.enabled": vo.enabled}
                                           | {"fusion.model": fusion.model})
        except ScenarioError as err:
            raise ScenarioError(f"catalog {entry}: {err}") from None
        for interval_s in intervals:
            if interval_s < latency_s - 1e-9:
                continue
            try:
                scenario = hardware.with_overrides({"sm.interval_s": interval_s})
            except ScenarioError as err:
                raise ScenarioError(f"catalog design.sm_interval_s: {err}") from None
            cost = imu.cost + matcher.cost + matcher.cost_per_fix_hz / interval_s + vo.cost + fusion.cost
            out.append(Combination(imu.name, matcher.name, vo.name, fusion.model, interval_s, cost, scenario))
    if not out:
        raise ScenarioError("catalog: no combination left (each interval is shorter than every matcher's latency?)")
    return out


def _matcher_keys(matcher: MatcherOption, folder: Path, step_s: float) -> tuple[float, dict]:
    """(latency, the ``sm.*`` keys) of a matcher entry."""
    if matcher.eval is not None:
        keys = sm_overrides_from_eval(folder / matcher.eval, step_s)
        return keys.pop("sm.interval_s"), keys  # the eval's interval is its latency on the step grid
    return matcher.latency_s, {"sm.accuracy_m": matcher.accuracy_m, "sm.outlier_probability": matcher.outlier_probability,
                               "sm.distribution": matcher.distribution}


@dataclass(frozen=True)
class Value:
    """A metric of one combination by one engine: value and 95 % interval (None: none)."""

    error_m: float
    low_m: float | None
    high_m: float | None


def metric_from_runs(stats: RunStats, metric: str) -> Value:
    """The design metric and its 95 % Monte Carlo interval from per-run statistics.

    ``mean``/``final``: mean over runs +- 1.96 standard errors; ``p95``: the sample
    95th percentile with the distribution-free interval of order statistics (binomial
    ranks); ``max``: the largest value, no interval.
    """
    per_run = {"mean": stats.mean_norm, "final": stats.final_norm, "p95": stats.mean_norm, "max": stats.max_norm}[metric]
    n = len(per_run)
    if metric == "max":
        return Value(float(per_run.max()), None, None)
    if metric == "p95":
        ordered = np.sort(per_run)
        lo_rank, hi_rank = binom.ppf(0.025, n, 0.95), binom.ppf(0.975, n, 0.95) + 1
        low = float(ordered[int(lo_rank) - 1]) if lo_rank >= 1 else None
        high = float(ordered[int(hi_rank) - 1]) if hi_rank <= n else None
        return Value(float(np.percentile(per_run, 95)), low, high)
    mean, se = float(per_run.mean()), float(per_run.std(ddof=1) / math.sqrt(n))
    return Value(mean, mean - Z95 * se, mean + Z95 * se)


def lincov_value(scenario: Scenario, metric: str) -> Value | str:
    """The exact lincov value of a combination, or why lincov does not screen it."""
    if metric not in LINCOV_METRICS:
        return f"metric {metric} is not a lincov metric"
    if scenario.sm.outlier_probability > 0:
        return "outliers are heavy-tailed (lincov would treat them as Gaussian)"
    try:
        return Value(metrics_of(scenario, "lincov")[METRICS[metric]], None, None)
    except ScenarioError as err:  # its refusals come before any work
        return str(err)


def available_workers() -> int:
    """The cores this process may use (its CPU affinity): the default number of worker processes."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # no affinity on this platform
        return os.cpu_count() or 1


def _lincov_task(scenarios_json: Sequence[str], metric: str) -> list[Value | str]:
    """Lincov values (or refusals) of a batch of scenarios (one task; JSON: an exact round trip)."""
    return [lincov_value(Scenario.model_validate_json(s), metric) for s in scenarios_json]


def _mc_task(scenarios_json: Sequence[str]) -> list[RunStats]:
    """Per-run statistics of a batch of cells (cells sharing the free INS share it)."""
    scenarios = [Scenario.model_validate_json(s) for s in scenarios_json]
    return cell_stats([Cell((i,), s.fusion.model, s) for i, s in enumerate(scenarios)])


def _batches(scenarios: dict[str, Scenario]) -> list[list[str]]:
    """The scenario keys cut into tasks, the dearest first: ESKF cells per IMU and VO option
    (their covariance passes differ only in the SM settings: the same system and noise
    matrices, docs/design.md), the linear cells per free INS (trajectory, IMU, seed, runs)."""
    groups: dict[tuple, list[str]] = {}
    for key, s in scenarios.items():
        if s.fusion.model == "eskf":
            group = (0, s.trajectory.model_dump_json(), s.imu.model_dump_json(), s.vo.model_dump_json())
        else:
            group = (1, s.trajectory.model_dump_json(), s.imu.model_dump_json(), s.ins.mechanization,
                     s.montecarlo.model_dump_json())
        groups.setdefault(group, []).append(key)
    return [groups[g] for g in sorted(groups, key=lambda g: g[0])]  # stable: catalog order within a kind


class Evaluator:
    """Memoized metric of a scenario by either engine (Monte Carlo cells share one seed).

    ``pool``: worker processes that evaluate batches (None: in this process).
    """

    def __init__(self, metric: str, progress: Callable[[int], None] | None = None, pool: Executor | None = None):
        self.metric = metric
        self.progress = progress
        self.pool = pool
        self._mc: dict[str, Value] = {}
        self._lincov: dict[str, Value | str] = {}

    def _map(self, task: Callable, batches: list[list[str]], *args) -> list[list]:
        """``task(batch, *args)`` of each batch (in the pool where there is one), in batch order."""
        if self.pool is None or len(batches) < 2:
            out = []
            for batch in batches:
                out.append(task(batch, *args))
                if self.progress:
                    self.progress(len(batch))
            return out
        futures = {self.pool.submit(task, batch, *args): len(batch) for batch in batches}
        for done in as_completed(futures):
            if self.progress:
                self.progress(futures[done])
        return [f.result() for f in futures]

    def lincov_many(self, scenarios: Sequence[Scenario]) -> list[Value | str]:
        """Lincov values (or why lincov does not apply), the missing ones in batches per IMU."""
        keys = [s.model_dump_json() for s in scenarios]
        todo: dict[str, list[str]] = {}
        for key, s in zip(keys, scenarios):
            if key not in self._lincov:
                group = todo.setdefault(s.imu.model_dump_json(), [])
                if key not in group:
                    group.append(key)
        batches = list(todo.values())
        for batch, values in zip(batches, self._map(_lincov_task, batches, self.metric)):
            self._lincov.update(zip(batch, values))
        return [self._lincov[k] for k in keys]

    def lincov(self, scenario: Scenario) -> Value | str:
        """The lincov value, or the reason it does not apply."""
        return self.lincov_many([scenario])[0]

    def mc(self, scenarios: Sequence[Scenario]) -> list[Value]:
        """Monte Carlo values, the missing ones in batches (cells sharing the INS share it)."""
        keys = [s.model_dump_json() for s in scenarios]
        todo = {k: s for k, s in zip(keys, scenarios) if k not in self._mc}
        batches = _batches(todo)
        for batch, stats in zip(batches, self._map(_mc_task, batches)):
            self._mc.update((k, metric_from_runs(st, self.metric)) for k, st in zip(batch, stats))
        return [self._mc[k] for k in keys]


def pareto_front(costs: np.ndarray, errors: np.ndarray) -> np.ndarray:
    """Indices of the non-dominated points (no other is as cheap and as good, and better in one), by cost."""
    order = np.lexsort((errors, costs))
    front, best = [], math.inf
    for i in order:
        if errors[i] < best:
            front.append(int(i))
            best = errors[i]
    return np.array(front, int)


POOL_ABOVE_S = 30.0
"""Estimated single-core seconds above which :func:`run_design` uses worker processes by
default (each one's start, its imports and its own caches, costs a few seconds)."""


def estimate_s(combos: Sequence[Combination]) -> float:
    """Estimated single-core seconds of screening the combinations (the cost model of
    :mod:`navtrade.experiments.plan`; confirmation and bisection come on top)."""
    work = plan.fixed_work(c.scenario for c in combos)  # filters and truths shared by combinations once
    for c in combos:
        ins, fusion = plan.run_work(c.scenario)
        work = work + (ins + fusion) * c.scenario.montecarlo.runs + plan.calls_work(c.scenario)
    return work.seconds


def run_design(catalog: Catalog, folder: Path, target_m: float, metric: str = "mean",
               progress: Callable[[int], None] | None = None, workers: int | None = None) -> dict:
    """Evaluate the catalog; the answer as one JSON-ready dict (see the module docstring).

    ``workers``: worker processes (1: all in this process; default: :func:`available_workers`
    where :func:`estimate_s` exceeds :data:`POOL_ABOVE_S`, else 1); the answer does not depend on it.
    """
    if metric not in METRICS:
        raise ScenarioError(f"--metric {metric!r}: must be one of {', '.join(METRICS)}")
    if workers is not None and workers < 1:
        raise ScenarioError(f"workers = {workers}: must be >= 1")
    combos = combinations(catalog, folder)
    if workers is None:  # a worker's start (imports) is worth it only for a long design
        workers = available_workers() if estimate_s(combos) > POOL_ABOVE_S else 1
    if workers == 1:
        return _run_design(combos, catalog, target_m, Evaluator(metric, progress))
    # spawned, not forked: a fork would copy numba's thread pool and this process's locks
    pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        return _run_design(combos, catalog, target_m, Evaluator(metric, progress, pool))
    finally:  # on an error or Ctrl-C the queued tasks are dropped, not run
        pool.shutdown(cancel_futures=True)


def _run_design(combos: list[Combination], catalog: Catalog, target_m: float, ev: Evaluator) -> dict:
    metric = ev.metric
    start = time.perf_counter()
    lincov = ev.lincov_many([c.scenario for c in combos])
    lincov_rows = [i for i, value in enumerate(lincov) if isinstance(value, Value)]
    lincov_s = time.perf_counter() - start
    screened = [("lincov", value) if isinstance(value, Value) else None for value in lincov]
    mc_rows = [i for i in range(len(combos)) if screened[i] is None]
    for i, value in zip(mc_rows, ev.mc([combos[i].scenario for i in mc_rows])):
        screened[i] = ("mc", value)
    screen_s = time.perf_counter() - start
    costs = np.array([c.cost for c in combos])
    errors = np.array([v.error_m for _, v in screened])
    feasible = errors <= target_m
    front = pareto_front(costs, errors)
    confirm = sorted(set(np.flatnonzero(feasible)) | set(front.tolist()))
    confirmed = dict(zip(confirm, ev.mc([combos[i].scenario for i in confirm])))
    confirm_s = time.perf_counter() - start - screen_s
    rows = []
    for i, c in enumerate(combos):
        engine, value = screened[i]
        mc_value = confirmed.get(i, value if engine == "mc" else None)
        row = {"imu": c.imu, "matcher": c.matcher, "vo": c.vo, "model": c.model, "sm_interval_s": c.sm_interval_s,
               "cost": c.cost, "screen_engine": engine, "error_m": value.error_m, "feasible": bool(feasible[i]),
               "margin_m": target_m - value.error_m, "pareto": i in set(front.tolist())}
        if mc_value is not None:
            row |= {"mc_error_m": mc_value.error_m, "mc_low_m": mc_value.low_m, "mc_high_m": mc_value.high_m}
            if engine == "lincov" and mc_value.low_m is not None:
                row["disagree"] = not (mc_value.low_m <= value.error_m <= mc_value.high_m)
        rows.append(row)
    cheapest = min((r for r in rows if r["feasible"]), key=lambda r: (r["cost"], r["error_m"]), default=None)
    longest = _longest_intervals(combos, screened, feasible, target_m, ev)
    longest_s = time.perf_counter() - start - screen_s - confirm_s
    return {
        "target_error_m": target_m, "metric": metric, "metric_key": METRICS[metric],
        "runs": catalog.design.runs, "seed": catalog.design.seed,
        "combinations": len(combos), "lincov_screened": len(lincov_rows), "mc_screened": len(mc_rows),
        "mc_confirmed": len(confirm), "feasible": int(feasible.sum()),
        "disagreements": sum(bool(r.get("disagree")) for r in rows),
        "timing_s": {"lincov_screening": lincov_s, "screening": screen_s, "mc_confirmation": confirm_s,
                     "longest_intervals": longest_s},
        "cheapest": cheapest, "pareto": [rows[i] for i in front], "longest_interval": longest, "rows": rows,
    }


def _crossing(ev: Evaluator, scenario: Scenario, engine: str, known: dict[float, float], target_m: float) -> Crossing:
    """The first crossing of one pair's curve: its grid values ``known`` (interval s -> error m)
    and, inside the first cell that misses, bisection by ``engine`` (new values added to ``known``)."""
    def curve(t: float) -> float:
        if t not in known:
            s = scenario.with_overrides({"sm.interval_s": t})
            known[t] = (ev.lincov(s) if engine == "lincov" else ev.mc([s])[0]).error_m
        return known[t]

    return first_crossing(curve, sorted(known), target_m, scenario.trajectory.step_s)


def _crossing_task(pairs: Sequence[str], metric: str, target_m: float) -> list[Crossing]:
    """Worker: the first crossings of a batch of pairs, each ``(scenario JSON, engine, known)`` as JSON."""
    ev = Evaluator(metric)
    out = []
    for text in pairs:
        scenario_json, engine, known = json.loads(text)
        known = {float(t): float(e) for t, e in known}
        out.append(_crossing(ev, Scenario.model_validate_json(scenario_json), engine, known, target_m))
    return out


def _longest_intervals(combos, screened, feasible, target_m: float, ev: Evaluator) -> list[dict]:
    """For each feasible IMU/matcher pair and fusion option, the longest SM interval meeting the target."""
    pairs: dict[tuple, list[int]] = {}
    for i, c in enumerate(combos):
        pairs.setdefault(c.pair, []).append(i)
    feasible_pairs = {(combos[i].imu, combos[i].matcher) for i in np.flatnonzero(feasible)}
    todo = {}
    for pair, members in pairs.items():
        if pair[:2] in feasible_pairs:
            members.sort(key=lambda i: combos[i].sm_interval_s)
            known = [(combos[i].sm_interval_s, screened[i][1].error_m) for i in members]
            # repr round trip: the floats arrive exact
            todo[pair] = json.dumps([combos[members[0]].scenario.model_dump_json(), screened[members[0]][0], known])
    # a bisection's evaluations depend on each other: one pair per task, the ESKF's (dearest) first
    order = sorted(todo, key=lambda pair: pair[3] != "eskf")
    batches = [[todo[pair]] for pair in order]
    found = dict(zip(order, (r[0] for r in ev._map(_crossing_task, batches, ev.metric, target_m))))
    out = []
    for pair in todo:
        grid = [combos[i].sm_interval_s for i in pairs[pair]]
        row = dict(zip(("imu", "matcher", "vo", "model"), pair)) | {
            "longest_interval_s": found[pair].value, "status": found[pair].status, "engine": screened[pairs[pair][0]][0],
            "monotone": found[pair].monotone, "range_s": [grid[0], grid[-1]]}
        note = describe("sm.interval_s", "s", grid, found[pair])
        if note:
            row["note"] = note
        out.append(row)
    return out
