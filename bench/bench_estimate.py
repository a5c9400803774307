"""The cost gate's estimate against measured CPU time: sweep grids, ``run`` and ``critical``.

Each case runs in a fresh process (imports and caches warm on a tiny scenario first), so
the caches start as they would for a command. Printed: the work (cells/chunks of a
sweep, runs of a ``run``, cases of a ``critical`` command), the estimate the command's
cost gate computes (the work ``plan.grid_work``, ``plan.scenario_work``,
``critical.accuracy_work``, ``critical.time_work``, ``critical.inverse_work`` count, priced),
the measured process CPU time of the same work and
their ratio; the cost gate promises a ratio within [0.5, 2]. The sweep cases include
one-cell chunks (one INS group per cell, one run each), the shape on which the per-run
model alone was 3-37x too low; ``run`` and ``critical`` cases go from a few runs (fixed
costs dominate) to many (per-run costs dominate). CPU time, not wall time: other
processes share the cores.

Every estimate is a count of units of work priced by ``plan.UNIT_COST_S``. Calibration
(after a change that makes any of them faster or slower), one step:
``python bench/bench_estimate.py --calibrate [--repeat N]`` measures every case (each N
times, default 3, keeping its least CPU time: other processes only ever add to it), fits
one factor per unit (least squares on CPU/estimate - 1 over the cases, each factor pulled
towards their common value, so a unit no case exercises moves with the others, and kept
within 10x of the old table) and prints
the new table, to paste into ``plan.py``, with the ratio each case would then have: exact
for ``run`` and ``critical`` (their work does not depend on the table); the table can move a
sweep's chunk layout, so rerun the sweeps to confirm (``bench_estimate.py sweep``).

Usage: ``python bench/bench_estimate.py [--repeat N] [--jobs N] [--calibrate] [--save FILE.json] [CASE-SUBSTRING ...]``
(``--jobs``: cases measured side by side, each still alone in its process; ``--save``: every
case's measurement and units of work).
"""

import json
import os
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

SHORT = [{"duration_s": 20.0, "body_rate_dps": [0.0, 0.0, 1.0]}]
SWEEPS = {  # name: (--vary, models, runs, phases (None: the paper flight))
    "sweep one-cell chunks, 1 run": (["imu.grade=10:200:10"], ["mems+sm"], 1, None),
    "sweep one-cell chunks, 5 runs": (["imu.grade=10:200:10"], ["vn+mems+sm"], 5, None),
    "sweep 80 cells, 1 run": (["sm.interval_s=10:400:10"], ["mems+sm", "vn+mems+sm"], 1, None),
    "sweep 40 accuracies, 2 runs": (["sm.accuracy_m=1:40:1"], ["mems+sm"], 2, None),
    "sweep eskf, 1 run": (["sm.interval_s=10,20,50"], ["eskf"], 1, None),
    "sweep paper, 250 runs": (["sm.interval_s=10:100:10"], ["mems+sm", "vn+mems+sm"], 250, None),
    "sweep short, 2000 runs": (["sm.interval_s=5,10"], ["mems+sm", "vn+mems+sm"], 2000, SHORT),
    "sweep short, one-cell chunks": (["imu.grade=10:200:10"], ["mems+sm"], 50, SHORT),
}
RUNS = {  # name: (model, runs, phases)
    "run mems+sm, 2 runs": ("mems+sm", 2, None),
    "run mems+sm, 1000 runs": ("mems+sm", 1000, None),
    "run vn+mems+sm, 2 runs": ("vn+mems+sm", 2, None),
    "run vn+mems+sm, 1000 runs": ("vn+mems+sm", 1000, None),
    "run eskf, 1 run": ("eskf", 1, None),
    "run eskf, 40 runs": ("eskf", 40, None),
    "run short mems+sm, 20000 runs": ("mems+sm", 20000, SHORT),
    "run short eskf, 500 runs": ("eskf", 500, SHORT),
}
CRITICALS = {  # name: (command, --vary cases, runs, targets, grid, models)
    "critical accuracy, 1 case, 5 runs": ("accuracy", ["sm.interval_s=20"], 5, [100.0], None, None),
    "critical accuracy, 7 cases, 100 runs": ("accuracy", ["sm.interval_s=5,10,20,40,60,80,100"], 100, [10.0, 30.0, 50.0], None, None),
    "critical time, 1 case, 5 runs": ("time", ["imu.grade=100"], 5, None, [10.0 * k for k in range(1, 41)], None),
    "critical time, 3 cases, 100 runs": ("time", ["sm.accuracy_m=10,30,50"], 100, None, [10.0 * k for k in range(1, 41)], None),
    "critical interval, 5 runs": ("interval", [], 5, [50.0], [5.0 * k for k in range(1, 41)], ["mems+sm", "vn+mems+sm"]),
    "critical interval, 200 runs": ("interval", [], 200, [30.0, 50.0], [5.0 * k for k in range(1, 41)], ["mems+sm", "vn+mems+sm"]),
    "critical grade, 5 runs": ("grade", [], 5, [50.0], [10.0 * k for k in range(1, 31)], ["mems+sm", "vn+mems+sm"]),
    "critical grade, 100 runs": ("grade", [], 100, [50.0], [10.0 * k for k in range(1, 31)], ["mems+sm", "vn+mems+sm"]),
}
CASES = list(SWEEPS) + list(RUNS) + list(CRITICALS)


def _warm() -> None:
    """Imports, compiled kernels and the per-process caches a command's start pays anyway."""
    import navtrade
    from navtrade.experiments import executors
    from navtrade.experiments.montecarlo import simulate
    from navtrade.experiments.sweep import build_grid, parse_vary

    warm = navtrade.load_scenario(overrides={"trajectory.phases": SHORT, "montecarlo.runs": 2})
    executors.run(build_grid(warm, parse_vary(["sm.interval_s=7"]), ["vn+mems+sm", "eskf"]))
    simulate(warm.with_overrides({"fusion.model": "vn+mems+sm"}), keep_runs=1)


def _sweep(name: str):
    import navtrade
    from navtrade.experiments import executors, plan
    from navtrade.experiments.sweep import build_grid, parse_vary

    vary, models, runs, phases = SWEEPS[name]
    overrides = {"montecarlo.runs": runs} | ({"trajectory.phases": phases} if phases else {})
    grid = build_grid(navtrade.load_scenario(overrides=overrides), parse_vary(vary), models)
    chunks = plan.plan(grid)
    return f"{len(grid.cells)} cells, {len(chunks)} chunks", plan.grid_work(grid, chunks), lambda: executors.run(grid)


def _run(name: str):
    import navtrade
    from navtrade.experiments import plan
    from navtrade.experiments.montecarlo import simulate

    model, runs, phases = RUNS[name]
    overrides = {"montecarlo.runs": runs, "fusion.model": model} | ({"trajectory.phases": phases} if phases else {})
    sc = navtrade.load_scenario(overrides=overrides)
    # as `navtrade run` without --out (--out adds the 3-sigma bounds: a lincov pass the estimate leaves out)
    return f"{runs} runs", plan.scenario_work(sc), lambda: simulate(sc, keep_runs=1, bounds=False)


def _critical(name: str):
    import navtrade
    from navtrade.analysis import critical, inverse
    from navtrade.experiments.sweep import parse_vary

    command, vary, runs, targets, grid, models = CRITICALS[name]
    done = [0]

    def count(n: int = 1) -> None:
        done[0] += n

    base = navtrade.load_scenario(overrides={"montecarlo.runs": runs})
    axes = parse_vary(vary)
    cases = [dict(zip(axes, combo)) for combo in __import__("itertools").product(*axes.values())]
    if command == "accuracy":
        estimate = critical.accuracy_work([base.with_overrides(c) for c in cases], targets)
        work = lambda: critical.critical_accuracy(base, cases, targets, progress=count)  # noqa: E731
    elif command == "time":
        estimate = critical.time_work(base, cases, grid)
        work = lambda: critical.critical_time(base, cases, grid, progress=count)  # noqa: E731
    else:
        estimate = critical.inverse_work(base, cases, models, inverse.SWEPT[command][0], grid, len(targets))
        work = lambda: inverse.critical_inverse(base, command, cases, models, targets, grid, progress=count)  # noqa: E731
    evals = "" if command == "time" else f", {{}} evals"  # critical time's progress counts runs, not evaluations
    return (lambda: f"{len(cases) or 1} cases, {runs} runs" + evals.format(done[0])), estimate, work


def one(name: str) -> dict:
    import navtrade

    _warm()
    what, work_units, work = (_sweep if name in SWEEPS else _run if name in RUNS else _critical)(name)
    navtrade.clear_caches()  # as the command finds them (critical accuracy's pilot ran its first runs)
    cpu = time.process_time()
    work()
    cpu = time.process_time() - cpu
    estimate = work_units.seconds
    return {"case": name, "work": what() if callable(what) else what, "estimate_s": round(estimate, 2), "cpu_s": round(cpu, 2),
            "measured_over_estimate": round(cpu / estimate, 2), "units": dict(work_units)}


def measure(name: str, repeat: int) -> dict | None:
    """The case in ``repeat`` fresh processes; the one with the least CPU time."""
    best = None
    for _ in range(repeat):
        out = subprocess.run([sys.executable, __file__, "--one", name], capture_output=True, text=True)
        if out.returncode != 0:
            print(f"{name:40} failed: {out.stderr.strip().splitlines()[-1:]}", flush=True)
            return None
        r = json.loads(out.stdout.strip().splitlines()[-1])
        best = r if best is None or r["cpu_s"] < best["cpu_s"] else best
    return best


def calibrate(results: list[dict], pull: float = 0.1, within: float = 10.0) -> dict[str, float]:
    """New ``plan.UNIT_COST_S``: one factor per unit, least squares on CPU/estimate - 1 over
    the cases, with ``pull`` (f_unit - f_common) rows that tie units few cases exercise to the
    rest, each factor ``within`` 10x of 1 (a unit the cases cannot tell from another keeps a
    plausible cost instead of 0)."""
    import numpy as np
    from scipy.optimize import lsq_linear

    from navtrade.experiments.plan import UNIT_COST_S

    units = list(UNIT_COST_S)
    rows = [[UNIT_COST_S[u] * r["units"].get(u, 0.0) / max(r["cpu_s"], 1e-3) for u in units] + [0.0] for r in results]
    rows += [[pull * (j == k) for j in range(len(units))] + [-pull] for k in range(len(units))]
    target = [1.0] * len(results) + [0.0] * len(units)
    bounds = ([1 / within] * len(units) + [0.0], [within] * len(units) + [np.inf])
    factors = lsq_linear(np.array(rows), np.array(target), bounds=bounds).x
    return {u: float(f"{UNIT_COST_S[u] * f:.2g}") for u, f in zip(units, factors[:-1])}


def main(selected: list[str], repeat: int = 1, fit: bool = False, jobs: int = 1, save: str | None = None) -> None:
    print(f"{os.cpu_count()} CPUs, load average before: {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    print(f"{'case':40} {'work':>30} {'est s':>7} {'cpu s':>7} {'cpu/est':>7}")
    names = [name for name in CASES if not selected or any(s in name for s in selected)]
    results = []
    # cases side by side (--jobs) share the cores: CPU time, not wall time, is what is compared;
    # the long critical cases (most runs) start first
    longest_first = sorted(names, key=lambda name: -CRITICALS[name][2] if name in CRITICALS else 0)
    with ThreadPoolExecutor(jobs) as pool:
        started = {name: pool.submit(measure, name, repeat) for name in longest_first}
        for r in (started[name].result() for name in names):
            if r is None:
                continue
            results.append(r)
            print(f"{r['case']:40} {r['work']:>30} {r['estimate_s']:7.2f} {r['cpu_s']:7.2f} "
                  f"{r['measured_over_estimate']:7.2f}", flush=True)
    ratios = [r["measured_over_estimate"] for r in results]
    print(f"load average after: {' '.join(f'{x:.1f}' for x in os.getloadavg())}; "
          f"cpu/est from {min(ratios, default=float('nan')):.2f} to {max(ratios, default=float('nan')):.2f} (promised: 0.5-2)")
    if save:
        with open(save, "w") as file:
            json.dump(results, file, indent=1)
    if fit and results:
        costs = calibrate(results)
        print("UNIT_COST_S = {  # the values to paste into src/navtrade/experiments/plan.py")
        for unit, cost in costs.items():
            mantissa, exponent = f"{cost:.1e}".split("e")
            print(f"    {unit!r}: {mantissa.removesuffix('.0')}e{int(exponent)},")
        print("}")
        for r in results:
            refit = sum(costs[u] * n for u, n in r["units"].items())
            print(f"{r['case']:40} cpu/est with it: {r['cpu_s'] / refit:.2f}")


if __name__ == "__main__":
    args = sys.argv[1:]
    if len(args) == 2 and args[0] == "--one":
        print(json.dumps(one(args[1])))
    else:
        def option(flag: str, default: int) -> int:
            return int(args[args.index(flag) + 1]) if flag in args else default

        valued = ("--repeat", "--jobs", "--save")
        names = [a for i, a in enumerate(args) if a not in valued + ("--calibrate",) and (i == 0 or args[i - 1] not in valued)]
        main(names, option("--repeat", 3 if "--calibrate" in args else 1), "--calibrate" in args, option("--jobs", 1),
             args[args.index("--save") + 1] if "--save" in args else None)
