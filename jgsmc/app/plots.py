"""Figures of a run, the equivalents of the paper's Figs. 1-6, from numpy arrays.

Input is the layout of a run's ``trajectories.npz`` (``jgsmc.app.cli.run_arrays``):
names, laws (C,), t (T,), q_ref (T, n), and q, e, tau (C, T, n) in rad and N m,
t_window (), diverged_time (C,) (NaN if the controller did not diverge). Per joint j of n:
fig{j} tracking, fig{n + j} tracking error, fig{2n + j} torque, so a two-link
run numbers them as the paper does; plus ``overview.png``, a 3 x n grid.
``jgsmc plot`` (``jgsmc.app.replot``) redraws them from a finished run.

Matplotlib's ``Figure`` is used without pyplot: no global backend is set and
nothing is drawn on screen (the Agg canvas renders the PNGs). No JAX here.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib import colormaps
from matplotlib.figure import Figure

DPI = 150
DEG = 180.0 / np.pi
_RC = {"fontsize": 9}
_LINESTYLES = ("-", "--", "-.", ":")


def controller_colours(count: int) -> list:
    """One fixed colour per controller, in config order, the same in every figure."""
    cmap = colormaps["tab10" if count <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(count)]


def controller_styles(laws) -> list[str]:
    """Solid for the first controller of each law, then dashed, dash-dotted, dotted:
    variants of one law (which may coincide, e.g. GSMC 'sat' and 'linear') stay visible."""
    seen: dict[str, int] = {}
    styles = []
    for law in laws:
        styles.append(_LINESTYLES[seen.get(str(law), 0) % len(_LINESTYLES)])
        seen[str(law)] = seen.get(str(law), 0) + 1
    return styles


def _masked(arrays: dict) -> dict[str, np.ndarray]:
    """q, e, tau with every sample from a controller's divergence on set to NaN,
    so a blown-up run shows where it ended instead of rescaling the axes."""
    t, t_div = arrays["t"], np.asarray(arrays["diverged_time"], dtype=float)
    after = np.isfinite(t_div)[:, None] & (t[None, :] >= np.nan_to_num(t_div, nan=np.inf)[:, None])
    out = {}
    for k in ("q", "e", "tau"):
        a = np.array(arrays[k], dtype=float)
        a[after] = np.nan
        out[k] = a
    return out


def _looks(arrays: dict) -> list[tuple[str, tuple, str]]:
    """(label, colour, line style) per controller."""
    names = [str(x) for x in arrays["names"]]
    laws = arrays["laws"] if "laws" in arrays else names
    return list(zip(names, controller_colours(len(names)), controller_styles(laws), strict=True))


def _draw_lines(ax, t, ys, looks, window=None):
    keep = slice(None) if window is None else t >= window
    for y, (name, colour, style) in zip(ys, looks, strict=True):
        ax.plot(t[keep], y[keep], color=colour, ls=style, lw=1.1, label=name)


def _style(ax, ylabel, xlabel="time t [s]"):
    ax.set_xlabel(xlabel, **_RC)
    ax.set_ylabel(ylabel, **_RC)
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.tick_params(labelsize=8)


def tracking_figure(arrays: dict, j: int) -> Figure:
    """Joint j's angle under each controller against the reference (Figs. 1-2)."""
    m, looks = _masked(arrays), _looks(arrays)
    fig = Figure(figsize=(6.4, 3.4), layout="constrained")
    ax = fig.add_subplot()
    t = arrays["t"]
    ax.plot(t, DEG * arrays["q_ref"][:, j], "k--", lw=1.3, label="reference $q_d$")
    _draw_lines(ax, t, DEG * m["q"][:, :, j], looks)
    _style(ax, f"joint {j + 1} angle $q_{j + 1}$ [deg]")
    ax.set_title(f"Joint {j + 1}: trajectory tracking", **_RC)
    ax.legend(fontsize=7, ncol=min(4, len(looks) + 1), loc="best")
    return fig


def _two_panel(arrays: dict, j: int, key: str, scale: float, ylabel: str, title: str):
    """Full horizon above, the post-transient window t >= t_window below."""
    m, looks, t = _masked(arrays), _looks(arrays), arrays["t"]
    t_w = float(arrays["t_window"])
    ys = scale * m[key][:, :, j]
    fig = Figure(figsize=(6.4, 5.0), layout="constrained")
    top, bottom = fig.subplots(2, 1)
    _draw_lines(top, t, ys, looks)
    top.axvspan(t_w, t[-1], color="0.92", zorder=0)
    _style(top, ylabel)
    top.set_title(f"Joint {j + 1}: {title}", **_RC)
    top.legend(fontsize=7, ncol=min(4, len(looks)), loc="best")
    _draw_lines(bottom, t, ys, looks, window=t_w)
    _style(bottom, ylabel)
    bottom.set_title(f"after the transient, t ≥ {t_w:g} s (shaded above)", **_RC)
    return fig


def error_figure(arrays: dict, j: int) -> Figure:
    """Joint j's tracking error e = q - q_d in degrees (Figs. 3-4)."""
    return _two_panel(arrays, j, "e", DEG, f"tracking error $e_{j + 1}$ [deg]", "tracking error")


def torque_figure(arrays: dict, j: int) -> Figure:
    """Joint j's applied torque (Figs. 5-6)."""
    return _two_panel(arrays, j, "tau", 1.0, f"torque $\\tau_{j + 1}$ [N m]", "control input")


def overview_figure(arrays: dict) -> Figure:
    """Tracking, error (with a post-transient inset) and torque for every joint."""
    m, looks, t = _masked(arrays), _looks(arrays), arrays["t"]
    n, t_w = arrays["q_ref"].shape[1], float(arrays["t_window"])
    fig = Figure(figsize=(4.2 * n, 8.0), layout="constrained")
    axes = np.asarray(fig.subplots(3, n, sharex=True, squeeze=False))
    for j in range(n):
        ax = axes[0, j]
        ax.plot(t, DEG * arrays["q_ref"][:, j], "k--", lw=1.2, label="reference")
        _draw_lines(ax, t, DEG * m["q"][:, :, j], looks)
        _style(ax, f"$q_{j + 1}$ [deg]", xlabel="")
        ax.set_title(f"joint {j + 1}", **_RC)
        _draw_lines(axes[1, j], t, DEG * m["e"][:, :, j], looks)
        _style(axes[1, j], f"error $e_{j + 1}$ [deg]", xlabel="")
        inset = axes[1, j].inset_axes(_inset_box(arrays["e"][:, 0, j]))
        _draw_lines(inset, t, DEG * m["e"][:, :, j], looks, window=t_w)
        inset.set_title(f"t ≥ {t_w:g} s", fontsize=7, pad=2)
        inset.tick_params(labelsize=6)
        inset.grid(True, lw=0.3, alpha=0.5)
        _draw_lines(axes[2, j], t, m["tau"][:, :, j], looks)
        _style(axes[2, j], f"torque $\\tau_{j + 1}$ [N m]")
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=min(6, len(labels)), fontsize=8)
    return fig


def _inset_box(e0: np.ndarray) -> list[float]:
    """Errors decay from e(0) towards 0, so the corner on e(0)'s side is empty late on."""
    low = np.nanmean(e0) < 0
    return [0.42, 0.08 if low else 0.42, 0.55, 0.5]


def write_figures(folder: Path, arrays: dict) -> list[Path]:
    """Save every figure as PNG at 150 dpi into ``folder``; returns the paths."""
    folder = Path(folder)
    n = arrays["q_ref"].shape[1]
    figures = {}
    for j in range(n):
        figures[f"fig{j + 1}_tracking_joint{j + 1}.png"] = tracking_figure(arrays, j)
        figures[f"fig{n + j + 1}_error_joint{j + 1}.png"] = error_figure(arrays, j)
        figures[f"fig{2 * n + j + 1}_torque_joint{j + 1}.png"] = torque_figure(arrays, j)
    figures["overview.png"] = overview_figure(arrays)
    paths = []
    for name, fig in sorted(figures.items()):
        save(fig, folder / name)
        paths.append(folder / name)
    return paths


def save(fig: Figure, path: Path) -> None:
    """PNG through ``atomic_write``: an interrupted run never leaves half a figure,
    and a symlink in the figure's place is replaced, never written through."""
    from jgsmc.app.writes import atomic_write

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=DPI)
    atomic_write(Path(path), buf.getvalue())


def select(arrays: dict, names: list[str]) -> dict:
    """The arrays of the named controllers only, in the order given."""
    index = [list(map(str, arrays["names"])).index(n) for n in names]
    per_controller = ("names", "laws", "diverged_time", "q", "dq", "e", "tau", "surface")
    return {k: (np.asarray(v)[index] if k in per_controller else v) for k, v in arrays.items()}
