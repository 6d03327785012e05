"""Figures of a Monte-Carlo study: percentile bands over time and ECDFs, per controller.

Plain functions of NumPy arrays; the CLI gathers the arrays from the chunk
files. As in ``jgsmc.app.plots``, matplotlib's ``Figure`` is used without pyplot
(no global backend, nothing drawn on screen) and colours follow config order.
"""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from jgsmc.app.plots import controller_colours, save  # noqa: F401 (save: the commands' import)

BAND = (5, 50, 95)


def percentile_bands(x: np.ndarray, good: np.ndarray) -> np.ndarray:
    """p5, p50, p95 over the good samples at each time: x (N, T, n) -> (3, T, n)."""
    if not good.any():
        return np.full((len(BAND),) + x.shape[1:], np.nan)
    return np.percentile(x[good], BAND, axis=0)


def bands_figure(
    t: np.ndarray, series: dict[str, dict[str, np.ndarray]], title: str, log: tuple[str, ...] = ()
) -> Figure:
    """Median and 5-95 % band over time, one panel per (quantity, joint).

    series: {controller: {quantity label: (3, T, n) from ``percentile_bands``}};
    quantities named in ``log`` get a log y axis (steady-state errors differ by
    decades between laws, invisible next to the transient on a linear axis).
    """
    quantities = list(next(iter(series.values())))
    n = next(iter(series.values()))[quantities[0]].shape[-1]
    fig = Figure(figsize=(5.5 * n, 3.0 * len(quantities)), layout="constrained")
    axes = fig.subplots(len(quantities), n, sharex=True, squeeze=False)
    for colour, (label, bands) in zip(controller_colours(len(series)), series.items(), strict=True):
        for r, name in enumerate(quantities):
            lo, mid, hi = bands[name]
            for j in range(n):
                axes[r, j].fill_between(t, lo[:, j], hi[:, j], color=colour, alpha=0.2, lw=0)
                axes[r, j].plot(t, mid[:, j], color=colour, lw=1.1, label=label)
    for r, name in enumerate(quantities):
        for j in range(n):
            axes[r, j].set_ylabel(f"joint {j + 1}: {name}", fontsize=9)
            axes[r, j].grid(True, lw=0.4, alpha=0.5)
            if name in log:
                axes[r, j].set_yscale("log")
    for ax in axes[-1]:
        ax.set_xlabel("time t [s]", fontsize=9)
    axes[0, 0].legend(title="median, 5-95 % band", fontsize=8, title_fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig


def ecdf_figure(columns: dict[str, dict[str, np.ndarray]], title: str) -> Figure:
    """ECDF of each headline metric: one panel per metric, one line per controller.

    columns: {metric column: {controller: its values over the good samples}}.
    """
    k = len(columns)
    ncols = min(k, 3)
    nrows = -(-k // ncols)
    fig = Figure(figsize=(4.6 * ncols, 3.3 * nrows), layout="constrained")
    axes = fig.subplots(nrows, ncols, squeeze=False)
    for ax, (metric, per_ctrl) in zip(axes.flat, columns.items(), strict=False):
        colours = controller_colours(len(per_ctrl))
        positive = True
        for colour, (label, x) in zip(colours, per_ctrl.items(), strict=True):
            x = np.sort(x[np.isfinite(x)])
            if x.size:
                ax.step(
                    x, np.arange(1, x.size + 1) / x.size, where="post", color=colour, label=label
                )
                positive &= bool(x[0] > 0)
        if positive:
            ax.set_xscale("log")  # metrics of robust laws span decades
            ax.xaxis.set_minor_formatter(NullFormatter())  # minor labels overlap
        ax.set_xlabel(metric, fontsize=9)
        ax.set_ylabel("fraction of samples <= x", fontsize=9)
        ax.set_ylim(0, 1.02)
        ax.grid(True, lw=0.4, alpha=0.5)
    for ax in list(axes.flat)[k:]:
        ax.set_visible(False)
    axes[0, 0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    return fig
