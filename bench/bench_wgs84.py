"""Cost per run of the `wgs84` mechanization against `local-level` (issue 9).

The physical preset's flight (the paper's 1000 s ground track, banked) at 10 Hz, 1000 runs,
MEMS alone and the ESKF, every cache cleared before each timing (the ESKF figure includes
its one covariance pass; the compiled kernels are loaded by a warm-up first, so no timing
carries numba's start-up). Also prints the ESKF's position NEES over the same runs (3 for a
consistent filter). ``python bench/bench_wgs84.py [RUNS]`` (default 1000; fewer on a loaded box).
"""

import os
import sys
import time

import numpy as np

import navtrade
from navtrade import clear_caches
from navtrade.experiments import montecarlo as mc
from navtrade.fusion import eskf

RUNS = int(sys.argv[1]) if len(sys.argv) > 1 else 1000


def cost(scenario) -> float:
    clear_caches()
    t = time.perf_counter()
    navtrade.evaluate(scenario)
    return time.perf_counter() - t


def nees(scenario) -> float:
    """Time- and run-mean position NEES after 100 s (the INS starts at the truth)."""
    truth = mc.truth_of(scenario)
    runs = np.arange(RUNS)
    errors = np.concatenate([
        eskf.position_errors(scenario, truth, chunk)
        for chunk in mc.run_chunks(RUNS, mc.chunk_size(scenario))
    ])
    late = truth.output_time_s >= 100.0
    P_inv = np.linalg.inv(eskf.schedule(scenario).P_position[late])
    return float(np.einsum("rti,tij,rtj->rt", errors[:, late], P_inv, errors[:, late]).mean())


def main():
    for mechanization in ("local-level", "wgs84"):  # warm-up: numba import and the cached kernels
        navtrade.evaluate(navtrade.load_scenario(preset="physical", overrides={
            "ins.mechanization": mechanization, "montecarlo.runs": 2, "imu.rate_hz": 10.0}))
    print(f"{RUNS} runs, load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print(f"{'model':6s} {'mechanization':12s} {'s':>8s} {'ms/run':>8s} {'x local-level':>14s}")
    for model in ("mems", "eskf"):
        base = None
        for mechanization in ("local-level", "wgs84"):
            scenario = navtrade.load_scenario(preset="physical", overrides={
                "fusion.model": model, "ins.mechanization": mechanization, "montecarlo.runs": RUNS, "imu.rate_hz": 10.0})
            wall = cost(scenario)
            base = base or wall
            print(f"{model:6s} {mechanization:12s} {wall:8.2f} {1000 * wall / RUNS:8.2f} {wall / base:14.2f}")
    print(f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    # the paper's VO, whose filter model is exact: the NEES then measures the INS and bias models
    scenario = navtrade.load_scenario(preset="physical", overrides={"fusion.model": "eskf", "ins.mechanization": "wgs84",
                                                                   "montecarlo.runs": RUNS, "vo.model": "paper"})
    print(f"eskf wgs84 position NEES over {RUNS} runs: {nees(scenario):.3f} (3 if consistent; 5 sd = {5 * np.sqrt(6 / RUNS):.2f})")


if __name__ == "__main__":
    main()
