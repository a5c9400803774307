"""Critical values: the SM accuracy for a target error, the SM time where models cross.

Critical SM accuracy (the paper's Fig. 4): for a fixed SM interval, the accuracy
``a`` at which the Monte Carlo mean error equals a target. With common random
numbers the mean is a smooth, increasing function of ``a``, so Brent's method
finds it; the interval comes from solving ``mean +- 1.96 se = target``.

Critical SM time (Figs. 6-7): the interval at which VN+MEMS+SM and MEMS+SM have
the same mean error, the first sign change from VN-worse to VN-better
(``direct``: the difference of the Monte Carlo means, linearly interpolated;
``poly4``: the paper's 4th-order polynomial fits of both curves, over the grid
points within a factor of 2 of the direct crossing when there is one). Both carry a
bootstrap interval over runs (runs are resampled jointly across all cells, which
keeps their pairing under common random numbers).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from navtrade._cache import TOTAL_MAX_BYTES
from navtrade.config import Scenario, ScenarioError
from navtrade.experiments import montecarlo as mc
from navtrade.experiments import plan
from navtrade.experiments.engines import ENGINES, metrics_of
from navtrade.experiments.sweep import Cell, cell_stats

Z95 = 1.959964
# Evaluations of critical_accuracy's search (:func:`_solve_accuracy`; one memo per case, so
# the points the value and both interval ends share are evaluated once): the perfect fix
# a = 0 (per case), the bracketing points 10, 20, 40, ... m up to the largest root (4-6 on
# the paper's cases, roots 25-250 m; per case), then each solve whose curve meets the target
# at a = 0 (value, mean + 1.96 se, mean - 1.96 se: up to 3 per target) takes Brent's method
# 3-5 new points (its ends are memo hits). A solve whose curve misses at a = 0 costs nothing.
BRACKET_EVALUATIONS = 5
BRENT_EVALUATIONS = 4


def evaluation_work(scenario: Scenario, key: str, models: int = 1, ins_once: bool = False) -> tuple[plan.Work, plan.Work]:
    """(once, each): the work a case pays once, and per Monte Carlo evaluation of one
    model, as ``key`` takes new values.

    A new SM or filter value needs its fusion and its own filter; the free INS is computed
    once when it fits the caches' shared budget (``_cache.TOTAL_MAX_BYTES``), else every
    time. A new IMU value (an ``imu.`` key) needs its INS, shared by the ``models``
    evaluated at that value, and the fusion; the filters are shared. The truth and the VO
    filters are paid once (:func:`plan.fixed_work`). ``ins_once``: the INS is computed
    once whatever the caches (critical time computes its grid as one sweep).
    """
    ins, fusion = plan.run_work(scenario)
    runs = scenario.montecarlo.runs
    calls = plan.calls_work(scenario)
    # the calls (INS walks, or an ESKF's updates) go with the INS (and the VO stage, cached
    # with it), or with the fusion for an ESKF
    stage = plan.vo_stage_work(scenario) * runs
    ins, each = (ins * runs + calls + stage, fusion * runs) if ins else (ins, fusion * runs + calls)
    if key.startswith("imu."):
        return plan.fixed_work([scenario]), each + ins * (1 / models)
    samples = scenario.trajectory.duration_s / scenario.trajectory.step_s + 1
    # the INS errors (and a vn+mems+sm case's VO stage, as large) must fit the caches' shared budget
    kept = runs * samples * 3 * 8 * (2 if scenario.fusion.model == "vn+mems+sm" else 1)
    ins_cached = ins_once or kept <= min(mc.INS_CACHE_BYTES, TOTAL_MAX_BYTES)
    once = plan.fixed_work([scenario], filters=False) + (ins if ins_cached else plan.Work())
    return once, each + plan.filter_work(scenario) + (plan.Work() if ins_cached else ins)


def accuracy_evaluations(targets_m: Sequence[float], mean_m: float, std_m: float, runs: int) -> int:
    """Monte Carlo evaluations :func:`critical_accuracy` makes for one case and ``targets_m``,
    given the mean error (and its run-to-run standard deviation) of a perfect fix, m.

    A target solve takes :data:`BRENT_EVALUATIONS` where its curve (mean, mean +- 1.96 se)
    meets the target at a = 0; the case pays a = 0 and, if any solve runs, the bracketing.
    """
    half_m = Z95 * std_m / math.sqrt(runs)
    solves = sum(mean_m + sign * half_m < target for target in targets_m for sign in (0.0, 1.0, -1.0))
    return 1 + (BRACKET_EVALUATIONS if solves else 0) + BRENT_EVALUATIONS * solves


def perfect_fix_error_m(scenario: Scenario) -> tuple[float, float]:
    """(mean, run-to-run standard deviation) of the mean error with a perfect fix
    (``sm.accuracy_m = 0``), m, from the first chunk of runs (``montecarlo.chunk_size``):
    the search's first chunk, whose INS (and the perfect fix's filter) it then finds cached."""
    runs = min(scenario.montecarlo.runs, mc.chunk_size(scenario))
    found = metrics_of(scenario.with_overrides({"sm.accuracy_m": 0.0, "montecarlo.runs": runs}))
    return found["mean_error_m"], float(np.nan_to_num(found["se_mean_error_m"])) * math.sqrt(runs)


def accuracy_work(scenarios: Sequence[Scenario], targets_m: Sequence[float],
                  perfect_fix_m: Sequence[tuple[float, float]] | None = None) -> plan.Work:
    """The work of :func:`critical_accuracy` of these cases, given each case's
    :func:`perfect_fix_error_m` (computed when None)."""
    if perfect_fix_m is None:
        perfect_fix_m = [perfect_fix_error_m(sc) for sc in scenarios]
    work = plan.Work()
    for sc, (mean_m, std_m) in zip(scenarios, perfect_fix_m):
        once, each = evaluation_work(sc, "sm.accuracy_m")
        work = work + once + each * accuracy_evaluations(targets_m, mean_m, std_m, sc.montecarlo.runs)
    return work


def accuracy_estimate_s(scenarios: Sequence[Scenario], targets_m: Sequence[float]) -> float:
    """Estimated single-core seconds of :func:`critical_accuracy` of these cases (runs the
    perfect-fix pilot, :func:`perfect_fix_error_m`)."""
    return accuracy_work(scenarios, targets_m).seconds


def cost_gate_accuracy(scenarios: Sequence[Scenario], targets_m: Sequence[float], yes: bool) -> None:
    """The shared cost gate (``--yes``) for :func:`critical_accuracy` of these cases.

    Every target missed even by a perfect fix (one evaluation per case) and every target met
    bound the work: only between them does the gate run the pilot to count the solves.
    """
    if yes:
        return
    what = f"critical accuracy: {len(scenarios)} cases x {len(targets_m)} targets"
    missed, met = (accuracy_work(scenarios, targets_m, [(e, 0.0)] * len(scenarios)).seconds for e in (math.inf, -math.inf))
    if met <= plan.CONFIRM_ABOVE_S:
        return
    plan.cost_gate(missed if missed > plan.CONFIRM_ABOVE_S else accuracy_estimate_s(scenarios, targets_m), what, yes)


def _curves_work(scenario: Scenario, key: str, grid: Sequence[float], models: Sequence[str], evaluations: float,
                 ins_once: bool = False) -> plan.Work:
    """The work of ``evaluations`` evaluations per model of one case along ``key`` (the ends
    of ``grid`` bound an evaluation's cost)."""
    work = plan.Work()
    for model in models:
        ends = [evaluation_work(scenario.with_overrides({key: float(x), "fusion.model": model}), key, len(models), ins_once)
                for x in (grid[0], grid[-1])]
        once = max((once for once, _ in ends), key=lambda w: w.seconds)
        work = work + once * (1 / len(models)) + (ends[0][1] + ends[1][1]) * (evaluations / 2)
    return work


def time_estimate_s(base: Scenario, cases: Sequence[dict], interval_s: Sequence[float]) -> float:
    """Estimated single-core seconds of :func:`critical_time`: both models on every interval."""
    return time_work(base, cases, interval_s).seconds


def time_work(base: Scenario, cases: Sequence[dict], interval_s: Sequence[float]) -> plan.Work:
    """The work of :func:`critical_time`: both models on every interval of each case."""
    models = ("mems+sm", "vn+mems+sm")
    work = plan.Work()
    for case in cases:
        work = work + _curves_work(base.with_overrides(case), "sm.interval_s", interval_s, models, len(interval_s),
                                   ins_once=True)
    return work


def cost_gate_time(base: Scenario, cases: Sequence[dict], interval_s: Sequence[float], yes: bool) -> None:
    """The shared cost gate (``--yes``) for :func:`critical_time`."""
    plan.cost_gate(time_estimate_s(base, cases, interval_s),
                   f"critical time: {len(cases)} cases x {len(interval_s)} intervals x 2 models", yes)


def inverse_evaluations(base: Scenario, key: str, grid: Sequence[float], targets: int) -> int:
    """Monte Carlo evaluations of ``critical interval``/``grade`` (:mod:`.inverse`) per case
    and model: the grid, then per target three bisections (value, mean +- 1.96 se) of a grid
    cell down to the resolution (the simulation step, or a 64th of the grid's spacing),
    ``ceil(log2(cell / resolution))`` points each; those of one cell share points (one memo
    per case and model): about a third on the benchmark's cases (9-13 points per target for
    3 x 6), hence twice the points of one bisection."""
    spacing = (max(grid) - min(grid)) / max(len(grid) - 1, 1)
    resolution = base.trajectory.step_s if key == "sm.interval_s" else spacing / 64
    steps = math.ceil(math.log2(max(round(spacing / resolution), 2)))
    return len(grid) + targets * 2 * steps


def inverse_work(base: Scenario, cases: Sequence[dict], models: Sequence[str], key: str,
                 grid: Sequence[float], targets: int) -> plan.Work:
    """The work of ``critical interval``/``grade`` (:mod:`.inverse`), per case and model."""
    evaluations = inverse_evaluations(base, key, grid, targets)
    work = plan.Work()
    for case in cases or [{}]:
        work = work + _curves_work(base.with_overrides(case), key, grid, models, evaluations)
    return work


def inverse_estimate_s(base: Scenario, cases: Sequence[dict], models: Sequence[str], key: str,
                       grid: Sequence[float], targets: int) -> float:
    """Estimated single-core seconds of ``critical interval``/``grade`` (:mod:`.inverse`)."""
    return inverse_work(base, cases, models, key, grid, targets).seconds


@dataclass
class Critical:
    """One critical value with its case and confidence interval (None: none in range)."""

    fixed: dict
    method: str
    value: float | None
    ci_low: float | None
    ci_high: float | None
    extra: dict = field(default_factory=dict)

    def as_dict(self, value_key: str) -> dict:
        return self.fixed | self.extra | {"method": self.method, value_key: self.value, "ci_low": self.ci_low, "ci_high": self.ci_high}


def first_down_crossing(x: np.ndarray, diff: np.ndarray) -> float | None:
    """First x where ``diff`` goes from > 0 to <= 0, linearly interpolated."""
    down = np.flatnonzero((diff[:-1] > 0) & (diff[1:] <= 0))  # the bootstrap calls this 200 times a case
    if len(down) == 0:
        return None
    i = down[0]
    return float(x[i] + (x[i + 1] - x[i]) * diff[i] / (diff[i] - diff[i + 1]))


def poly4_crossing(
    x: np.ndarray, y_reference: np.ndarray, y_candidate: np.ndarray, near: float | None = None
) -> float | None:
    """Down-crossing of fit(candidate) - fit(reference), both 4th-order least squares.

    A quartic difference can have spurious roots near the ends of the grid; when
    the direct method found a crossing (``near``), the fitted crossing nearest to
    it is the one that describes the same sign change, otherwise the first.
    """
    from numpy.polynomial import Polynomial  # here: only poly4 fits need it (~10 ms of import)

    degree = min(4, len(x) - 1)
    diff = Polynomial.fit(x, y_candidate, degree) - Polynomial.fit(x, y_reference, degree)
    roots = sorted(r.real for r in diff.roots() if abs(r.imag) < 1e-9 and x[0] <= r.real <= x[-1])
    slope = diff.deriv()
    down = [float(r) for r in roots if slope(r) < 0]
    if not down:
        return None
    return min(down, key=lambda r: abs(r - near)) if near is not None else down[0]


@dataclass
class CrossingData:
    """Per-run mean errors of both models on the interval grid, (runs, intervals)."""

    interval_s: np.ndarray
    reference: np.ndarray
    candidate: np.ndarray

    def crossings(self, runs: np.ndarray | None = None) -> tuple[float | None, float | None]:
        ref = self.reference if runs is None else self.reference[runs]
        cand = self.candidate if runs is None else self.candidate[runs]
        a, b = ref.mean(axis=0), cand.mean(axis=0)
        direct = first_down_crossing(self.interval_s, b - a)
        window = np.ones(len(a), bool)
        if direct is not None:
            # a quartic cannot follow MEMS+SM's growth over a very wide grid: fit the
            # octave either side of the crossing (the paper fitted its 10-250 s plot)
            local = (self.interval_s >= direct / 2) & (self.interval_s <= direct * 2)
            window = local if local.sum() >= 6 else window
        t = self.interval_s[window]
        return poly4_crossing(t, a[window], b[window], near=direct), direct


def crossing_data(
    base: Scenario, interval_s: Sequence[float], reference: str = "mems+sm", candidate: str = "vn+mems+sm", progress=None, engine: str = "mc"
) -> CrossingData:
    """Per-run mean errors of both models (``lincov``: the exact means, as one 'run'; ``progress``
    gets 1 per cell then)."""
    if engine == "lincov":
        def exact(t: float, model: str) -> float:
            value = metrics_of(base.with_overrides({"sm.interval_s": float(t), "fusion.model": model}), "lincov")
            if progress:
                progress(1)
            return value["mean_error_m"]

        means = np.array([[exact(t, m) for m in (reference, candidate)] for t in interval_s])
        return CrossingData(np.asarray(interval_s, float), means[None, :, 0], means[None, :, 1])
    cells = [
        Cell((i, m), model, base.with_overrides({"sm.interval_s": float(t), "fusion.model": model}))
        for i, t in enumerate(interval_s)
        for m, model in enumerate((reference, candidate))
    ]
    stats = cell_stats(cells, progress=progress)
    per_run = np.stack([s.mean_norm for s in stats], axis=1).reshape(-1, len(interval_s), 2)
    return CrossingData(np.asarray(interval_s, float), per_run[..., 0], per_run[..., 1])


def _bootstrap(data: CrossingData, seed: int, resamples: int) -> tuple[list, list]:
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(99,)))
    runs = data.reference.shape[0]
    poly, direct = [], []
    for _ in range(resamples):
        p, d = data.crossings(rng.integers(0, runs, runs))
        poly.append(p)
        direct.append(d)
    return poly, direct


def _interval(samples: list) -> tuple[float | None, float | None]:
    found = np.array([s for s in samples if s is not None])
    if len(found) < 0.5 * len(samples):  # most resamples see no crossing: no honest interval
        return None, None
    return float(np.percentile(found, 2.5)), float(np.percentile(found, 97.5))


def critical_time(
    base: Scenario, cases: Sequence[dict], interval_s: Sequence[float], resamples: int = 200, progress=None, engine: str = "mc"
) -> list[Critical]:
    """Critical SM time for each case (dict of fixed overrides), by ``poly4`` and ``direct``.

    ``engine``: ``mc`` (value and bootstrap interval from Monte Carlo), ``lincov``
    (the noise-free curves, no interval) or ``both`` (the lincov value with the
    Monte Carlo interval and value beside it).
    """
    if engine not in ENGINES:
        raise ScenarioError(f"--engine {engine!r}: must be one of {', '.join(ENGINES)}")
    results = []
    for case in cases:
        scenario = base.with_overrides(case)
        exact = (crossing_data(scenario, interval_s, engine="lincov", progress=progress if engine == "lincov" else None)
                 .crossings() if engine != "mc" else None)
        if engine == "lincov":
            for method, value in zip(("poly4", "direct"), exact):
                results.append(Critical(dict(case), method, value, None, None, {"engine": "lincov"}))
            continue
        data = crossing_data(scenario, interval_s, progress=progress)
        sampled = data.crossings()
        boot = _bootstrap(data, base.montecarlo.seed, resamples)
        for i, method in enumerate(("poly4", "direct")):
            low, high = _interval(boot[i])
            if exact is None:
                results.append(Critical(dict(case), method, sampled[i], low, high, {"engine": "mc"}))
            else:
                results.append(Critical(dict(case), method, exact[i], low, high, {"engine": "both", "mc_critical_time_s": sampled[i]}))
    return results


def error_curves(
    scenario: Scenario, key: str, progress: Callable[[int], None] | None = None
) -> Callable[[float, str], Callable[[float], float]]:
    """``curves(sign, engine)``: the mean error in m as a function of ``key``, plus
    ``sign`` times its 95 % Monte Carlo half-width; each (value, engine) is evaluated once."""
    memo: dict[tuple[float, str], dict] = {}

    def metrics(x: float, engine: str) -> dict:
        if (x, engine) not in memo:
            memo[x, engine] = metrics_of(scenario.with_overrides({key: x}), engine)
            if progress:
                progress(1)
        return memo[x, engine]

    def curves(sign: float, engine: str) -> Callable[[float], float]:
        return lambda x: metrics(x, engine)["mean_error_m"] + sign * Z95 * np.nan_to_num(
            metrics(x, engine)["se_mean_error_m"])

    return curves


def _solve_accuracy(curve: Callable[[float], float], target: float, upper_m: float) -> float | None:
    """Accuracy where ``curve`` reaches ``target`` in [0, upper_m], or None."""
    from scipy.optimize import brentq  # here: critical time, interval and grade need not load scipy.optimize
    if curve(0.0) >= target:
        return None
    hi = 10.0
    while curve(hi) < target:
        if hi >= upper_m:
            return None
        hi = min(2 * hi, upper_m)
    return float(brentq(lambda a: curve(a) - target, 0.0, hi, xtol=1e-3, rtol=1e-4))


ACCURACY_UPPER_M = 20_000.0
"""The largest SM accuracy :func:`critical_accuracy` searches, m."""


def critical_accuracy(
    base: Scenario, cases: Sequence[dict], targets_m: Sequence[float], upper_m: float = ACCURACY_UPPER_M, progress=None,
    engine: str = "mc",
) -> list[Critical]:
    """Critical SM accuracy for each case and target (the scenario's fusion model).

    ``engine`` as for :func:`critical_time`: ``both`` roots the lincov curve and
    gives the Monte Carlo interval (and value) beside it.
    """
    if engine not in ENGINES:
        raise ScenarioError(f"--engine {engine!r}: must be one of {', '.join(ENGINES)}")
    results = []
    for case in cases:
        scenario = base.with_overrides(case)
        curve = error_curves(scenario, "sm.accuracy_m", progress)

        for target in targets_m:
            extra = {"target_error_m": float(target), "engine": engine}
            exact = _solve_accuracy(curve(0.0, "lincov"), target, upper_m) if engine != "mc" else None
            if engine == "lincov":
                results.append(Critical(dict(case), "direct", exact, None, None, extra))
                continue
            value = _solve_accuracy(curve(0.0, "mc"), target, upper_m)
            # a larger mean reaches the target at a smaller accuracy
            low = _solve_accuracy(curve(+1.0, "mc"), target, upper_m)
            high = _solve_accuracy(curve(-1.0, "mc"), target, upper_m)
            if engine == "both":
                extra["mc_critical_accuracy_m"] = value
                value = exact
            results.append(Critical(dict(case), "direct", value, low, high, extra))
    return results
