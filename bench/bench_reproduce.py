"""Wall and CPU time of `reproduce --quick` and the full `reproduce`, per step, and the
amortized cost of one Monte Carlo run of the paper flight inside a sweep (MEMS+SM and
VN+MEMS+SM).

Usage: ``python bench/bench_reproduce.py [--quick-only]``. The machine is shared: compare
CPU seconds, or wall seconds measured in the same run (``bench/bench_ins.py --before REV``
times whole commands at another revision beside this tree).
"""

import os
import sys
import tempfile
import time

import navtrade
from navtrade.experiments import sweep
from navtrade.report import reproduce


def amortized_ms(model: str, runs: int = 200) -> float:
    base = navtrade.load_scenario(overrides={"montecarlo.runs": runs})
    grid = sweep.build_grid(base, {"sm.interval_s": list(range(10, 260, 10))}, [model])
    navtrade.clear_caches()  # each figure pays for its own INS
    t = time.perf_counter()
    sweep.run_sweep(grid)
    return 1000 * (time.perf_counter() - t) / sweep.total_work(grid)


def timed_reproduce(quick: bool) -> None:
    """One reproduction with the wall and CPU seconds of each of its steps."""
    steps: list[tuple[str, float, float]] = []

    def log(line: str) -> None:  # "reproduce: step i/n, NAME, ..." as each step starts
        steps.append((line.split(", ")[1], time.perf_counter(), time.process_time()))

    load = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as out:
        t, c = time.perf_counter(), time.process_time()
        result = reproduce(out, quick=quick, log=log)
        wall, cpu = time.perf_counter() - t, time.process_time() - c
    steps.append(("end", time.perf_counter(), time.process_time()))
    held = sum(claim.holds is True for claim in result.claims)
    judged = sum(claim.holds is not None for claim in result.claims)
    print(f"\nreproduce {'--quick' if quick else '(full)'}: wall {wall:.1f} s, CPU {cpu:.1f} s (load average "
          f"{load:.1f} -> {os.getloadavg()[0]:.1f}), {held} claims hold of {judged}")
    print(f"{'step':20s} {'wall s':>8s} {'CPU s':>8s}")
    for (name, w0, c0), (_, w1, c1) in zip(steps, steps[1:]):
        print(f"{name:20s} {w1 - w0:8.1f} {c1 - c0:8.1f}")


def main():
    for model in ("mems+sm", "vn+mems+sm"):
        print(f"amortized per Monte Carlo run of the paper flight, {model}: {amortized_ms(model):.3f} ms "
              "(25-interval sweep x 200 runs, INS shared across intervals)")
    for quick in (True, False):
        if not quick and "--quick-only" in sys.argv:
            break
        timed_reproduce(quick)


if __name__ == "__main__":
    main()
