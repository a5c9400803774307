"""Command line: ``navtrade run | sweep | critical | reproduce | demo | sm``.

A thin layer over the Python API. Bad input exits with status 2 and one line on
stderr naming the key, the value and what is allowed.
"""

from __future__ import annotations

import contextlib
import csv
import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from navtrade.config import ScenarioError, load_scenario, parse_assignments

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Trade studies for MEMS INS + visual odometry + scene matching navigation.")
stderr = Console(stderr=True)


@app.callback()
def _root() -> None:
    """Trade studies for MEMS INS + visual odometry + scene matching navigation."""

ScenarioArg = Annotated[Optional[Path], typer.Argument(help="Scenario TOML, merged over the preset.")]
PresetOpt = Annotated[str, typer.Option("--preset", help="Built-in preset: paper, physical.")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", help="KEY=VALUE scenario override, repeatable.")]
RunsOpt = Annotated[Optional[int], typer.Option("--runs", help="Monte Carlo runs (montecarlo.runs).")]
SeedOpt = Annotated[Optional[int], typer.Option("--seed", help="Seed (montecarlo.seed).")]
SmFromOpt = Annotated[Optional[Path], typer.Option("--sm-from", help="Take SM accuracy, outliers and time from an `sm eval` eval.json.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]


@contextlib.contextmanager
def user_errors():
    """Turn input errors into one line on stderr and exit status 2."""
    try:
        yield
    except ScenarioError as err:
        stderr.print(f"[red]error:[/red] {err}", highlight=False, soft_wrap=True)
        raise typer.Exit(2) from None


def scenario_from_options(scenario, preset, set_, runs=None, seed=None, model=None, sm_from=None):
    overrides = parse_assignments(set_)
    for key, value in (("montecarlo.runs", runs), ("montecarlo.seed", seed), ("fusion.model", model)):
        if value is not None:
            overrides[key] = value
    return load_scenario(scenario, preset=preset, overrides=overrides, sm_from=sm_from)


@contextlib.contextmanager
def progress_bar(description: str, total: int, enabled: bool = True):
    """A rich progress bar on stderr; yields ``advance(n)``."""
    columns = (TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn())
    with Progress(*columns, console=stderr, transient=True, disable=not enabled) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)


RUN_KEYS = ("mean_error_m", "mean_error_x_m", "mean_error_y_m", "rms_error_m", "std_error_m", "max_error_m", "final_error_m")


def write_timeseries(ds, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    err = ds.error_n.isel(run=0).values
    mean_abs = ds.mean_abs_error_n.values
    with open(out / "timeseries.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t_s", "err_x_m", "err_y_m", "err_z_m", "mean_abs_err_x_m", "mean_abs_err_y_m"])
        for t, e, m in zip(ds.time.values, err, mean_abs):
            writer.writerow([f"{t:.6g}", f"{e[0]:.6g}", f"{e[1]:.6g}", f"{e[2]:.6g}", f"{m[0]:.6g}", f"{m[1]:.6g}"])


def metrics_table(rows: dict[str, dict[str, float]], title: str) -> Table:
    table = Table(title=title)
    table.add_column("model")
    for key in RUN_KEYS:
        table.add_column(key.removesuffix("_m").replace("_", " ") + " [m]", justify="right")
    for model, metrics in rows.items():
        table.add_row(model, *(f"{metrics[k]:.2f}" for k in RUN_KEYS))
    return table


def _simulate_with_progress(scenario, enabled: bool):
    from navtrade.experiments.montecarlo import simulate

    with progress_bar(f"{scenario.fusion.model}", scenario.montecarlo.runs, enabled) as advance:
        return simulate(scenario, progress=advance, keep_runs=1)


@app.command()
def run(
    scenario: ScenarioArg = None,
    preset: PresetOpt = "paper",
    model: Annotated[Optional[str], typer.Option("--model", help="mems | mems+sm | vn+mems+sm | eskf")] = None,
    runs: RunsOpt = None,
    seed: SeedOpt = None,
    set_: SetOpt = None,
    sm_from: SmFromOpt = None,
    out: Annotated[Optional[Path], typer.Option("--out", help="Write timeseries.csv, metrics.json, error_xy.png.")] = None,
    json_: JsonOpt = False,
) -> None:
    """Simulate one scenario with Monte Carlo runs and report its position error."""
    with user_errors():
        sc = scenario_from_options(scenario, preset, set_, runs, seed, model, sm_from)
    ds = _simulate_with_progress(sc, enabled=not json_)
    result = {"model": sc.fusion.model, "runs": sc.montecarlo.runs, "seed": sc.montecarlo.seed}
    result |= {k: float(ds[k]) for k in RUN_KEYS}
    if out is not None:
        from navtrade import plots

        write_timeseries(ds, out)
        (out / "metrics.json").write_text(json.dumps(result | {"scenario": sc.to_dict()}, indent=2))
        plots.save(plots.error_vs_time({sc.fusion.model: ds}, title=f"{sc.name}: {sc.fusion.model}"), out / "error_xy.png")
    if json_:
        sys.stdout.write(json.dumps(result) + "\n")
    else:
        Console().print(metrics_table({sc.fusion.model: result}, f"{sc.name}: {sc.montecarlo.runs} runs, seed {sc.montecarlo.seed}"))
        if out is not None:
            stderr.print(f"wrote {out}/timeseries.csv, metrics.json, error_xy.png")


def _mount_optional() -> None:
    try:  # the scene-matching commands exist only where that subpackage is present
        from navtrade.scenematch.cli import app as sm_app
    except ImportError:
        return
    app.add_typer(sm_app, name="sm")


_mount_optional()


def main() -> None:
    app()
