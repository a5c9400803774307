"""lincov against Monte Carlo: one evaluation, and a Figure-7 critical-time grid.

Prints
  * one lincov evaluation of the paper flight: cold (INS linearization and caches
    built) and warm (a new SM setting, what root finding and sweeps pay);
  * a grid of 18 MEMS grades (100..185) x 3 SM accuracies x N SM intervals x 2 models
    with lincov (mean error only, ``std=False``: what a critical-time curve needs);
  * the Monte Carlo time for the same grid at the run count that gives a +-5 % (95 %)
    critical time T*: the run count comes from the per-run sd of the difference of
    the two models' time-mean errors at T* (common random numbers, measured with
    ``--probe-runs`` runs) and the lincov slope of that difference; the per-run cost
    is timed on a few cells and EXTRAPOLATED to the grid (the output says so).

Usage: python bench/bench_lincov.py [--intervals 40] [--probe-runs 60]
"""

import argparse
import time

import numpy as np
from scipy.optimize import brentq

import navtrade
from navtrade.analysis import lincov
from navtrade.experiments import montecarlo

GRADES = np.arange(100.0, 186.0, 5.0)  # 18 grades, Figure 7
ACCURACIES_M = (25.0, 50.0, 100.0)
MODELS = ("mems+sm", "vn+mems+sm")


def lincov_curve(base, grade, accuracy, intervals):
    out = {}
    for model in MODELS:
        for T in intervals:
            sc = base.with_overrides({"imu.grade": grade, "sm.accuracy_m": accuracy, "fusion.model": model, "sm.interval_s": T})
            out[model, T] = lincov.evaluate(sc, std=False)["mean_error_m"]
    return out


def critical_time(base, grade, accuracy, lo=10.0, hi=400.0):
    """Lincov T* where VN+MEMS+SM starts to beat MEMS+SM (root of the difference)."""

    def diff(T):
        T = round(T / base.trajectory.step_s) * base.trajectory.step_s
        vals = [
            lincov.evaluate(base.with_overrides({"imu.grade": grade, "sm.accuracy_m": accuracy,
                                                  "fusion.model": m, "sm.interval_s": T}), std=False)["mean_error_m"]
            for m in MODELS
        ]
        return vals[1] - vals[0]

    grid = np.linspace(lo, hi, 14)
    values = [diff(T) for T in grid]
    for a, b, fa, fb in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if fa > 0 >= fb:
            return brentq(diff, a, b, xtol=0.05), diff
    return None, diff


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--intervals", type=int, default=40)
    parser.add_argument("--probe-runs", type=int, default=60)
    args = parser.parse_args()
    base = navtrade.load_scenario()
    intervals = np.round(np.linspace(10.0, 400.0, args.intervals), 1)

    t0 = time.perf_counter()
    lincov.evaluate(base)
    cold = time.perf_counter() - t0
    warm = []
    for T in (37.0, 73.0, 113.0, 151.0, 199.0):
        t0 = time.perf_counter()
        lincov.evaluate(base.with_overrides({"sm.interval_s": T}))
        warm.append(time.perf_counter() - t0)
    warm_mean = []
    for T in (37.0, 73.0, 113.0, 151.0, 199.0):
        t0 = time.perf_counter()
        lincov.evaluate(base.with_overrides({"sm.interval_s": T}), std=False)
        warm_mean.append(time.perf_counter() - t0)
    print(f"one lincov evaluation (paper preset, {base.fusion.model}): cold {cold:.2f} s, "
          f"warm {np.median(warm) * 1e3:.0f} ms (all metrics), {np.median(warm_mean) * 1e3:.0f} ms (std=False)")

    cells = len(GRADES) * len(ACCURACIES_M) * len(intervals) * len(MODELS)
    t0 = time.perf_counter()
    for grade in GRADES:
        for accuracy in ACCURACIES_M:
            lincov_curve(base, grade, accuracy, intervals)
    t_grid = time.perf_counter() - t0
    print(f"lincov grid: {len(GRADES)} grades x {len(ACCURACIES_M)} SM accuracies x {len(intervals)} intervals x "
          f"{len(MODELS)} models = {cells} evaluations in {t_grid:.1f} s ({t_grid / cells * 1e3:.1f} ms each)")

    # --- the Monte Carlo run count for a +-5 % critical time, at grade 150 / SM 50 m
    t_star, diff = critical_time(base, 150.0, 50.0)
    if t_star is None:
        print("no crossing at grade 150, SM 50 m: cannot size the Monte Carlo")
        return
    t_star = round(t_star, 1)
    # the curves are jagged in T (fix epochs alias with the flight phases), so the slope is
    # the secant over T* +- 25 s, not a local derivative
    h = 25.0
    slope = (diff(t_star + h) - diff(t_star - h)) / (2 * h)
    per_run = {}
    for model in MODELS:
        sc = base.with_overrides({"fusion.model": model, "sm.interval_s": t_star, "montecarlo.runs": args.probe_runs})
        per_run[model] = montecarlo.run_stats(sc).mean_norm
    d = per_run["vn+mems+sm"] - per_run["mems+sm"]
    sd_d = float(d.std(ddof=1))
    half_width = 0.05 * t_star * abs(slope)  # allowed 95 % half-width of the difference at T*
    runs = max(2, int(np.ceil((1.96 * sd_d / half_width) ** 2)))
    cv = float(per_run["mems+sm"].std(ddof=1) / per_run["mems+sm"].mean())
    runs_cell = max(2, int(np.ceil((1.96 * cv / 0.05) ** 2)))

    # MC cost model of a sweep: the INS once per grade and run (cached across SM cells, as
    # montecarlo does), then the filters per cell and run; both timed here
    probe = args.probe_runs
    t0 = time.perf_counter()
    for grade in (101.0, 102.0):
        montecarlo.ins_position_errors(base.with_overrides({"imu.grade": grade}), np.arange(probe))
    ins_per_run = (time.perf_counter() - t0) / (2 * probe)
    t0 = time.perf_counter()
    n_timed = 0
    for T in (50.0, 100.0, 150.0):
        for model in MODELS:
            sc = base.with_overrides({"imu.grade": 101.0, "fusion.model": model, "sm.interval_s": T, "montecarlo.runs": probe})
            montecarlo.evaluate(sc)
            n_timed += probe
    cell_per_run = (time.perf_counter() - t0) / n_timed
    print(f"lincov T* (grade 150, SM 50 m) = {t_star:.1f} s; secant d(diff)/dT = {slope:.3f} m/s; "
          f"per-run sd of the model difference at T* = {sd_d:.2f} m ({probe} MC runs)")
    print(f"MC cost, timed: INS {ins_per_run * 1e3:.1f} ms per run and grade; filters {cell_per_run * 1e3:.2f} ms "
          f"per run and cell (6 cells x {probe} runs, INS cached)")
    runs_1pc = max(2, int(np.ceil((1.96 * sd_d / (0.2 * half_width)) ** 2)))
    for label, n in (("T* +-5 % (95 %)", runs), ("each cell's mean error +-5 % (95 %)", runs_cell),
                     ("T* +-1 % (95 %), for comparison", runs_1pc)):
        t_mc = len(GRADES) * n * ins_per_run + cells * n * cell_per_run
        print(f"Monte Carlo grid for {label}: {n} runs per cell, EXTRAPOLATED from the timings above: "
              f"{t_mc:.0f} s; lincov {t_grid:.1f} s -> lincov {t_mc / t_grid:.1f}x faster")


if __name__ == "__main__":
    main()
