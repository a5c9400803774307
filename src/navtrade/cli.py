"""Command line: ``navtrade run | sweep | critical | verify | reproduce | demo | sm``.

A thin layer over the Python API. Every input is validated before any work: bad
input (including option-parser errors such as ``--runs 2.5``) exits with status 2
and one line on stderr naming the key or option, the value and what is allowed.
User text is never interpreted as Rich markup and control characters are printed
escaped, so a message stays one line whatever a key or path contains. Output paths
are checked for kind and writability before computing; results are written
atomically. ``--json`` never carries NaN or infinity: such a value is ``null`` and
``"nulls"`` says why.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import re
import sys
from pathlib import Path
from typing import Annotated, Any, Optional

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from rich.text import Text
from typer._click import exceptions as click_errors  # typer >= 0.29 vendors click: its errors live here
from typer.core import TyperGroup

from navtrade import labels
from navtrade._files import atomic_write, atomic_write_text, check_input, check_output
from navtrade.choices import FUSION_MODELS, METRICS
from navtrade.errors import ScenarioError

# numpy, pydantic and the configuration load inside the commands: ``--help`` needs only typer
# and rich (docs/performance.md, "CLI start-up")

stderr = Console(stderr=True, highlight=False)
_CONTROL = re.compile(r"[\x00-\x1f\x7f-\x9f\u2028\u2029\u202a-\u202e\u2066-\u2069]")


def plain(text: object) -> str:
    """``text`` as one printable line: control and bidi characters escaped (``\\x1b``, ``\\n``)."""
    return _CONTROL.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), str(text))


def say(message: object, style: str | None = None) -> None:
    """One line on stderr, never parsed as markup."""
    stderr.print(Text(plain(message), style=style or ""), soft_wrap=True)


def fail(message: object, code: int = 2) -> None:
    """``error: MESSAGE`` (one line) on stderr, then exit ``code``."""
    stderr.print(Text("error: ", style="red") + Text(plain(message)), soft_wrap=True)
    raise typer.Exit(code)


class OneLineErrors(TyperGroup):
    """Option-parser errors (``--runs 2.5``, unknown options) as the same one line, exit 2."""

    def get_help_option(self, ctx):
        option = super().get_help_option(ctx)
        if option is not None:
            # typer coerces a flag left at None through pydantic (~0.15 s of imports at
            # ``navtrade run --help``); a bool default skips that
            option.default = False
        return option

    def main(self, args=None, prog_name=None, complete_var=None, standalone_mode=True, **extra):
        if not standalone_mode:
            return super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        try:
            code = super().main(args, prog_name, complete_var, standalone_mode=False, **extra)
        except click_errors.NoArgsIsHelpError as err:
            typer.echo(err.ctx.get_help())
            sys.exit(0)
        except click_errors.ClickException as err:
            message = err.format_message()
            given = _given(sys.argv[1:] if args is None else list(args), getattr(err, "param", None))
            if given is not None:
                message = f"{message} (got {given!r})"
            if isinstance(err, click_errors.UsageError) and err.ctx is not None and err.ctx.command_path:
                message = f"{err.ctx.command_path}: {message}"
            stderr.print(Text("error: ", style="red") + Text(plain(message)), soft_wrap=True)
            sys.exit(err.exit_code)
        except typer.Abort:
            say("aborted")
            sys.exit(1)
        sys.exit(code if isinstance(code, int) else 0)


def _given(args: list[str], param) -> str | None:
    """The text given for ``param`` on the command line (the parser's message may omit it):
    its last occurrence, the one the parser keeps."""
    opts = getattr(param, "opts", None) if getattr(param, "param_type_name", "") == "option" else None
    given = None
    for i, arg in enumerate(args or ()):
        for opt in opts or ():
            if arg == opt and i + 1 < len(args):
                given = args[i + 1]
            elif arg.startswith(opt + "="):
                given = arg[len(opt) + 1 :]
    return given


app = typer.Typer(cls=OneLineErrors, add_completion=False, rich_markup_mode=None, no_args_is_help=True, pretty_exceptions_enable=False,
                  context_settings={"help_option_names": ["-h", "--help"]},
                  help="Trade studies for MEMS INS + visual odometry + scene matching navigation.")


def _version(value: bool) -> None:
    if value:
        from navtrade import __version__

        sys.stdout.write(f"navtrade {__version__}\n")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[bool, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")] = False,
) -> None:
    """Trade studies for MEMS INS + visual odometry + scene matching navigation."""

ScenarioArg = Annotated[Optional[Path], typer.Argument(help="Scenario TOML, merged over the preset.")]
PresetOpt = Annotated[str, typer.Option("--preset", help="Built-in preset: paper, physical.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="KEY=VALUE scenario override, repeatable.")]
RunsOpt = Annotated[Optional[int], typer.Option("--runs", help="Monte Carlo runs (montecarlo.runs, 1..10 000 000).")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed (montecarlo.seed, 0..2^63-1).")]
SmFromOpt = Annotated[Optional[Path], typer.Option("--sm-from", help="Take SM accuracy, outliers and time from an `sm eval` eval.json.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
YesOpt = Annotated[bool, typer.Option("--yes", help="Run work whose estimated cost exceeds the limit (30 min on one core).")]
EngineOpt = Annotated[str, typer.Option("--engine", help="mc (Monte Carlo) | lincov (exact linear covariance analysis).")]
CriticalEngineOpt = Annotated[str, typer.Option("--engine", help="mc | lincov | both (lincov value, Monte Carlo interval).")]
FolderOpt = Annotated[Optional[str], typer.Option("--out", help="Folder for the figure and table.")]


@contextlib.contextmanager
def user_errors():
    """Turn input errors into one line on stderr and exit status 2."""
    try:
        yield
    except ScenarioError as err:
        fail(err)


def _check_engine(engine: str, allowed: tuple[str, ...]) -> None:
    if engine not in allowed:
        raise ScenarioError(f"--engine {engine!r}: must be one of {', '.join(allowed)}")


def json_line(obj: dict) -> str:
    """One JSON line: non-finite numbers become null, listed with why under ``"nulls"``."""
    import numpy as np

    nulls: dict[str, str] = {}

    def clean(node: Any, path: str) -> Any:
        if isinstance(node, dict):
            return {k: clean(v, f"{path}.{k}" if path else str(k)) for k, v in node.items()}
        if isinstance(node, (list, tuple)):
            return [clean(v, f"{path}[{i}]") for i, v in enumerate(node)]
        if isinstance(node, (float, np.floating)) and not math.isfinite(node):
            nulls[path] = f"{float(node)} is not a number JSON can carry (undefined for these runs)"
            return None
        return node.item() if isinstance(node, np.generic) else node

    cleaned = clean(obj, "")
    if nulls:
        cleaned["nulls"] = nulls
    return json.dumps(cleaned, allow_nan=False)


def number_list(option: str, text: str, at_least: int = 1, zero_ok: bool = False) -> list[float]:
    """Finite numbers > 0 (``zero_ok``: >= 0) from a list ``10,30,50`` or range ``start:stop:step``."""
    from navtrade.experiments.sweep import parse_spec

    values = parse_spec("", text, option=option)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0 or (v == 0 and not zero_ok):
            raise ScenarioError(f"{option} {text}: {v!r} is not a finite number {'>=' if zero_ok else '>'} 0")
    if len(values) < at_least:
        raise ScenarioError(f"{option} {text}: needs at least {at_least} values")
    return [float(v) for v in values]


def scenario_from_options(scenario, preset, set_, runs=None, seed=None, model=None, sm_from=None):
    from navtrade.config import load_scenario, parse_assignments

    overrides = parse_assignments(set_)
    for key, value, flag in (("montecarlo.runs", runs, "--runs"), ("montecarlo.seed", seed, "--seed"), ("fusion.model", model, "--model")):
        if value is not None:
            if key in overrides:  # one would silently win, and its value would go unchecked
                raise ScenarioError(f"{flag} {value} and --set {key}={overrides[key]!r}: both set {key}; give one of them")
            overrides[key] = value
    sc = load_scenario(scenario, preset=preset, overrides=overrides, sm_from=sm_from)
    if sm_from is not None:
        from navtrade.config import read_sm_eval, sm_overrides_from_eval

        latency_s = read_sm_eval(sm_from).latency_s
        step_s = sc.trajectory.step_s
        if "sm.interval_s" in overrides:
            implied_s = sm_overrides_from_eval(sm_from, step_s)["sm.interval_s"]
            why = f"--set wins over the eval; its latency {latency_s:g} s would give {implied_s:g} s"
        else:
            why = (f"the matcher's latency {latency_s:g} s rounded up to the {step_s:g} s step: "
                   "a fix cannot come faster than it is computed")
        stderr.print(
            f"--sm-from {sm_from}: sm.accuracy_m = {sc.sm.accuracy_m:g} m, sm.outlier_probability = "
            f"{sc.sm.outlier_probability:g}, sm.interval_s = {sc.sm.interval_s:g} s ({why})",
            highlight=False, soft_wrap=True)
    return sc


@contextlib.contextmanager
def progress_bar(description: str, total: int | None, enabled: bool = True):
    """A rich progress bar on stderr; yields ``advance(n)``."""
    if enabled and not stderr.is_terminal:  # logs (make demo, CI): a line every few percent
        yield _progress_lines(description, total)
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    columns = (TextColumn("{task.description}", markup=False), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=stderr, transient=True, disable=not enabled) as bar:
        task = bar.add_task(plain(description), total=total)
        yield lambda n=1: bar.advance(task, n)


PROGRESS_LINE_FRACTION = 0.05
PROGRESS_LINE_S = 30.0
"""Without a terminal: a progress line per 5 % of a known total, or every 30 s of an unknown one."""


def _progress_lines(description: str, total: int | None):
    """``advance(n)`` printing ``description: done/total (pct), elapsed, remaining`` lines on stderr."""
    import time

    start = time.monotonic()
    state = {"done": 0, "next": PROGRESS_LINE_FRACTION, "last": start}

    def advance(n: int = 1) -> None:
        state["done"] += n
        now = time.monotonic()
        elapsed = now - start
        if total:
            fraction = state["done"] / total
            if fraction < state["next"] and state["done"] < total:
                return
            state["next"] = (math.floor(fraction / PROGRESS_LINE_FRACTION) + 1) * PROGRESS_LINE_FRACTION
            remaining = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
            line = f"{description}: {state['done']:g}/{total} ({fraction:.0%}), {elapsed:.0f} s elapsed, ~{remaining:.0f} s remaining"
        else:
            if now - state["last"] < PROGRESS_LINE_S:
                return
            line = f"{description}: {state['done']:g} done, {elapsed:.0f} s elapsed"
        state["last"] = now
        say(line)

    return advance


RUN_KEYS = METRICS  # the metric keys, defined once in navtrade.choices


def _csv_text(header: list[str], rows) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(header)
    writer.writerows(rows)
    return buffer.getvalue()


def write_timeseries(ds, out: Path) -> None:
    err = ds.error_n.isel(run=0).values
    mean_abs = ds.mean_abs_error_n.values
    rows = ([f"{t:.6g}", f"{e[0]:.6g}", f"{e[1]:.6g}", f"{e[2]:.6g}", f"{m[0]:.6g}", f"{m[1]:.6g}"]
            for t, e, m in zip(ds.time.values, err, mean_abs))
    header = ["t_s", "err_x_m", "err_y_m", "err_z_m", "mean_abs_err_x_m", "mean_abs_err_y_m"]
    atomic_write_text(out / "timeseries.csv", _csv_text(header, rows))


def _cell(value: Any) -> Text:
    return Text("none in range" if value is None else _fmt(value))


def metrics_table(rows: dict[str, dict[str, float]], title: str) -> Table:
    table = Table(title=Text(plain(title)))
    table.add_column("model", no_wrap=True, min_width=max(map(len, rows), default=5))  # never "vn+mem…"
    for key in RUN_KEYS:
        table.add_column(escape(key.removesuffix("_m").replace("_", " ") + " [m]"), justify="right")  # [m] is not markup
    for model, metrics in rows.items():
        table.add_row(Text(plain(model)), *(Text("n/a" if metrics[k] is None else f"{metrics[k]:.2f}") for k in RUN_KEYS))
    return table


def _save_figure(fig, path: Path, title: str) -> None:
    """Every CLI figure goes through here, titled (:func:`navtrade.labels.scenario_title`)."""
    from navtrade import plots

    buffer = io.BytesIO()
    plots.save(fig, buffer, title, format=path.suffix.lstrip(".") or "png")
    atomic_write(path, lambda fh: fh.write(buffer.getvalue()))


def _simulate_with_progress(scenario, enabled: bool, fix_records: list | None = None, keep_runs: int = 1,
                            bounds: bool = False):
    from navtrade.experiments.montecarlo import simulate

    with progress_bar(f"{scenario.fusion.model}", scenario.montecarlo.runs, enabled) as advance:
        return simulate(scenario, progress=advance, keep_runs=keep_runs, fix_records=fix_records, bounds=bounds)


@app.command()
def run(
    scenario: ScenarioArg = None,
    preset: PresetOpt = "paper",
    model: Annotated[Optional[str], typer.Option("--model", help=" | ".join(FUSION_MODELS))] = None,
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    sm_from: SmFromOpt = None,
    out: Annotated[Optional[str], typer.Option("--out", help="Folder: write timeseries.csv, metrics.json, track.csv/.nc (truth, estimates, 3-sigma bounds), error_time.png, ground_track.png.")] = None,
    keep_runs: Annotated[int, typer.Option("--keep-runs", min=1, help="Runs whose estimates --out writes (track.csv/.nc, ground track); every run enters the statistics.")] = 1,
    json_: JsonOpt = False,
    engine: EngineOpt = "mc",
    yes: YesOpt = False,
) -> None:
    """Simulate one scenario with Monte Carlo runs and report its position error."""
    from navtrade.experiments import plan

    in_loop = False
    with user_errors():
        _check_engine(engine, ("mc", "lincov"))
        sc = scenario_from_options(scenario, preset, set_, runs, seed, model, sm_from)
        out_dir = check_output(out, "folder") if out is not None else None
        if keep_runs > sc.montecarlo.runs:
            raise ScenarioError(f"--keep-runs {keep_runs}: more than the {sc.montecarlo.runs} runs simulated")
        in_loop = sc.sm.source == "images" and sc.fusion.model != "mems"
        if engine != "mc" and sc.sm.source == "images":
            raise ScenarioError(f"--engine {engine}: sm.source = 'images' (SM in the loop) runs with --engine mc only")
        if engine != "mc":
            return _run_lincov(sc, out_dir, json_)
        if in_loop:
            from navtrade.scenematch import inloop

            inloop.check(sc)
        plan.cost_gate(plan.scenario_cost_s(sc), f"run: {sc.montecarlo.runs} runs", yes)
    tables: list = []
    ds = _simulate_with_progress(sc, enabled=not json_, fix_records=tables if in_loop else None,
                                 keep_runs=keep_runs if out_dir is not None else 1, bounds=out_dir is not None)
    result = {"model": sc.fusion.model, "runs": sc.montecarlo.runs, "seed": sc.montecarlo.seed}
    result |= {k: float(ds[k]) for k in RUN_KEYS}
    written = "timeseries.csv, metrics.json, track.csv, track.nc, error_time.png, ground_track.png"
    if out_dir is not None:
        from navtrade import export, plots

        out_dir.mkdir(parents=True, exist_ok=True)
        write_timeseries(ds, out_dir)
        export.write_track(ds, out_dir)
        if in_loop:
            result["sm_fixes"] = inloop.write_outputs(sc, ds, tables, out_dir)
            written += ", fixes.csv, sm_map.png"
        atomic_write_text(out_dir / "metrics.json", json.dumps(json.loads(json_line(result | {"scenario": sc.to_dict()})), indent=2))
        title = labels.scenario_title(sc)
        _save_figure(plots.error_envelope(ds), out_dir / "error_time.png", title)
        _save_figure(plots.ground_track(ds), out_dir / "ground_track.png", title)
    elif in_loop:
        result["sm_fixes"] = inloop.summary(inloop.concat(tables))
    if json_:  # with the resolved inputs it used
        sys.stdout.write(json_line(result | {"scenario": sc.to_dict()}) + "\n")
    else:
        Console().print(metrics_table({sc.fusion.model: _nulled(result)}, f"{sc.name}: {sc.montecarlo.runs} runs, seed {sc.montecarlo.seed}"))
        if in_loop:
            say(f"SM fixes: {result['sm_fixes']}")
        if out_dir is not None:
            say(f"wrote {out_dir}/{written}")


def _nulled(result: dict) -> dict:
    return {k: v if not isinstance(v, float) or math.isfinite(v) else None for k, v in result.items()}


def _run_lincov(sc, out: Path | None, json_: bool) -> None:
    """``run --engine lincov``: the metrics from exact moments; --out writes the moments."""
    import numpy as np

    from navtrade.analysis import lincov
    from navtrade.experiments.engines import metrics_of

    with user_errors():
        metrics = metrics_of(sc, "lincov", std=True)
    result = {"model": sc.fusion.model, "runs": 0, "seed": sc.montecarlo.seed, "engine": "lincov"}
    result |= {k: float(metrics[k]) for k in RUN_KEYS}
    if out is not None:
        out.mkdir(parents=True, exist_ok=True)
        mom = lincov.moments(sc)
        sd = np.sqrt(np.diagonal(mom.cov_n, axis1=1, axis2=2))
        header = ["t_s", "mean_err_x_m", "mean_err_y_m", "mean_err_z_m", "sd_err_x_m", "sd_err_y_m", "sd_err_z_m"]
        rows = ([f"{t:.6g}", *(f"{v:.6g}" for v in m), *(f"{v:.6g}" for v in s)] for t, m, s in zip(mom.time_s, mom.mean_n, sd))
        atomic_write_text(out / "timeseries.csv", _csv_text(header, rows))
        atomic_write_text(out / "metrics.json", json.dumps(json.loads(json_line(result | {"scenario": sc.to_dict()})), indent=2))
    if json_:  # with the resolved inputs it used
        sys.stdout.write(json_line(result | {"scenario": sc.to_dict()}) + "\n")
    else:
        Console().print(metrics_table({sc.fusion.model: _nulled(result)}, f"{sc.name}: linear covariance analysis (no sampling)"))


def _mount_optional() -> None:
    try:  # the scene-matching commands exist only where that subpackage is present
        from navtrade.scenematch.cli import app as sm_app
    except ImportError:
        return
    app.add_typer(sm_app, name="sm")


_mount_optional()


def main() -> None:
    app()


VaryOpt = Annotated[Optional[list[str]], typer.Option("--vary", help="KEY=SPEC: a list 10,50,150 or a range start:stop:step; repeatable.")]
ModelsOpt = Annotated[Optional[list[str]], typer.Option("--model", help="Fusion model(s) to compare; repeatable.")]


@app.command()
def sweep(
    scenario: ScenarioArg = None,
    vary: VaryOpt = None,
    model: ModelsOpt = None,
    preset: PresetOpt = "paper",
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    sm_from: SmFromOpt = None,
    out: Annotated[str, typer.Option("--out", help="Result: .nc (netCDF), .csv (a row per cell) or .zarr (Zarr store: resumable, checksummed, one writer).")] = ...,
    json_: JsonOpt = False,
    executor: Annotated[str, typer.Option("--executor", help="local (in-process) | dask (dask.distributed).")] = "local",
    scheduler: Annotated[Optional[str], typer.Option("--scheduler", help="dask scheduler tcp://HOST:PORT; default: an embedded LocalCluster.")] = None,
    workers: Annotated[Optional[int], typer.Option("--workers", help="Worker processes of the embedded LocalCluster (default: CPU count).")] = None,
    yes: YesOpt = False,
    chunk_s: Annotated[float, typer.Option("--chunk-s", hidden=True, help="Target seconds per chunk.")] = 2.0,
    engine: EngineOpt = "mc",
) -> None:
    """Monte Carlo (or lincov) metrics over a grid of scenario keys and fusion models."""
    from navtrade.experiments import executors, plan
    from navtrade.experiments import sweep as sweeps

    with user_errors():
        if not out.endswith((".nc", ".zarr", ".csv")):
            raise ScenarioError(f"--out {out!r}: must end in .nc (netCDF), .zarr (Zarr store) or .csv")
        _check_engine(engine, ("mc", "lincov"))
        if engine == "lincov" and (executor != "local" or out.endswith(".zarr")):
            raise ScenarioError("--engine lincov: runs in-process (--executor local) and writes a .nc or .csv file")
        if executor not in executors.EXECUTORS:
            raise ScenarioError(f"--executor {executor!r}: must be one of {', '.join(executors.EXECUTORS)}")
        if executor == "local" and (scheduler is not None or workers is not None):
            raise ScenarioError("--scheduler/--workers: only with --executor dask")
        if workers is not None and (workers < 1 or scheduler is not None):
            raise ScenarioError(f"--workers {workers}: must be >= 1, and only for the embedded cluster (no --scheduler)")
        if not (math.isfinite(chunk_s) and 1e-3 <= chunk_s <= 3600):
            raise ScenarioError(f"--chunk-s {chunk_s}: must be a number of seconds in [0.001, 3600]")
        out_path = check_output(out, "store" if out.endswith(".zarr") else "file")
        base = scenario_from_options(scenario, preset, set_, runs, seed, sm_from=sm_from)
        axes = sweeps.parse_vary(vary)
        cells = plan.grid_cells(axes, model)
        if cells > plan.CONFIRM_ABOVE_CELLS and not yes:
            raise ScenarioError(f"sweep: {cells} cells, more than {plan.CONFIRM_ABOVE_CELLS}: add --yes to run it")
        grid = sweeps.build_grid(base, axes, model)
        if engine == "mc":
            estimate_s = plan.grid_estimate_s(grid, plan.plan(grid, chunk_s))
            plan.cost_gate(estimate_s, f"sweep: {len(grid.cells)} cells x runs = {sweeps.total_work(grid)} run-cells", yes)
        with progress_bar("sweep cells", len(grid.cells), enabled=not json_) as advance:
            if engine == "lincov":
                ds = sweeps.lincov_sweep(grid, progress=advance)
            else:
                ds = executors.run(grid, out_path, executor, scheduler, workers, chunk_s, progress=advance, log=say)
        if not out.endswith(".zarr"):
            sweeps.write(ds, out_path)
    if json_:
        summary = {
            "out": out,
            "dims": dict(ds.sizes),
            "runs": base.montecarlo.runs,
            "seed": base.montecarlo.seed,
            "mean_error_m": {"min": float(ds.mean_error_m.min(skipna=False)), "max": float(ds.mean_error_m.max(skipna=False))},
        }
        sys.stdout.write(json_line(summary) + "\n")
    else:
        Console().print(sweep_table(ds))
        say(f"wrote {out}: {dict(ds.sizes)}")


@app.command()
def verify(store: Annotated[str, typer.Argument(help="A sweep store STORE.zarr (finished, or unfinished: STORE.zarr.parts).")]) -> None:
    """Check a sweep store against its checksums (exit 0: ok, 1: it fails and is refused, 2: not a store)."""
    from navtrade.experiments import store as stores

    try:
        summary = stores.verify(store)
    except stores.StoreCorrupt as err:
        fail(err, code=1)
    except ScenarioError as err:
        fail(err)
    say(summary)


SWEEP_TABLE_ROWS = 40
"""Rows a terminal sweep table shows; the file holds them all."""


def sweep_table(ds) -> Table:
    """The swept keys, the model and the mean error with its 95 % Monte Carlo interval, a row per cell."""
    keys = [k for k in ds.mean_error_m.dims]
    frame = ds[["mean_error_m", "se_mean_error_m"]].to_dataframe().reset_index()
    exact = ds.attrs.get("engine") == "lincov"
    how = "lincov, exact" if exact else f"{ds.attrs.get('runs')} runs, 95 % interval"
    table = Table(title=f"mean horizontal position error ({how})", title_justify="left")
    for key in keys:
        unit = labels.unit(key)
        table.add_column(escape(key + (f" [{unit}]" if unit != "1" else "")), justify="right")
    table.add_column(escape("mean [m]"), justify="right")
    if not exact:
        table.add_column(escape("95 % [m]"), justify="right")
    for _, row in frame.head(SWEEP_TABLE_ROWS).iterrows():
        cells = [f"{row[k]:g}" if isinstance(row[k], float) else str(row[k]) for k in keys]
        mean, half = row["mean_error_m"], 1.959964 * row["se_mean_error_m"]
        cells.append(f"{mean:.2f}")
        if not exact:
            cells.append(f"{mean - half:.2f}-{mean + half:.2f}")
        table.add_row(*cells)
    if len(frame) > SWEEP_TABLE_ROWS:
        table.caption = f"first {SWEEP_TABLE_ROWS} of {len(frame)} cells; all of them in the --out file"
    return table


@app.command()
def plot(
    result: Annotated[Path, typer.Argument(help="A sweep result: .nc or .zarr.")],
    x: Annotated[str, typer.Option("--x", help="Swept key on the horizontal axis.")] = ...,
    hue: Annotated[Optional[str], typer.Option("--hue", help="Swept key drawn as one line per value.")] = None,
    metric: Annotated[str, typer.Option("--metric", help="Metric variable, e.g. mean_error_m, rms_error_m.")] = "mean_error_m",
    out: Annotated[Optional[str], typer.Option("--out", help="Figure file (default: RESULT with .png).")] = None,
) -> None:
    """Draw any sweep: a metric against one key, a line per value of another and per model."""
    import xarray as xr

    from navtrade import plots
    from navtrade.analysis.metrics import METRICS

    with user_errors():
        if not str(result).endswith((".nc", ".zarr")) or not result.exists():
            raise ScenarioError(f"RESULT {result}: must be an existing .nc or .zarr sweep result")
        if metric not in METRICS:
            raise ScenarioError(f"--metric {metric!r}: must be one of {', '.join(METRICS)}")
        out = Path(out) if out is not None else result.with_suffix(".png")
        if out.suffix not in (".png", ".pdf", ".svg"):
            raise ScenarioError(f"--out {out}: must end in .png, .pdf or .svg")
        out = check_output(out, "file")
        try:
            ds = xr.open_zarr(result) if str(result).endswith(".zarr") else xr.open_dataset(result, engine="h5netcdf")
        except (OSError, ValueError, KeyError) as err:
            raise ScenarioError(f"RESULT {result}: not a readable sweep result ({type(err).__name__})") from None
        dims = [d for d in ds[metric].dims] if metric in ds else []
        if hue is not None and hue == x:
            raise ScenarioError(f"--hue {hue!r}: is the --x key too; draw a line per value of another swept key")
        for option, key in (("--x", x), ("--hue", hue)):
            if key is not None and key not in dims:
                raise ScenarioError(f"{option} {key!r}: not a swept key of {result} (swept: {', '.join(d for d in dims if d != 'model')})")
        extra = [d for d in dims if d not in (x, hue, "model") and ds.sizes[d] > 1]
        if extra:
            raise ScenarioError(f"{result}: {extra[0]!r} has {ds.sizes[extra[0]]} values; draw it with --hue {extra[0]}")
    _save_figure(plots.sweep_lines(ds.load(), x, hue, metric), out, labels.sweep_title(ds, metric))
    say(f"wrote {out}")


config_app = typer.Typer(help="The resolved scenario.", no_args_is_help=True)
app.add_typer(config_app, name="config")


@config_app.command("show")
def config_show(
    scenario: ScenarioArg = None,
    preset: PresetOpt = "paper",
    set_: SetOpt = None,
    sm_from: SmFromOpt = None,
) -> None:
    """Print the resolved scenario as TOML, each key with its unit and source (preset, file, sm eval, --set)."""
    from navtrade import show
    from navtrade.config import load_scenario, parse_assignments, sm_overrides_from_eval

    with user_errors():
        overrides = parse_assignments(set_)
        sc = load_scenario(scenario, preset=preset, overrides=overrides, sm_from=sm_from)
        sm_keys = tuple(sm_overrides_from_eval(sm_from, sc.trajectory.step_s)) if sm_from is not None else ()
        text = show.scenario_toml(sc, show.sources(preset, scenario, overrides, sm_keys))
    sys.stdout.write(text)


critical_app = typer.Typer(help="Critical SM accuracy (Fig. 4), critical SM time (Figs. 6-7); longest SM interval and worst IMU grade for a target.", no_args_is_help=True)
app.add_typer(critical_app, name="critical")


def _cases(vary: list[str] | None, default: list[str], searched: tuple[str, ...], set_: list[str] | None) -> list[dict]:
    """The --vary cases; neither they nor --set may hold a key the command searches (it would be ignored)."""
    import itertools

    from navtrade.config import parse_assignments
    from navtrade.experiments.sweep import parse_vary

    for key in parse_assignments(set_):
        if key in searched:
            raise ScenarioError(f"--set {key}: is the key this command searches (or sets itself); it cannot also be set")
    axes = parse_vary(vary or default)
    for key in axes:
        if key in searched:
            raise ScenarioError(f"--vary {key}: is the key this command searches (or sets itself); it cannot also be varied")
    return [dict(zip(axes, combo)) for combo in itertools.product(*axes.values())]


def _write_critical(results: list[dict], out: Path, figure, stem: str, title: str) -> None:
    keys = list(dict.fromkeys(k for r in results for k in r))
    atomic_write_text(out / f"{stem}.csv", _csv_text(keys, ([r.get(k) for k in keys] for r in results)))
    lines = ["| " + " | ".join(keys) + " |", "|" + "---|" * len(keys)]
    for r in results:
        lines.append("| " + " | ".join("none in range" if r.get(k) is None else _fmt(r.get(k)) for k in keys) + " |")
    atomic_write_text(out / f"{stem}.md", "\n".join(lines) + "\n")
    _save_figure(figure, out / f"{stem}.png", title)


def _varied(cases: list[dict], searched: str) -> set[str]:
    """The keys a critical-value figure varies: its cases' keys and the key it searches."""
    return {searched} | {k for case in cases for k in case}


def _fmt(value) -> str:
    return f"{value:.1f}" if isinstance(value, float) else plain(value)


CRITICAL_HIDDEN = ("note", "monotone", "status", "ci_low", "ci_high")
"""Result keys the terminal table folds away: notes go to stderr (a ``*`` marks their rows),
the interval bounds into one ``95 % CI`` column (all stay in the JSON and the files)."""


def _critical_header(key: str, value_key: str) -> str:
    """A short column header with its unit: ``interval [s]``, ``MC interval [s]``, ``target [m]``."""
    short = value_key.removeprefix("critical_").removesuffix("_m").removesuffix("_s")
    name = {"target_error_m": "target", value_key: short, f"mc_{value_key}": f"MC {short}"}.get(key, key)
    unit = labels.unit(key)
    return name + (f" [{unit}]" if unit != "1" else "")


def _emit(results: list[dict], json_: bool, value_key: str, searched: str) -> None:
    """The results as JSON, or as a table within 80 columns followed by the range ``searched``
    (where a cell says "none in range")."""
    if json_:
        sys.stdout.write(json_line({"results": results}) + "\n")
        return
    keys = [k for k in dict.fromkeys(k for r in results for k in r) if k not in CRITICAL_HIDDEN]
    # the engine (and the method, but for critical time) is one for every row: said once, in the caption
    same = {k: results[0].get(k) for k in ("engine", "method") if len({r.get(k) for r in results}) == 1}
    keys = [k for k in keys if k not in same]
    table = Table(title=labels.long_name(value_key), title_justify="left")
    for k in keys:
        table.add_column(escape(_critical_header(k, value_key)), justify="left" if k == "model" else "right",
                         overflow="fold", min_width=len("none in range*") if k == value_key else None)
        if k == value_key:
            table.add_column(escape(f"95 % CI [{labels.unit(k)}]" if labels.unit(k) != "1" else "95 % CI"), justify="right")
    for r in results:
        cells = []
        for k in keys:
            beyond = k == value_key and r.get("status") == "all meet"
            cells.append((Text("beyond range") if beyond else _cell(r.get(k))) + ("*" if k == value_key and r.get("note") else ""))
            if k == value_key:
                low, high = r.get("ci_low"), r.get("ci_high")
                cells.append(Text("-" if low is None and high is None else
                                  f"{'none' if low is None else _fmt(low)}-{'none' if high is None else _fmt(high)}"))
        table.add_row(*cells)
    console = Console()
    console.print(table)
    console.print(", ".join([f"{k} {v}" for k, v in same.items()] + [f"searched {searched}"]), highlight=False)
    console.print("95 % CI '-': none (lincov has no sampling); * see the note above", highlight=False)


def _finish_critical(found, value_key: str, out: Path | None, json_: bool, title: str, searched: str,
                     stem: str | None = None) -> None:
    """Table and figure (titled ``title``) to ``out``, then the results on stdout (JSON or a table;
    ``searched``: the range the values were searched in, e.g. ``sm.interval_s = 5-200 s``)."""
    results = [r.as_dict(value_key) for r in found]
    if out is not None:
        from navtrade import plots

        stem = stem or value_key.rsplit("_", 1)[0]
        out.mkdir(parents=True, exist_ok=True)
        _write_critical(results, out, getattr(plots, stem)(results), stem, title)
    _emit(results, json_, value_key, searched)


@critical_app.command("accuracy")
def critical_accuracy_cmd(
    scenario: ScenarioArg = None,
    target_error_m: Annotated[str, typer.Option("--target-error-m", help="Target mean errors, m, e.g. 10,30,50 (finite, > 0).")] = "10,30,50",
    vary: VaryOpt = None,
    model: Annotated[str, typer.Option("--model", help="Fusion model whose error must meet the target.")] = "mems+sm",
    preset: PresetOpt = "paper",
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    out: FolderOpt = None,
    json_: JsonOpt = False,
    engine: CriticalEngineOpt = "mc",
    yes: YesOpt = False,
) -> None:
    """SM accuracy at which the mean error reaches each target, per SM interval (Fig. 4)."""
    from navtrade.analysis import critical

    with user_errors():
        _check_engine(engine, critical.ENGINES)
        base = scenario_from_options(scenario, preset, set_, runs, seed, model)
        targets = number_list("--target-error-m", target_error_m)
        cases = _cases(vary, ["sm.interval_s=5,10,20,40,60,80,100"], ("sm.accuracy_m", "fusion.model"), set_)
        scenarios = [base.with_overrides(case) for case in cases]
        out_dir = check_output(out, "folder") if out is not None else None
        if engine != "lincov":
            critical.cost_gate_accuracy(scenarios, targets, yes)
    with progress_bar("critical accuracy", 0, enabled=not json_) as advance:
        with user_errors():
            found = critical.critical_accuracy(base, cases, targets, progress=advance, engine=engine)
    _finish_critical(found, "critical_accuracy_m", out_dir, json_,
                     labels.scenario_title(base, varied=_varied(cases, "sm.accuracy_m"), engine=engine),
                     f"sm.accuracy_m = 0-{critical.ACCURACY_UPPER_M:g} m")


@critical_app.command("time")
def critical_time_cmd(
    scenario: ScenarioArg = None,
    vary: VaryOpt = None,
    interval_s: Annotated[str, typer.Option("--interval-s", help="SM-time grid searched, s (at least 3 finite values > 0).")] = "10:400:10",
    preset: PresetOpt = "paper",
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    out: FolderOpt = None,
    json_: JsonOpt = False,
    engine: CriticalEngineOpt = "mc",
    yes: YesOpt = False,
) -> None:
    """SM interval where VN+MEMS+SM and MEMS+SM have equal mean error (Figs. 6-7)."""
    from navtrade.analysis import critical

    with user_errors():
        _check_engine(engine, critical.ENGINES)
        base = scenario_from_options(scenario, preset, set_, runs, seed)
        grid = number_list("--interval-s", interval_s, at_least=3)
        cases = _cases(vary, ["imu.grade=100:185:5", "sm.accuracy_m=10,30,50"], ("sm.interval_s", "fusion.model"), set_)
        for case in cases:
            for t in grid:
                base.with_overrides(case | {"sm.interval_s": t})
        out_dir = check_output(out, "folder") if out is not None else None
        if engine != "lincov":
            critical.cost_gate_time(base, cases, grid, yes)
    total = len(cases) * len(grid) * 2 * (1 if engine == "lincov" else base.montecarlo.runs)  # lincov: 1 per cell
    with progress_bar("critical time", total, enabled=not json_) as advance:
        with user_errors():
            found = critical.critical_time(base, cases, grid, progress=advance, engine=engine)
    _trust_direct(found, json_)
    _finish_critical(found, "critical_time_s", out_dir, json_,
                     labels.scenario_title(base, ["mems+sm", "vn+mems+sm"], _varied(cases, "sm.interval_s"), engine),
                     f"sm.interval_s = {grid[0]:g}-{grid[-1]:g} s")


METHODS_DISAGREE = 0.10
"""Relative poly4/direct difference above which ``critical time`` says which to trust."""


def _trust_direct(found, json_: bool) -> None:
    """Where poly4 and direct differ by more than 10 %, note on both rows that direct is the one
    to trust: it is where the simulated mean-error curves cross, while a quartic cannot follow
    the lumps that fixes aligned with the turns put in MEMS+SM's curve (docs/design.md)."""
    for poly, direct in zip(found[::2], found[1::2]):
        p, d = poly.value, direct.value
        if p is None or d is None or abs(p - d) <= METHODS_DISAGREE * d:
            continue
        note = f"poly4 {p:.0f} s and direct {d:.0f} s differ by {abs(p - d) / d:.0%}: trust direct (the curves' own crossing)"
        poly.extra["note"] = direct.extra["note"] = note
        if not json_:
            case = ", ".join(f"{k}={v}" for k, v in poly.fixed.items())
            say(f"note: {case}: {note}")


InverseModelsOpt = Annotated[Optional[list[str]], typer.Option("--model", help="Fusion model(s); repeatable (default mems+sm and vn+mems+sm).")]
TargetsOpt = Annotated[str, typer.Option("--target-error-m", help="Target mean errors, m, e.g. 30,50.")]


INVERSE_KEYS = {"interval": "sm.interval_s", "grade": "imu.grade"}


def _inverse(kind: str, scenario, vary, model, target_error_m, grid_option: str, grid_spec: str,
             preset, runs, seed, set_, out, json_, engine, yes) -> None:
    """``critical interval`` / ``critical grade``: parse, validate everything, solve, report."""
    from navtrade.analysis import critical, inverse
    from navtrade.experiments import plan
    from navtrade.experiments.sweep import build_grid

    with user_errors():
        _check_engine(engine, inverse.ENGINES)
        base = scenario_from_options(scenario, preset, set_, runs, seed)
        targets = number_list("--target-error-m", target_error_m)
        grid = number_list(grid_option, grid_spec, at_least=2, zero_ok=kind == "grade")
        cases = _cases(vary, [], (INVERSE_KEYS[kind], "fusion.model"), set_)
        models = list(model or ["mems+sm", "vn+mems+sm"])
        build_grid(base, {}, models)  # known, distinct models
        for case in cases or [{}]:  # every case and model valid at both ends of the grid, before any work
            for m in models:
                for x in (grid[0], grid[-1]):
                    base.with_overrides(case | {"fusion.model": m, INVERSE_KEYS[kind]: x})
        out_dir = check_output(out, "folder") if out is not None else None
        if engine != "lincov":
            plan.cost_gate(critical.inverse_estimate_s(base, cases, models, INVERSE_KEYS[kind], grid, len(targets)),
                           f"critical {kind}: {len(cases) or 1} cases x {len(models)} models", yes)
    with progress_bar(f"critical {kind}", 0, enabled=not json_) as advance:
        with user_errors():
            found = inverse.critical_inverse(base, kind, cases, models, targets, grid, engine=engine, progress=advance)
    for r in found:
        if "note" in r.extra and not json_:
            say(f"note: {r.extra['model']}, {r.extra['target_error_m']:g} m: {r.extra['note']}")
    key, unit = inverse.SWEPT[kind]
    _finish_critical(found, inverse.VALUE_KEYS[kind], out_dir, json_,
                     labels.scenario_title(base, models, _varied(cases, INVERSE_KEYS[kind]), engine),
                     f"{key} = {grid[0]:g}-{grid[-1]:g} {unit}".rstrip(), stem=f"critical_{kind}")


@critical_app.command("interval")
def critical_interval_cmd(
    scenario: ScenarioArg = None,
    target_error_m: TargetsOpt = "50",
    model: InverseModelsOpt = None,
    interval_s: Annotated[str, typer.Option("--interval-s", help="SM intervals searched, s (bisection refines to the step).")] = "5:200:5",
    vary: VaryOpt = None,
    preset: PresetOpt = "paper",
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    out: FolderOpt = None,
    json_: JsonOpt = False,
    engine: CriticalEngineOpt = "mc",
    yes: YesOpt = False,
) -> None:
    """Longest SM interval whose mean error meets each target, per model."""
    _inverse("interval", scenario, vary, model, target_error_m, "--interval-s", interval_s,
             preset, runs, seed, set_, out, json_, engine, yes)


@critical_app.command("grade")
def critical_grade_cmd(
    scenario: ScenarioArg = None,
    target_error_m: TargetsOpt = "50",
    model: InverseModelsOpt = None,
    grade: Annotated[str, typer.Option("--grade", help="IMU grades k searched (imu.grade).")] = "10:300:10",
    vary: VaryOpt = None,
    preset: PresetOpt = "paper",
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    out: FolderOpt = None,
    json_: JsonOpt = False,
    engine: CriticalEngineOpt = "mc",
    yes: YesOpt = False,
) -> None:
    """Worst (largest) IMU grade k whose mean error meets each target, per model."""
    _inverse("grade", scenario, vary, model, target_error_m, "--grade", grade,
             preset, runs, seed, set_, out, json_, engine, yes)


DESIGN_COLUMNS = (("cost", "cost"), ("imu", "IMU"), ("matcher", "matcher"), ("vo", "VO"), ("model", "model"),
                  ("sm_interval_s", "T [s]"), ("error_m", "err [m]"), ("mc", "MC 95% [m]"))


def _design_table(rows: list[dict], title: str) -> Table:
    table = Table(title=title, title_justify="left")
    for _, header in DESIGN_COLUMNS:
        table.add_column(escape(header), justify="right" if header[0] in "cTeM" else "left", overflow="fold")
    for r in rows:
        mc = "-" if r.get("mc_low_m") is None or r.get("mc_high_m") is None else f"{r['mc_low_m']:.1f}-{r['mc_high_m']:.1f}"
        flag = "*" if r.get("disagree") else ""
        table.add_row(f"{r['cost']:g}", r["imu"], r["matcher"], r["vo"], r["model"], f"{r['sm_interval_s']:g}",
                      f"{r['error_m']:.1f}{flag}", mc)
    return table


def _design_title(result: dict) -> str:
    """The design figure's title: the catalog's models, IMUs, matchers and intervals, and the runs."""
    def names(key: str) -> str:
        return ", ".join(dict.fromkeys(str(r[key]) for r in result["rows"]))

    intervals = [r["sm_interval_s"] for r in result["rows"]] or [math.nan]
    return labels.figure_title(" vs ".join(labels.model_label(m) for m in names("model").split(", ")), names("imu"),
                               f"{names('matcher')} every {min(intervals):g}-{max(intervals):g} s",
                               f"{result['runs']} runs (lincov screening where valid)")


@app.command()
def design(
    catalog: Annotated[Path, typer.Argument(help="Catalog TOML: [design], [[imu]], [[matcher]], [[vo]], [[fusion]].")],
    target_error_m: Annotated[float, typer.Option("--target-error-m", help="Error budget, m.")] = ...,
    metric: Annotated[str, typer.Option("--metric", help="mean | p95 | final | max (see docs/design.md).")] = "mean",
    out: Annotated[Optional[str], typer.Option("--out", help="Folder for design.json, design.csv, design.png.")] = None,
    json_: JsonOpt = False,
) -> None:
    """Cheapest sensors and filter meeting an error budget, Pareto front, longest SM interval."""
    from navtrade.analysis import design as designs

    with user_errors():
        if not math.isfinite(target_error_m) or target_error_m <= 0:
            raise ScenarioError(f"--target-error-m {target_error_m}: must be finite and > 0")
        if metric not in designs.METRICS:
            raise ScenarioError(f"--metric {metric!r}: must be one of {', '.join(designs.METRICS)}")
        spec = designs.load_catalog(catalog)
        designs.combinations(spec, catalog.parent)  # every scenario validated before any work
        out = check_output(out, "folder") if out is not None else None
    with progress_bar("design evaluations", 0, enabled=not json_) as advance:
        with user_errors():
            result = designs.run_design(spec, catalog.parent, target_error_m, metric, progress=advance)
    if out is not None:
        from navtrade import plots

        out.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out / "design.json", json.dumps(json.loads(json_line(result)), indent=2))
        keys = list(dict.fromkeys(k for r in result["rows"] for k in r))
        atomic_write_text(out / "design.csv", _csv_text(keys, ([r.get(k) for k in keys] for r in result["rows"])))
        _save_figure(plots.design_front(result), out / "design.png", _design_title(result))
    if json_:
        sys.stdout.write(json_line({k: v for k, v in result.items() if k != "rows"}) + "\n")
        return
    console = Console()
    t = result["timing_s"]
    console.print(f"{result['combinations']} combinations: {result['lincov_screened']} screened by lincov "
                  f"({t['lincov_screening']:.0f} s), {result['mc_screened']} by Monte Carlo; "
                  f"{result['mc_confirmed']} feasible or on the front, all with a Monte Carlo interval "
                  f"(confirmation {t['mc_confirmation']:.0f} s); "
                  f"{result['feasible']} meet {metric} <= {target_error_m:g} m", highlight=False)
    if result["cheapest"] is None:
        console.print(f"no combination meets {metric} <= {target_error_m:g} m", highlight=False)
    else:
        console.print(_design_table([result["cheapest"]], "cheapest meeting the target"))
    console.print(_design_table(result["pareto"], "Pareto front of cost against error (* lincov outside the MC interval)"))
    longest = Table(title="longest SM interval meeting the target", title_justify="left")
    for header in ("IMU", "matcher", "model", "T max [s]"):
        longest.add_column(escape(header), overflow="fold")
    span = "{0:g}-{1:g} s"
    for r in result["longest_interval"]:
        if r["status"] == "crossing":
            value = f"{r['longest_interval_s']:g}" + ("" if r["monotone"] else " (first crossing, lumpy)")
        else:
            value = f"all of {span.format(*r['range_s'])} meet" if r["status"] == "all meet" else f"none in {span.format(*r['range_s'])}"
        longest.add_row(r["imu"], r["matcher"], r["model"], value)
    console.print(longest)
    if out is not None:
        say(f"wrote {out}/design.json, design.csv, design.png")


@app.command()
def reproduce(
    out: Annotated[str, typer.Option("--out", help="Folder for report.md, report.html, figures and data.")] = "out",
    quick: Annotated[bool, typer.Option("--quick", help="Few runs, coarse grids (about two minutes).")] = False,
) -> None:
    """Every figure of the paper, and a report of its claims beside ours."""
    from navtrade.report import reproduce as run_reproduction

    with user_errors():
        out_dir = check_output(out, "folder")
    with progress_bar("reproduce (run-cells)", None) as advance:
        result = run_reproduction(out_dir, quick=quick, advance=advance, log=say)
    held = sum(c.holds is True for c in result.claims)
    judged = sum(c.holds is not None for c in result.claims)
    say(f"wrote {out_dir}/report.md and report.html: {held} of {judged} paper claims hold ({len(result.figures)} figures)")


@app.command()
def demo(out: Annotated[str, typer.Option("--out", help="Folder for the quick reproduction.")] = "out") -> None:
    """The main job on the built-in defaults: the quick reproduction of the paper."""
    reproduce(out=out, quick=True)


imu_app = typer.Typer(help="Your own IMU: characterize a static log.", no_args_is_help=True)
app.add_typer(imu_app, name="imu")


@imu_app.command("characterize")
def imu_characterize(
    log: Annotated[Path, typer.Argument(help="Static IMU log: PX4 ULog (.ulg) or CSV (time_s, gyro_*_radps, accel_*_mps2).")],
    out: Annotated[str, typer.Option("--out", help="Scenario TOML with the [imu] section; the .json fits and .png figure go beside it.")],
    topic: Annotated[str, typer.Option("--topic", help="ULog IMU topic: sensor_combined | vehicle_imu.")] = "sensor_combined",
    instance: Annotated[int, typer.Option("--instance", help="ULog topic instance (multi_id).")] = 0,
    json_: JsonOpt = False,
) -> None:
    """Allan deviation of a static IMU log -> fitted noise terms -> an [imu] scenario section."""
    from navtrade import logs, plots
    from navtrade.characterize import characterize

    with user_errors():
        if not out.endswith(".toml"):
            raise ScenarioError(f"--out {out!r}: must end in .toml")
        if topic not in logs.IMU_TOPICS:  # checked for a CSV too: a wrong value is never silently unused
            raise ScenarioError(f"--topic {topic!r}: must be one of {', '.join(logs.IMU_TOPICS)}")
        if instance < 0:
            raise ScenarioError(f"--instance {instance}: must be >= 0")
        check_input(log, "LOG")  # a FIFO or /dev/zero would block or never end
        out = check_output(out, "file")
        result = characterize(logs.read_imu(log, topic, instance))
    atomic_write_text(out, result.to_toml())
    summary = result.to_json()
    atomic_write_text(out.with_suffix(".json"), json.dumps(json.loads(json_line(summary)), indent=2))
    _save_figure(plots.allan_deviation(result), out.with_suffix(".png"), f"Allan deviation of {log.name} (static IMU log)")
    for warning in result.warnings:
        stderr.print(Text("warning: ", style="yellow") + Text(plain(warning)), soft_wrap=True)
    if json_:
        sys.stdout.write(json_line({"out": str(out), "scenario_imu": summary["scenario_imu"], "warnings": summary["warnings"]}) + "\n")
    else:
        say(f"wrote {out} (an imu section), {out.with_suffix('.json').name} and {out.with_suffix('.png').name}")


@app.command("replay")
def replay_cmd(
    log: Annotated[Path, typer.Argument(help="PX4 ULog (.ulg) with sensor_combined, GNSS (vehicle_gps_position or sensor_gps) and vehicle_attitude.")],
    gnss_denied_from: Annotated[Optional[float], typer.Option("--gnss-denied-from", help="Stop using GNSS from this time, s since the log's start (default: never).")] = None,
    sm_interval_s: Annotated[Optional[float], typer.Option("--sm-interval-s", help="After the denial: a simulated scene-matching fix every T s.")] = None,
    sm_accuracy_m: Annotated[Optional[float], typer.Option("--sm-accuracy-m", help="Their accuracy, m (as sm.accuracy_m: uniform full width).")] = None,
    seed: SeedOpt = None,
    imu: Annotated[Optional[Path], typer.Option("--imu", help="Scenario TOML whose [imu] table is the filter's IMU model (e.g. from `imu characterize`).")] = None,
    out: Annotated[Optional[str], typer.Option("--out", help="Folder: write timeseries.csv, timeseries.nc, replay.png, metrics.json.")] = None,
    json_: JsonOpt = False,
) -> None:
    """Replay a real IMU log through the INS + ESKF against the log's GNSS and the flight controller's estimate."""
    from navtrade import replay
    from navtrade.config import replay_options

    with user_errors():
        check_input(log, "LOG")  # a FIFO or /dev/zero would block or never end
        options = replay_options(imu, gnss_denied_from_s=gnss_denied_from, sm_interval_s=sm_interval_s,
                                 sm_accuracy_m=sm_accuracy_m, seed=seed)
        out_dir = check_output(out, "folder") if out is not None else None
        result = replay.replay(log, options)
    metrics = result.metrics()
    for note in result.notes:
        stderr.print(Text("note: ", style="yellow") + Text(plain(note)), soft_wrap=True)
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        atomic_write_text(out_dir / "timeseries.csv", result.csv_text())
        netcdf = result.to_dataset().to_netcdf(engine="h5netcdf")
        atomic_write(out_dir / "timeseries.nc", lambda fh: fh.write(netcdf))
        o = result.options
        sm = "GNSS fixes throughout" if o.gnss_denied_from_s is None else (
            f"{o.sm_accuracy_m:g} m every {o.sm_interval_s:g} s after GNSS denial at {o.gnss_denied_from_s:g} s"
            if o.sm_interval_s else f"none after GNSS denial at {o.gnss_denied_from_s:g} s")
        _save_figure(replay.figure(result), out_dir / "replay.png",
                     labels.figure_title("ESKF (replay)", f"of the log {Path(result.source).name}", sm, "1 real log"))
        atomic_write_text(out_dir / "metrics.json", json.dumps(json.loads(json_line(metrics)), indent=2))
    if json_:
        sys.stdout.write(json_line(metrics) + "\n")
        return
    table = Table(title=Text(plain(result.title())))
    for column in ("estimate", "phase", "samples", "mean horizontal error [m]", "max horizontal error [m]"):
        table.add_column(escape(column), justify="left" if column in ("estimate", "phase") else "right")
    for who in ("navtrade", "px4"):
        for phase in ("before_denial", "after_denial"):
            values = (metrics[who] or {}).get(phase)
            if values and values["samples"]:
                table.add_row(who, phase.replace("_", " "), str(values["samples"]),
                              *(f"{values[k]:.3f}" for k in ("mean_horizontal_error_m", "max_horizontal_error_m")))
    Console().print(table)
    say(f"navtrade within its 3-sigma bound (north and east): {metrics['navtrade']['within_3sigma_fraction']:.1%} of "
        f"{len(result.time_s)} samples; {metrics['gnss_fixes_used']} GNSS and {metrics['sm_fixes_used']} SM fixes; "
        f"{metrics['imu_samples']} IMU samples at {metrics['imu_rate_hz']:.0f} Hz, {metrics['imu_gaps_bridged']} gaps bridged")
    if out_dir is not None:
        say(f"wrote {out_dir}/timeseries.csv, timeseries.nc, replay.png, metrics.json")
