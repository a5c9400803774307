"""Figures. Each takes results and an optional Axes and returns the Figure."""

from __future__ import annotations

import itertools

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import xarray as xr  # noqa: E402

from navtrade import labels  # noqa: E402
from navtrade.analysis import allan  # noqa: E402

MODEL_STYLE = {
    model: {"color": color, "label": labels.model_label(model)}
    for model, color in (("mems", "tab:gray"), ("mems+sm", "tab:blue"), ("vn+mems+sm", "tab:red"), ("eskf", "tab:green"))
}


def style(model: str) -> dict:
    return MODEL_STYLE.get(model, {"label": model})


def error_vs_time(results: dict[str, xr.Dataset], run: int = 0, axes=None):
    """X (north) and Y (east) position error of one run against time, one line per model.

    ``results`` maps a model name to the Dataset of :func:`navtrade.simulate`.
    """
    if axes is None:
        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True, constrained_layout=True)
    fig = axes[0].figure
    for model, ds in results.items():
        for ax, axis in zip(axes, ("north", "east")):
            ax.plot(ds.time, ds.error_n.isel(run=run).sel(axis=axis), lw=1.0, **style(model))
    axes[0].set_ylabel("X (north) error [m]")
    axes[1].set_ylabel("Y (east) error [m]")
    axes[1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(loc="best", fontsize=8)
    return fig


def save(fig, path, title: str, format: str | None = None) -> None:
    """Write ``fig`` with ``title`` (:func:`navtrade.labels.scenario_title`) above its axes and
    in the file's metadata (PNG ``Title`` text chunk, PDF/SVG title), then close it.
    ``format``: the file type when ``path`` is a buffer (default PNG)."""
    fig.suptitle(_wrapped(title, fig.get_figwidth()), fontsize=9)
    fig.savefig(path, dpi=110, format=format, metadata={"Title": title})
    plt.close(fig)


def _wrapped(title: str, width_in: float) -> str:
    """``title`` on as few lines as fit ``width_in`` inches at 9 pt (about 12 characters an
    inch), broken only at its `` | `` separators."""
    lines: list[str] = []
    for part in title.split(" | "):
        if lines and len(lines[-1]) + 3 + len(part) <= 12 * width_in:
            lines[-1] += " | " + part
        else:
            lines.append(part)
    return "\n".join(lines)


def error_envelope(ds: xr.Dataset, axes=None):
    """Horizontal position error against time over all runs of :func:`navtrade.simulate`: the mean,
    the median and the 5-95 % band, with the 3-sigma horizontal bound of its ``error_3sigma_n``
    (``|mean_NE| + 3 sqrt(P_NN + P_EE)``, P the covariance its ``source`` names)."""
    fig, ax = _axes(axes)
    t = ds.time.values
    q = ds.horizontal_error_quantile
    runs = q.attrs.get("runs")
    ax.fill_between(t, q.sel(quantile=0.05), q.sel(quantile=0.95), color="tab:blue", alpha=0.25, lw=0,
                    label=f"5-95 % of {runs} runs")
    ax.plot(t, q.sel(quantile=0.5), color="tab:blue", lw=0.8, ls="--", label="median")
    ax.plot(t, ds.horizontal_error_mean, color="tab:blue", lw=1.2, label="mean")
    if "error_3sigma_n" in ds:
        bound = ds.error_3sigma_n
        if bool(np.isfinite(bound).all()):
            horizontal = (np.hypot(ds.error_mean_n.sel(axis="north"), ds.error_mean_n.sel(axis="east"))
                          + np.hypot(bound.sel(axis="north"), bound.sel(axis="east")))
            ax.plot(t, horizontal, color="k", lw=1.0,
                    label=f"3σ bound |E e| + 3 sqrt(P_NN+P_EE), {bound.attrs['source'].split(':')[0]}")
        else:
            ax.plot([], [], " ", label=bound.attrs.get("reason", "no 3-sigma bound")[:80])
    ax.set_xlabel("time [s]")
    ax.set_ylabel("horizontal position error [m]")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=7)
    return fig


def ground_track(ds: xr.Dataset, axes=None):
    """True and estimated ground tracks (north against east, m, NED) of the runs kept in ``ds``."""
    if axes is None:
        fig, axes = plt.subplots(figsize=(7, 6), constrained_layout=True)
    fig = axes.figure
    truth = ds.truth_n
    axes.plot(truth.sel(axis="east"), truth.sel(axis="north"), color="k", lw=1.5, label="truth")
    for run in ds.run.values:
        est = ds.estimate_n.sel(run=run)
        axes.plot(est.sel(axis="east"), est.sel(axis="north"), lw=0.8, alpha=0.8,
                  label="estimate" if run == ds.run.values[0] else None)
    axes.plot(truth.sel(axis="east")[0], truth.sel(axis="north")[0], "o", color="k", ms=4, label="start")
    axes.set_xlabel("east [m]")
    axes.set_ylabel("north [m]")
    axes.set_aspect("equal", adjustable="datalim")
    axes.set_title(f"{ds.sizes['run']} kept run(s)", fontsize=9)
    axes.grid(alpha=0.3)
    axes.legend(loc="best", fontsize=8)
    return fig


def _case_key(results: list[dict], exclude: set[str]) -> list[str]:
    fixed = [k for k in results[0] if k not in exclude]
    return fixed


def critical_accuracy(results: list[dict], ax=None):
    """Critical SM accuracy against SM interval, one line per target error (Fig. 4)."""
    fig, ax = _axes(ax)
    for target in sorted({r["target_error_m"] for r in results}):
        rows = [r for r in results if r["target_error_m"] == target and r["critical_accuracy_m"] is not None]
        rows.sort(key=lambda r: r.get("sm.interval_s", 0))
        if not rows:
            continue
        x = [r.get("sm.interval_s", 0) for r in rows]
        y = [r["critical_accuracy_m"] for r in rows]
        lo = [r["critical_accuracy_m"] - (r["ci_low"] if r["ci_low"] is not None else r["critical_accuracy_m"]) for r in rows]
        hi = [(r["ci_high"] if r["ci_high"] is not None else r["critical_accuracy_m"]) - r["critical_accuracy_m"] for r in rows]
        ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, label=f"mean error {target:g} m")
    ax.set_xlabel(labels.axis_label("sm.interval_s"))
    ax.set_ylabel("critical SM accuracy [m]")
    ax.grid(alpha=0.3)
    _legend_or_none_found(ax)
    return fig


def critical_time(results: list[dict], ax=None):
    """Critical SM time against the first varied key, a line per other case and method (Fig. 7)."""
    fig, ax = _axes(ax)
    keys = _case_key(results, {"method", "engine", "critical_time_s", "mc_critical_time_s", "ci_low", "ci_high"})
    x_key = keys[0]
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault(tuple((k, r[k]) for k in keys[1:]) + (("method", r["method"]),), []).append(r)
    for label, rows in groups.items():
        rows = sorted((r for r in rows if r["critical_time_s"] is not None), key=lambda r: r[x_key])
        if not rows:
            continue
        x = np.array([r[x_key] for r in rows], float)
        y = np.array([r["critical_time_s"] for r in rows])
        dashed = dict(label)["method"] == "direct"
        line = ax.plot(x, y, "--" if dashed else "-", marker="o", ms=3, label=", ".join(f"{k}={v}" for k, v in label))[0]
        lo = np.array([r["ci_low"] if r["ci_low"] is not None else np.nan for r in rows])
        hi = np.array([r["ci_high"] if r["ci_high"] is not None else np.nan for r in rows])
        ax.fill_between(x, lo, hi, color=line.get_color(), alpha=0.12)
    ax.set_xlabel(labels.axis_label(x_key))
    ax.set_ylabel("critical SM time [s]")
    ax.grid(alpha=0.3)
    _legend_or_none_found(ax)
    return fig


def critical_inverse(results: list[dict], value_key: str, ax=None):
    """An inverse critical value (longest SM interval, worst IMU grade) against the target
    error, one line per model and case, with its Monte Carlo interval."""
    fig, ax = _axes(ax)
    keys = _case_key(results, {"method", "engine", "model", "target_error_m", "monotone", "note", value_key,
                               f"mc_{value_key}", "ci_low", "ci_high"})
    groups: dict[tuple, list[dict]] = {}
    for r in results:
        groups.setdefault((r["model"],) + tuple((k, r[k]) for k in keys), []).append(r)
    for (model, *case), rows in groups.items():
        rows = sorted((r for r in rows if r[value_key] is not None), key=lambda r: r["target_error_m"])
        if not rows:
            continue
        x = [r["target_error_m"] for r in rows]
        y = np.array([r[value_key] for r in rows])
        lo = np.array([r["ci_low"] if r["ci_low"] is not None else v for r, v in zip(rows, y)])
        hi = np.array([r["ci_high"] if r["ci_high"] is not None else v for r, v in zip(rows, y)])
        label = ", ".join([style(model)["label"]] + [f"{k}={v}" for k, v in case])
        ax.errorbar(x, y, yerr=[y - lo, hi - y], marker="o", capsize=3, label=label, color=style(model).get("color"))
    ax.set_xlabel("target mean horizontal position error [m]")
    ax.set_ylabel({"critical_interval_s": "longest SM interval meeting the target [s]"}.get(
        value_key, "worst IMU grade k meeting the target"))
    ax.grid(alpha=0.3)
    _legend_or_none_found(ax)
    return fig


def _legend_or_none_found(ax) -> None:
    """The legend, or where no case found a value, say so on the empty axes (not an empty legend)."""
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=7)
    else:
        ax.text(0.5, 0.5, "no case found a value in the range searched", ha="center", va="center",
                transform=ax.transAxes)


def critical_interval(results: list[dict], ax=None):
    """Longest SM interval meeting each target error, per model."""
    return critical_inverse(results, "critical_interval_s", ax)


def critical_grade(results: list[dict], ax=None):
    """Worst (largest) IMU grade k meeting each target error, per model."""
    return critical_inverse(results, "critical_grade", ax)


def metric_lines(ds: xr.Dataset, x: str, line: str, model: str, metric: str = "mean_error_m", ax=None, logy: bool = False):
    """A metric of one model against sweep key ``x``, one line per value of ``line``."""
    fig, ax = _axes(ax)
    sel = ds[metric].sel(model=model)
    for value in ds[line].values:
        curve = sel.sel({line: value})
        ax.plot(ds[x].values, curve.values, marker="o", ms=3, label=f"{labels.axis_label(line)} = {value:g}")
    ax.set_xlabel(labels.axis_label(x))
    ax.set_ylabel(labels.axis_label(metric))
    ax.set_title(style(model)["label"])
    if logy:
        ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def crossing(data, ax=None, std: bool = False):
    """Both models' mean error (or across-run sd) against SM interval, with 4th-order fits."""
    from numpy.polynomial import Polynomial

    fig, ax = _axes(ax)
    t = data.interval_s
    for model, per_run in (("mems+sm", data.reference), ("vn+mems+sm", data.candidate)):
        y = per_run.std(axis=0, ddof=1) if std else per_run.mean(axis=0)
        ax.plot(t, y, "o", ms=3, color=style(model)["color"], label=style(model)["label"])
        if not std:
            fit = Polynomial.fit(t, y, min(4, len(t) - 1))
            fine = np.linspace(t[0], t[-1], 400)
            ax.plot(fine, fit(fine), "-", color=style(model)["color"], lw=1, label=f"{style(model)['label']} 4th-order fit")
    if not std:
        poly, direct = data.crossings()
        for value, name in ((poly, "poly4"), (direct, "direct")):
            if value is not None:
                ax.axvline(value, ls=":" if name == "direct" else "--", color="k", lw=1, label=f"crossing ({name}) {value:.0f} s")
    ax.set_xlabel("SM time (interval) [s]")
    ax.set_ylabel("std of run mean error [m]" if std else "mean error [m]")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _axes(ax):
    if ax is None:
        fig, ax = plt.subplots(figsize=(7, 4.5), constrained_layout=True)
        return fig, ax
    return ax.figure, ax


def error_vs_time_panels(results: dict[str, xr.Dataset], run: int = 0):
    """The paper's Fig. 2: one panel per model, X (blue) and Y (orange) error against time."""
    fig, axes = plt.subplots(1, len(results), figsize=(4.2 * len(results), 3.6), constrained_layout=True, squeeze=False)
    for ax, (model, ds), tag in zip(axes[0], results.items(), "abcdef"):
        err = ds.error_n.isel(run=run)
        ax.plot(ds.time, err.sel(axis="north"), color="tab:blue", lw=1, label="X (north)")
        ax.plot(ds.time, err.sel(axis="east"), color="tab:orange", lw=1, label="Y (east)")
        ax.set_title(f"({tag}) {style(model)['label']}")
        ax.set_xlabel("time [s]")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel("position error [m]")
    axes[0][0].legend(fontsize=8)
    return fig


def metric_lines_models(ds: xr.Dataset, x: str, models, metric: str = "mean_error_m", logy: bool = False, title: str | None = None, ax=None):
    """A metric against sweep key ``x``, one line per fusion model."""
    fig, ax = _axes(ax)
    for model in models:
        ax.plot(ds[x].values, ds[metric].sel(model=model).values, marker="o", ms=3, **style(model))
    ax.set_xlabel(labels.axis_label(x))
    ax.set_ylabel(labels.axis_label(metric))
    if logy:
        ax.set_yscale("log")
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return fig


def design_front(result: dict, ax=None):
    """Cost against error of every design combination, the Pareto front and the target."""
    fig, ax = _axes(ax)
    rows = result["rows"]
    for feasible, color, label in ((False, "tab:gray", "misses the target"), (True, "tab:blue", "meets the target")):
        pick = [r for r in rows if r["feasible"] == feasible]
        ax.scatter([r["cost"] for r in pick], [r["error_m"] for r in pick], s=10, color=color, alpha=0.5, label=label)
    front = result["pareto"]
    ax.step([r["cost"] for r in front], [r["error_m"] for r in front], where="post", color="tab:red", lw=1.2,
            label="Pareto front (screening value)")
    # an interval with an open end (p95 on few runs) has no bar to draw; the table prints '-'
    mc = [r for r in front if r.get("mc_low_m") is not None and r.get("mc_high_m") is not None]
    ax.errorbar([r["cost"] for r in mc], [r["mc_error_m"] for r in mc],
                yerr=[[r["mc_error_m"] - r["mc_low_m"] for r in mc], [r["mc_high_m"] - r["mc_error_m"] for r in mc]],
                fmt="none", ecolor="k", capsize=2, lw=0.8, label="Monte Carlo 95 % interval")
    ax.axhline(result["target_error_m"], ls="--", color="k", lw=1, label=f"target {result['target_error_m']:g} m")
    ax.set_xscale("symlog", linthresh=max(1.0, min((r["cost"] for r in rows if r["cost"] > 0), default=1.0)))
    ax.set_yscale("log")
    ax.set_xlabel("cost [catalog units]")
    ax.set_ylabel(f"{_DESIGN_METRIC[result['metric']]} [m]")
    ax.set_title(f"design: {result['combinations']} combinations, {result['runs']} Monte Carlo runs, seed {result['seed']}")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    return fig


_DESIGN_METRIC = {
    "mean": "mean horizontal position error",
    "p95": "95th percentile (over runs) of the mean horizontal error",
    "final": "final horizontal position error",
    "max": "largest horizontal position error",
}


def sm_fix_map(reference: np.ndarray, extent_m: tuple[float, float, float, float], true_n: np.ndarray,
               navigation_n: np.ndarray, fixes: dict[str, np.ndarray], run: int = 0, title: str | None = None, ax=None):
    """SM in the loop on the map: reference, true and navigation tracks, fixes and their errors.

    Parameters
    ----------
    reference : ndarray, shape (rows, cols), the map band in [0, 1].
    extent_m : (east min, east max, north min, north max) of the map in NED metres
        (pixel edges, as ``imshow`` wants them).
    true_n, navigation_n : ndarray, shape (samples, 3), m, NED, one run's tracks.
    fixes : the per-fix table (``scenematch.inloop.FixProvider.table``); rows of ``run`` are shown.
    """
    if ax is None:
        fig, ax = plt.subplots(figsize=(8, 7), constrained_layout=True)
    fig = ax.figure
    ax.imshow(reference, cmap="gray", extent=extent_m, origin="upper", vmin=0.0, vmax=1.0)
    ax.plot(true_n[:, 1], true_n[:, 0], color="tab:green", lw=1.2, label="true track")
    ax.plot(navigation_n[:, 1], navigation_n[:, 0], color="tab:red", lw=1.0, label="navigation")
    mine = fixes["run"] == run
    for status, marker, color in (("accepted", "o", "tab:blue"), ("rejected", "x", "tab:orange")):
        sel = mine & (fixes["status"] == status)
        ax.scatter(fixes["fix_y_m"][sel], fixes["fix_x_m"][sel], marker=marker, color=color, s=30, zorder=3,
                   label=f"{status} fix")
        for i in np.flatnonzero(sel):
            ax.plot([fixes["true_y_m"][i], fixes["fix_y_m"][i]], [fixes["true_x_m"][i], fixes["fix_x_m"][i]],
                    color=color, lw=0.8)
            ax.annotate(f"{fixes['fix_error_m'][i]:.0f} m", (fixes["fix_y_m"][i], fixes["fix_x_m"][i]), fontsize=7,
                        color=color, xytext=(4, 4), textcoords="offset points")
    sel = mine & (fixes["status"] == "lost")
    ax.scatter(fixes["predicted_y_m"][sel], fixes["predicted_x_m"][sel], marker="s", facecolors="none",
               edgecolors="tab:purple", s=30, zorder=3, label="lost fix (at the prediction)")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.legend(loc="best", fontsize=8)
    if title:
        ax.set_title(title)
    return fig


def sweep_lines(ds: xr.Dataset, x: str, hue: str | None = None, metric: str = "mean_error_m", ax=None):
    """A metric of any sweep against ``x``: a line per ``hue`` value and model, with the 95 %
    Monte Carlo interval where the Dataset has the metric's standard error; axes from the
    Dataset's ``long_name`` and ``units``. Every other dimension must have one value."""
    fig, ax = _axes(ax)
    data = ds[metric].squeeze(drop=True)
    se = ds.get(f"se_{metric}")
    se = se.squeeze(drop=True) if se is not None and bool((se > 0).any()) else None
    groups = [d for d in data.dims if d != x]
    for combo in itertools.product(*(range(data.sizes[d]) for d in groups)):
        pick = dict(zip(groups, combo))
        y = data.isel(pick)
        label = ", ".join(str(ds[d].values[i]) if d == "model" else f"{d} = {ds[d].values[i]:g}" for d, i in pick.items())
        model = str(ds["model"].values[pick["model"]]) if "model" in pick else None
        color = style(model).get("color") if model is not None and hue is None else None
        line = ax.plot(ds[x].values, y.values, marker="o", ms=3, label=label, color=color)[0]
        if se is not None:
            half = 1.959964 * se.isel(pick).values
            ax.fill_between(ds[x].values, y.values - half, y.values + half, color=line.get_color(), alpha=0.15)
    ax.set_xlabel(_attr_label(ds[x], x, labels))
    ax.set_ylabel(_attr_label(ds[metric], metric, labels))
    engine = ds.attrs.get("engine", "mc")
    how = "lincov (exact)" if engine == "lincov" else f"{ds.attrs.get('runs')} runs, 95 % interval shaded"
    ax.set_title(f"{labels.long_name(metric)}: {how}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    return fig


def _attr_label(da: xr.DataArray, key: str, labels) -> str:
    name = da.attrs.get("long_name", labels.long_name(key))
    unit = da.attrs.get("units", labels.unit(key))
    return name + (f" [{unit}]" if unit not in ("1", "") else "")


def allan_deviation(characterization, axes=None):
    """Allan deviation of each gyro and accelerometer axis, with its 68 % band, the
    fitted curve (dashed), the fitted white, floor and rate-random-walk lines (dotted)
    and the Gauss-Markov bias the scenario keys simulate (dash-dot, peak on the floor).

    ``characterization`` is a :class:`navtrade.characterize.Characterization`.
    """
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    fig = axes[0].figure
    units = {"gyro": "rad/s", "accel": "m/s$^2$"}
    for ax, (sensor, fits) in zip(axes, characterization.fits.items()):
        for name, fit, color in zip("xyz", fits, ("tab:red", "tab:green", "tab:blue")):
            tau = fit.tau_s
            ax.fill_between(tau, fit.adev_low, fit.adev_high, color=color, alpha=0.2, lw=0)
            ax.loglog(tau, fit.adev, "o", ms=2.5, color=color, label=f"{sensor} {name}")
            ax.loglog(tau, fit.model_adev(tau), "--", lw=1.0, color=color)
            lines = {
                "white": lambda n: n / np.sqrt(tau),
                "flicker": lambda f: np.full_like(tau, f),
                "rate_random_walk": lambda k: k * np.sqrt(tau / 3.0),
            }
            for term, line in lines.items():
                reading = fit.readings[term]
                if reading is not None:
                    ax.loglog(tau, line(reading.value), ":", lw=0.8, color=color)
            if fit.gauss_markov_sigma is not None:
                gm = allan.gauss_markov_avar(tau, fit.gauss_markov_sigma.value, fit.gauss_markov_correlation_s)
                ax.loglog(tau, np.sqrt(gm), "-.", lw=0.8, color=color)
        ax.set_xlabel(r"averaging time $\tau$ [s]")
        ax.set_ylabel(f"Allan deviation [{units[sensor]}]")
        ax.grid(alpha=0.3, which="both")
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title("gyro: slopes -1/2 (ARW), 0 (floor), +1/2 (RRW)", fontsize=9)
    axes[1].set_title("accelerometer: slopes -1/2 (VRW), 0 (floor), +1/2 (RRW)", fontsize=9)
    return fig
