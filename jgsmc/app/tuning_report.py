"""What a tuning run shows: the before/after table on the test set and the figures.

Plain functions of NumPy arrays and history records (no JAX tracing). Figures use
matplotlib's ``Figure`` without pyplot, as ``jgsmc.app.plots`` does; the before/after
trajectory figures are ``jgsmc.app.plots``' own, with 'before' and 'after' drawn as
two controllers.
"""

from __future__ import annotations

import math

import numpy as np
from matplotlib.figure import Figure

from jgsmc.montecarlo import bad_samples, metric_columns, statistics

# (Metrics field, what the table calls it): the before/after rows.
ROWS = (
    ("rms", "RMS error, whole run [deg]"),
    ("rms_window", "RMS error, t >= t_w [deg]"),
    ("max_window", "max error, t >= t_w [deg]"),
    ("effort", "effort int ||tau||^2 [N^2 m^2 s]"),
    ("uk_cost", "UK cost int tau^T D^-1 tau"),
    ("peak_tau", "peak |tau| [N m]"),
    ("chattering", "chattering [N m/s]"),
)


def columns(metrics) -> dict[str, np.ndarray]:
    """Per-sample columns of a batched ``Metrics`` plus the joint-RMS of the
    per-joint RMS columns (``rms_all``, ``rms_window_all``): one tracking number."""
    cols = metric_columns(metrics)
    for name in ("rms", "rms_window"):
        per = np.asarray(getattr(metrics, name))
        cols[f"{name}_all"] = np.sqrt(np.mean(per**2, axis=-1))
    return cols


def _fmt(x) -> str:
    if x is None or not math.isfinite(x):
        return "-"
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:#.4g}".rstrip(".")


def _change(a, b) -> str:
    if a is None or b is None or not a:
        return "-"
    return f"{100 * (b - a) / abs(a):+.1f} %"


def before_after_table(before: dict, after: dict, t_window: float, half: dict | None = None) -> str:
    """Markdown: mean and p95 over the good samples, before and after, the change of
    the mean, and (``half``) the tuned gains' mean again at half the step: tuned
    gains that only work because of the integrator's step show up there.
    ``before``/``after``/``half``: ``columns`` of the test-set metrics."""
    head = "| metric | before: mean | before: p95 | after: mean | after: p95 | change of mean |"
    lines = [head, "|---|---|---|---|---|---|"]
    if half is not None:
        lines = [head + " after at dt/2: mean |", "|---|---|---|---|---|---|---|"]
    sets = [before, after] + ([half] if half is not None else [])
    bad = [bad_samples(c) for c in sets]
    for col, label in _row_names(before):
        st = [statistics(c[col], b) for c, b in zip(sets, bad, strict=True)]
        cells = [
            label.replace("t_w", f"{t_window:g} s"),
            _fmt(st[0]["mean"]),
            _fmt(st[0]["p95"]),
            _fmt(st[1]["mean"]),
            _fmt(st[1]["p95"]),
            _change(st[0]["mean"], st[1]["mean"]),
        ]
        cells += [_fmt(s["mean"]) for s in st[2:]]
        lines.append("| " + " | ".join(cells) + " |")
    counts = [str(int(b.sum())) for b in bad]
    tail = f" {counts[2]} |" if half is not None else ""
    lines.append(f"| diverged samples | {counts[0]} | | {counts[1]} | | |{tail}")
    return "\n".join(lines) + "\n"


def _row_names(cols: dict) -> list[tuple[str, str]]:
    names = [
        ("rms_all", "RMS error over joints, whole run [deg]"),
        ("rms_window_all", "RMS error over joints, t >= t_w [deg]"),
    ]
    for field, label in ROWS:
        for c in cols:
            if c == field or c.startswith(f"{field}_j"):
                names.append((c, label + (f", joint {c.rsplit('_j', 1)[1]}" if "_j" in c else "")))
    return names


def gains_table(names, start, tuned, free) -> str:
    """Markdown: each gain entry before and after, and whether it was free."""
    lines = ["| gain | start | tuned | |", "|---|---|---|---|"]
    for n, a, b, f in zip(names, start, tuned, free, strict=True):
        lines.append(f"| {n} | {a:.6g} | {b:.6g} | {'free' if f else 'frozen'} |")
    return "\n".join(lines) + "\n"


def loss_figure(history: list, tests: list) -> Figure:
    """Training loss per step (rejected steps marked) and test loss where evaluated."""
    fig = Figure(figsize=(6.4, 3.6), layout="constrained")
    ax = fig.add_subplot()
    steps = np.array([h["step"] for h in history])
    loss = np.array([h["loss"] for h in history], dtype=float)
    ok = np.array([h["accepted"] for h in history], dtype=bool)
    ax.plot(steps[ok], loss[ok], lw=1.2, label="train (batch)")
    if (~ok).any():
        y = np.nanmax(loss[ok]) if ok.any() else 1.0
        label = "rejected (non-finite or exploding)"
        ax.plot(steps[~ok], np.full((~ok).sum(), y), "rx", label=label)
    if tests:
        ax.plot(
            [t["step"] for t in tests],
            [t["loss"] for t in tests],
            "o-",
            ms=4,
            label="test (held out)",
        )
    ax.set_xlabel("step", fontsize=9)
    ax.set_ylabel("loss", fontsize=9)
    if np.all(loss[ok] > 0):
        ax.set_yscale("log")
    ax.grid(True, lw=0.4, alpha=0.5)
    ax.legend(fontsize=8)
    return fig


def report_markdown(
    *,
    title: str,
    meta: dict,
    gains: str,
    table: str,
    stopped: str,
    figures: list[str],
    fragment: str,
) -> str:
    """The run's report.md."""
    lines = [f"# {title}", ""]
    lines += [f"- {k}: {v}" for k, v in meta.items()]
    lines += [
        "",
        f"Stopped: {stopped}.",
        "",
        "## Gains",
        "",
        gains,
        "## Test set, before and after",
        "",
        table,
        "## Figures",
        "",
    ]
    lines += [f"![{f}]({f})" for f in figures]
    lines += ["", "## Tuned controller (tuned.toml)", "", "```toml", fragment.rstrip(), "```", ""]
    return "\n".join(lines)


__all__ = ["ROWS", "before_after_table", "columns", "gains_table", "loss_figure", "report_markdown"]
