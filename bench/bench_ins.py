"""The compiled INS and Monte Carlo against a straightforward per-step reference, in the same run.

Prints, for the paper preset (10 000 IMU steps per run):

* INS per run: the per-step reference (numpy, one run and one IMU step at a time, on the
  IMU errors already drawn) and the compiled loop with the IMU errors generated inside it
  (``ins.navigate``, all runs at once), per mechanization, and their largest difference;
* ``montecarlo.simulate`` (what ``navtrade run`` calls) per run by model and mechanization,
  amortized over ``--runs`` runs (the truth and the gains, shared by all runs, computed
  first), beside the whole run of the model done one step at a time (``bench/reference.py``:
  IMU errors, INS, each filter's predict at every sample and its updates; checked equal to
  the package's errors) and their ratio, the two measured in turn, 3 times each (medians);
  wgs84 against the local-level reference (there is no per-step wgs84 reference: a lower bound);
* peak memory (RSS) of ``navtrade run`` in a fresh process per model and run count;
* compile time on the first call (empty numba cache) against a cached first call;
* CLI start-up: median wall and CPU seconds of ``navtrade --help`` / ``run --help``;
* beside the timings, the share of CPU time the hypervisor stole meanwhile (/proc/stat): on
  this 2-vCPU VM it has ranged from 0 to ~30 %, and a parallel loop slows by what its cores lose;
* with ``--before REV``: wall and CPU seconds of whole commands (``--commands``, default the full
  ``reproduce`` and the critical-value commands) at git revision REV, checked out in a
  temporary ``git worktree``, and at this tree, in turn, ``--repeats`` times each (medians and the
  wall-time range), after an untimed ``run`` of each model in both trees (``WARM_UP``: their numba
  caches filled, and their bytecode, so neither pays compilation in the figures).

Usage: ``python bench/bench_ins.py [--runs 1000] [--memory-runs 1000 10000] [--before 1986420]``;
``--before 1986420 --sections`` (no section named) times the whole commands alone
(``--commands ... --repeats N`` to choose them and their repeats).
"""

import argparse
import os
import resource
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

import navtrade
import reference as per_step  # bench/reference.py
from navtrade import ins
from navtrade.experiments import montecarlo as mc
from navtrade.sensors import imu as imu_model

MECHANIZATIONS = ("kinematic", "local-level", "wgs84")
MODELS = ("mems", "mems+sm", "vn+mems+sm", "eskf")
SECTIONS = ("ins", "run", "memory", "compile", "startup")
# the revision before issue 13 (parent of its first commit, 25ed3f6)
BEFORE = "1986420"
# untimed, in each tree first: compiles (or loads) every model's kernels, as an installation's first use does
WARM_UP = tuple(f"run --model {model} --runs 64 --json" for model in ("mems", "mems+sm", "vn+mems+sm", "eskf"))
COMMANDS = ("reproduce --out {out}", "critical accuracy --json", "critical time --json",
            "critical interval --target-error-m 50 --json", "critical grade --target-error-m 50 --json")


def ins_costs(runs):
    """Per-run seconds of the reference INS (median of 3 runs) and of the compiled INS with
    its errors generated in the loop, and the largest difference of their positions, per
    mechanization (the reference integrates the flat-earth recursions; wgs84 is timed only)."""
    rows = {}
    for name in MECHANIZATIONS:
        scenario = navtrade.load_scenario().with_overrides({"ins.mechanization": name})
        truth = mc.truth_of(scenario)
        model = imu_model.error_model(scenario.imu, truth.imu_step_s, scenario.montecarlo.seed,
                                      np.arange(runs))
        ins.navigate(truth, model, every=truth.step_ratio, attitude=False)  # compiled or loaded from the cache
        times, worst = [], float("nan")
        if name != "wgs84":
            gyro, accel = mc.imu_errors(scenario, np.arange(3))
            C0, v0, p0 = truth.mechanization.initial_state(truth)
            worst = 0.0
            for r in range(3):
                t = time.perf_counter()
                reference = per_step.ins_run(name, C0, v0, p0, truth.delta_theta_b + gyro[r], truth.delta_v_b + accel[r],
                                          truth.imu_step_s)
                times.append(time.perf_counter() - t)
                compiled = ins.integrate(truth, gyro[r : r + 1], accel[r : r + 1]).position[0]
                worst = max(worst, float(np.abs(reference - compiled).max()))
        t = time.perf_counter()
        ins.navigate(truth, model, every=truth.step_ratio, attitude=False)
        rows[name] = statistics.median(times) if times else float("nan"), (time.perf_counter() - t) / runs, worst
    return rows


def run_costs(model, mechanization, reference_mechanization, runs, repeats=3):
    """Per-run seconds of the model one step at a time (``bench/reference.py``, on the
    ``reference_mechanization``) and of ``simulate`` (as ``navtrade run``) amortized over
    ``runs`` runs, measured in turn (a reference run, then a ``simulate`` call, ``repeats``
    times: the two see the same state of the VM, whose speed drifts by +-30 % within
    minutes), medians; and the largest difference of the reference's position errors from
    the package's, m (NaN for a wgs84 row: there is no per-step wgs84 reference).

    ``simulate``'s truth and gain schedules, shared by all runs, and its compiled loops (the
    serial build of short chunks and the threaded one; compiled here on an empty numba
    cache) come from a 32-run call first."""
    scenario = navtrade.load_scenario().with_overrides(
        {"fusion.model": model, "ins.mechanization": mechanization, "montecarlo.runs": runs})
    reference = scenario.with_overrides({"ins.mechanization": reference_mechanization})
    mc.simulate(scenario.with_overrides({"montecarlo.runs": 32}), keep_runs=1)
    reference_s, simulate_s, worst = [], [], 0.0
    for r in range(repeats):
        clock = {}
        errors_n = per_step.run(reference, r, clock)
        reference_s.append(sum(clock.values()))
        worst = max(worst, float(np.abs(errors_n - mc.position_errors(reference, np.array([r]))[0]).max()))
        t = time.perf_counter()
        mc.simulate(scenario, keep_runs=1)
        simulate_s.append((time.perf_counter() - t) / runs)
    worst = worst if mechanization == reference_mechanization else float("nan")
    return statistics.median(reference_s), statistics.median(simulate_s), worst


def peak_rss_mb(model, runs):
    """Peak RSS of ``navtrade run`` in a fresh process, MB (VmHWM: ``ru_maxrss`` of a child
    keeps its parent's peak from before the exec)."""
    code = ("import sys; from navtrade.cli import app; "
            f"app(['run', '--model', '{model}', '--runs', '{runs}', '--json'], standalone_mode=False); "
            "sys.stderr.write(str(int(open('/proc/self/status').read().split('VmHWM:')[1].split()[0]) / 1024))")
    out = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True)
    return float(out.stderr.strip().splitlines()[-1])


def first_call_s(cache_dir):
    code = ("import time, numpy as np, navtrade; from navtrade import ins; "
            "from navtrade.experiments import montecarlo as mc; "
            "from navtrade.sensors import imu; s = navtrade.load_scenario(); t = mc.truth_of(s); "
            "m = imu.error_model(s.imu, t.imu_step_s, 0, np.arange(1)); "
            "t0 = time.perf_counter(); ins.navigate(t, m); print(time.perf_counter() - t0)")
    env = {**os.environ, "NUMBA_CACHE_DIR": cache_dir}
    return float(subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True).stdout)


def _timed_child(args, **kwargs) -> tuple[float, float]:
    """Wall and CPU seconds (user + system) of one child process."""
    before, t = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    subprocess.run(args, check=True, capture_output=True, **kwargs)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime


def startup_s(args, repeats=9):
    wall, cpu = zip(*(_timed_child([sys.executable, "-m", "navtrade", *args]) for _ in range(repeats)))
    return statistics.median(wall), statistics.median(cpu)


def command_s(src: Path, command: str) -> tuple[float, float]:
    """Wall and CPU seconds of one ``navtrade`` command run from the package at ``src``."""
    with tempfile.TemporaryDirectory() as out:
        env = {**os.environ, "PYTHONPATH": str(src)}
        args = shlex.split(command.format(out=Path(out) / "report"))
        return _timed_child([sys.executable, "-m", "navtrade", *args], env=env, cwd=out)


def _cpu_ticks() -> tuple[int, int] | None:
    """(steal, total) jiffies of all CPUs from /proc/stat (Linux), or None."""
    try:
        fields = [int(v) for v in Path("/proc/stat").read_text().split("\n", 1)[0].split()[1:]]
    except (OSError, ValueError):
        return None
    return fields[7] if len(fields) > 7 else 0, sum(fields[:8])


def steal_percent(start: tuple[int, int] | None) -> str:
    """The share of CPU time the hypervisor took from this VM since ``start`` (:func:`_cpu_ticks`):
    on a shared VM a parallel loop slows by what its cores lose, a serial one by less."""
    end = _cpu_ticks()
    if start is None or end is None or end[1] == start[1]:
        return "n/a"
    return f"{100 * (end[0] - start[0]) / (end[1] - start[1]):.0f} %"


def _compile_bytecode(src: Path) -> None:
    """Write the ``.pyc`` files of a tree, as a first import does where Python may write them
    (a shell with ``PYTHONDONTWRITEBYTECODE`` set would otherwise compile every module of the
    package in every process: ~0.2-0.3 s of each command's start-up here)."""
    env = {key: value for key, value in os.environ.items() if key != "PYTHONDONTWRITEBYTECODE"}
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(src)], check=True, env=env)


def before_after(revision: str, commands, repeats: int) -> None:
    here = Path(__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory() as tmp:
        tree = Path(tmp) / "before"
        subprocess.run(["git", "-C", str(here), "worktree", "add", "--detach", str(tree), revision], check=True,
                       capture_output=True)
        try:
            for src in (tree / "src", here / "src"):  # both numba caches filled before the clock starts
                _compile_bytecode(src)
                for command in WARM_UP:
                    command_s(src, command)
            print(f"\nwhole commands, wall / CPU s: before = {revision} (git worktree), after = this tree; the median "
                  f"of {repeats} runs, before and after in turn; wall range; load average (1 min) at the start; "
                  f"CPU time stolen by the hypervisor")
            print(f"{'command':46s} {'before s':>13s} {'after s':>13s} {'speed-up':>13s} {'wall range s':>19s} {'load':>5s} "
                  f"{'steal':>6s}")
            for command in commands:
                load, ticks = os.getloadavg()[0], _cpu_ticks()
                before, after = [], []
                for _ in range(repeats):
                    before.append(command_s(tree / "src", command))
                    after.append(command_s(here / "src", command))
                (wall0, cpu0), (wall1, cpu1) = ((statistics.median(w), statistics.median(c)) for w, c in
                                                (zip(*before), zip(*after)))
                spread = f"{min(w for w, _ in before):.1f}-{max(w for w, _ in before):.1f} {min(w for w, _ in after):.1f}-{max(w for w, _ in after):.1f}"
                print(f"{command.replace(' --out {out}', ''):46s} {wall0:6.1f} {cpu0:6.1f} {wall1:6.1f} {cpu1:6.1f} "
                      f"{wall0 / wall1:5.1f}x {cpu0 / cpu1:5.1f}x {spread:>19s} {load:5.1f} {steal_percent(ticks):>6s}")
        finally:
            subprocess.run(["git", "-C", str(here), "worktree", "remove", "--force", str(tree)], check=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=1000)
    parser.add_argument("--memory-runs", type=int, nargs="*", default=[1000, 10_000])
    parser.add_argument("--before", help=f"git revision to time whole commands against (the pre-issue-13 one: {BEFORE})")
    parser.add_argument("--commands", nargs="*", default=list(COMMANDS), help="navtrade commands for --before")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each command for --before (medians)")
    parser.add_argument("--sections", nargs="*", default=list(SECTIONS), choices=SECTIONS, help="what to measure")
    opts = parser.parse_args()
    print(f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {opts.runs} runs")

    if "ins" in opts.sections:
        ins_table(opts.runs)
    if "run" in opts.sections:
        run_table(opts.runs)
    if "memory" in opts.sections:
        memory_table(opts.memory_runs)
    if "compile" in opts.sections:
        with tempfile.TemporaryDirectory() as cache_dir:
            cold, warm = first_call_s(cache_dir), first_call_s(cache_dir)
        print(f"\nfirst INS call in a fresh process: {cold:.2f} s with an empty numba cache (compiling), {warm:.2f} s cached")
    if "startup" in opts.sections:
        _compile_bytecode(Path(__file__).resolve().parents[1] / "src")
        for args in (["--help"], ["run", "--help"]):
            wall, cpu = startup_s(args)
            print(f"navtrade {' '.join(args):11s} start-up: median wall {wall:.3f} s, cpu {cpu:.3f} s (9 runs)")
    if opts.before:
        before_after(opts.before, opts.commands, opts.repeats)


def ins_table(runs):
    print("\nINS per run (paper flight, 10 000 IMU steps)")
    print(f"{'mechanization':14s} {'reference ms':>13s} {'compiled ms':>12s} {'ratio':>8s} {'max |dp| m':>11s}")
    for name, (reference, compiled, worst) in ins_costs(runs).items():
        print(f"{name:14s} {1e3 * reference:13.1f} {1e3 * compiled:12.3f} {reference / compiled:8.0f} {worst:11.2e}")


def run_table(runs):
    print(f"\nnavtrade run (montecarlo.simulate) per run, amortized over {runs} runs, against the model "
          "run one step at a time (bench/reference.py; wgs84 against the local-level reference)")
    print(f"{'model':12s} {'mechanization':14s} {'reference ms':>13s} {'ms/run':>8s} {'ratio':>8s} {'max |dp| m':>11s} "
          f"{'steal':>6s}")
    for model in MODELS:
        for name in MECHANIZATIONS:
            ticks = _cpu_ticks()
            ref, cost, worst = run_costs(model, name, "local-level" if name == "wgs84" else name, runs)
            print(f"{model:12s} {name:14s} {1e3 * ref:13.1f} {1e3 * cost:8.2f} {ref / cost:8.0f} {worst:11.2e} "
                  f"{steal_percent(ticks):>6s}")


def memory_table(run_counts):
    print(f"\npeak memory of navtrade run (paper preset) in a fresh process, load average {os.getloadavg()[0]:.1f}")
    for model in ("mems+sm", "vn+mems+sm", "eskf"):
        for runs in run_counts:
            print(f"{model:12s} {runs:6d} runs  {peak_rss_mb(model, runs):8.0f} MB")


if __name__ == "__main__":
    main()
