"""The figures of ``jgsmc worst``: the worst arm's tracking error against the nominal
arm's, and the worst value found against rollouts spent (search and baselines)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

from jgsmc.app.mc_plots import save
from jgsmc.app.plots import controller_colours


def tracking(arrays: dict, label: str, path: Path) -> None:
    """e(t) [deg] per joint, nominal and worst arm, one panel per joint."""
    n = arrays["e_worst"].shape[-1]
    fig = Figure(figsize=(7, 1.6 * n + 0.8), layout="constrained")
    axes = fig.subplots(n, 1, sharex=True, squeeze=False)[:, 0]
    for j, ax in enumerate(axes):
        ax.plot(arrays["t"], arrays["e_nominal"][:, j], lw=1, label="nominal arm")
        ax.plot(arrays["t"], arrays["e_worst"][:, j], lw=1, label="worst arm found")
        ax.set_ylabel(f"e{j + 1} [deg]", fontsize=8)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("time t [s]")
    fig.suptitle(f"{label}: tracking error, worst arm against nominal", fontsize=10)
    save(fig, path)


def convergence(record: dict, path: Path) -> None:
    """Worst value found against rollouts: the search, and each baseline's median
    over seeds with its range."""
    fig = Figure(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    colours = controller_colours(1 + len(record["baselines"]))
    s = record["search"]
    ax.plot(s["rollouts"], s["worst"], color=colours[0], lw=2, label="gradient ascent")
    for c, (method, runs) in zip(colours[1:], record["baselines"].items(), strict=True):
        grid = np.unique(np.concatenate([r["rollouts"] for r in runs]))
        ys = np.stack([_step_at(r["rollouts"], r["worst"], grid) for r in runs])
        ax.plot(grid, np.nanmedian(ys, axis=0), color=c, label=f"{method} (median of {len(runs)})")
        ax.fill_between(grid, np.nanmin(ys, axis=0), np.nanmax(ys, axis=0), color=c, alpha=0.2)
    ax.set_xscale("log")
    ax.set_xlabel("rollouts spent")
    ax.set_ylabel(record["objective"]["metric"])
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(f"{record['controller']}: worst value found", fontsize=10)
    save(fig, path)


def _step_at(x, y, grid) -> np.ndarray:
    """The best-so-far y at each grid point (NaN before the first evaluation)."""
    x, y = np.asarray(x), np.asarray(y, float)
    i = np.searchsorted(x, grid, side="right") - 1
    return np.where(i >= 0, y[np.clip(i, 0, None)], np.nan)
