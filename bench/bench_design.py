"""`navtrade design` on the example catalog: combinations, lincov screening time, Monte Carlo
screening and confirmation times, longest intervals, and the whole run's wall and CPU time
(this process and its workers), with the load average (the machine is shared: quote CPU).

    python bench/bench_design.py [WORKERS]     # default: every core this process may use
"""

import os
import resource
import sys
import time
from pathlib import Path

from navtrade import clear_caches
from navtrade.analysis import design

CATALOG = Path(__file__).parent.parent / "examples" / "design_catalog.toml"


def _cpu_s() -> float:
    """CPU seconds of this process and of its finished children (the workers)."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def main(target_m: float = 50.0, workers: int | None = None):
    catalog = design.load_catalog(CATALOG)
    clear_caches()
    load = os.getloadavg()[0]
    t, cpu = time.perf_counter(), _cpu_s()
    result = design.run_design(catalog, CATALOG.parent, target_m, workers=workers)
    wall, cpu = time.perf_counter() - t, _cpu_s() - cpu
    timing = result["timing_s"]
    workers = design.available_workers() if workers is None else workers
    print(f"design {CATALOG.name}, target {target_m:g} m, {catalog.design.runs} runs: {result['combinations']} combinations, "
          f"{workers} worker(s)")
    print(f"  lincov screening: {result['lincov_screened']} combinations in {timing['lincov_screening']:.1f} s")
    print(f"  Monte Carlo screening: {result['mc_screened']} combinations in {timing['screening'] - timing['lincov_screening']:.1f} s")
    print(f"  Monte Carlo confirmation: {result['mc_confirmed']} combinations in {timing['mc_confirmation']:.1f} s")
    print(f"  longest intervals: {timing['longest_intervals']:.1f} s")
    print(f"  total: {wall:.1f} s wall, {cpu:.1f} s CPU (all processes); load average {load:.1f} at the start, "
          f"{os.getloadavg()[0]:.1f} at the end")
    print(f"  {result['feasible']} feasible, {len(result['pareto'])} on the front, {result['disagreements']} lincov/MC disagreements")


if __name__ == "__main__":
    main(workers=int(sys.argv[1]) if len(sys.argv) > 1 else None)
