"""Figures. Each takes results and an optional Axes and returns the Figure."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import xarray as xr  # noqa: E402

MODEL_STYLE = {
    "mems": {"color": "tab:gray", "label": "MEMS"},
    "mems+sm": {"color": "tab:blue", "label": "MEMS+SM"},
    "vn+mems+sm": {"color": "tab:red", "label": "VN+MEMS+SM"},
    "eskf": {"color": "tab:green", "label": "ESKF (VO+SM)"},
}


def style(model: str) -> dict:
    return MODEL_STYLE.get(model, {"label": model})


def error_vs_time(results: dict[str, xr.Dataset], run: int = 0, title: str | None = None, axes=None):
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
    if title:
        axes[0].set_title(title)
    return fig


def save(fig, path) -> None:
    fig.savefig(path, dpi=110)
    plt.close(fig)
