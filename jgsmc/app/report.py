"""Metrics tables of a run: the terminal table, a markdown table, CSV and JSON records.

One ``Row`` per controller, built from its ``Result`` (numpy values, no JAX
tracing). A diverged controller is never summarised as if it had finished: its
row says DIVERGED and when, in every format.
"""

from __future__ import annotations

import csv
import io
import math
from typing import NamedTuple

import numpy as np

from jgsmc.metrics import Metrics

# The table's columns: (Metrics field, terminal header, markdown header, format).
_PER_JOINT = (
    ("rms_window", "RMS win", "RMS, t ≥ t_w [deg]", "g"),
    ("max_window", "max win", "max, t ≥ t_w [deg]", "g"),
    ("final", "final", "final [deg]", "g"),
    ("peak_tau", "peak tau", "peak τ [N m]", "g"),
    ("chattering", "chatter", "chattering [N m/s]", "g"),
)
_TRANSIENT = (
    ("rms", "RMS", "RMS, whole run [deg]", "g"),
    ("iae", "IAE", "IAE [deg s]", "g"),
    ("itae", "ITAE", "ITAE [deg s²]", "g"),
)
_SCALAR = (
    ("effort", "effort", "effort ∫‖τ‖² [N² m² s]", "g"),
    ("sigma_in_zeta", "in zeta", "‖σ‖ ≤ ζ", "f"),
    ("eq16_held", "eq16", "Eq. 16 held", "f"),
)


class Row(NamedTuple):
    """One controller's outcome. metrics: ``Metrics`` fields as numpy values;
    variant: its smoothing or form ('' if the law has none)."""

    name: str
    law: str
    variant: str
    metrics: dict
    diverged: bool
    diverged_time: float
    flags: tuple = ()  # metrics every law defines that are not finite (overflow)


def make_row(spec, result) -> Row:
    """A ``Row`` from a ``ControllerSpec`` and its rollout ``Result``."""
    c = spec.controller
    variant = getattr(c, "smoothing", None) or getattr(c, "form", None) or ""
    metrics = {k: np.asarray(v) for k, v in result.metrics._asdict().items()}
    t_div = float(result.diverged_time)
    flags = nonfinite(metrics)
    return Row(spec.label, spec.law, variant, metrics, bool(result.diverged), t_div, flags)


def nonfinite(metrics: dict) -> tuple[str, ...]:
    """The metrics every law defines that are NaN or infinite (an overflow the
    blow-up bound did not catch, e.g. a 1e300 kg arm's infinite effort)."""
    from jgsmc.montecarlo import DEFINED

    with np.errstate(all="ignore"):
        return tuple(
            k
            for k, v in metrics.items()
            if k in DEFINED and not np.all(np.isfinite(np.asarray(v, dtype=float)))
        )


def rows_from_document(doc: dict) -> list[Row]:
    """The rows of a finished run, from its metrics.json (null read back as NaN)."""
    rows = []
    for name, rec in doc["controllers"].items():
        metrics = {
            k: np.asarray(np.nan if rec[k] is None else rec[k], dtype=float)
            for k in Metrics._fields
            if k != "diverged"
        }
        t_div = math.nan if rec["diverged_time"] is None else rec["diverged_time"]
        flags = tuple(rec.get("flags", ()))
        rows.append(Row(name, rec["law"], rec["variant"], metrics, rec["diverged"], t_div, flags))
    return rows


def _fmt(x: float, kind: str = "g") -> str:
    if not math.isfinite(x):
        return "-" if math.isnan(x) else str(x)
    if kind == "f":
        return f"{x:.3f}"
    if abs(x) >= 1e6:  # scientific: a 1e300 never prints as 300 digits
        return f"{x:.4g}"
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:#.4g}".rstrip(".")


def _diverged_note(r: Row) -> str:
    if not r.diverged and r.flags:
        return f"NON-FINITE {', '.join(r.flags)}"
    return f"DIVERGED at t = {r.diverged_time:.4g} s"


def _flagged(r: Row) -> bool:
    return bool(r.diverged or r.flags)


def terminal_table(rows: list[Row], t_window: float) -> str:
    """An aligned table, one line per controller and joint (scalars on the first)."""
    head = ["controller", "joint"] + [h for _, h, _, _ in _PER_JOINT + _SCALAR]
    lines = [head]
    for r in rows:
        if _flagged(r):
            lines.append([r.name, _diverged_note(r)])
            continue
        n = r.metrics["rms_window"].shape[-1]
        for j in range(n):
            cells = [r.name if j == 0 else "", str(j + 1)]
            cells += [_fmt(float(r.metrics[k][j]), f) for k, _, _, f in _PER_JOINT]
            cells += [_fmt(float(r.metrics[k]), f) if j == 0 else "" for k, _, _, f in _SCALAR]
            lines.append(cells)
    widths = [
        max(len(line[i]) for line in lines if len(line) > i and len(line) > 2)
        for i in range(len(head))
    ]
    out = [
        f"Post-transient window t >= {t_window:g} s; errors in deg, torques in N m, "
        "effort in N^2 m^2 s, chattering in N m/s."
    ]
    for line in lines:
        if len(line) == 2:  # a diverged controller
            out.append(f"{line[0]:<{widths[0]}}  {line[1]}")
        else:
            left = f"{line[0]:<{widths[0]}}"
            rest = "  ".join(f"{c:>{w}}" for c, w in zip(line[1:], widths[1:], strict=True))
            out.append(f"{left}  {rest}".rstrip())
    return "\n".join(out)


def markdown_table(rows: list[Row], t_window: float, kind: str = "steady") -> str:
    """One row per controller; per-joint cells read 'joint 1 / joint 2 / ...'.
    kind 'steady': the post-transient columns of the terminal table; 'transient':
    whole-run RMS, IAE and ITAE, which weigh the transient from e(0)."""
    per_joint, scalar = (_PER_JOINT, _SCALAR) if kind == "steady" else (_TRANSIENT, ())
    head = ["controller"] + [m.replace("t_w", f"{t_window:g} s") for _, _, m, _ in per_joint]
    head += [m for _, _, m, _ in scalar]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        if _flagged(r):
            cells = [r.name, f"**{_diverged_note(r)}**"] + [""] * (len(head) - 2)
        else:
            cells = [r.name]
            cells += [
                " / ".join(_fmt(float(x), f) for x in r.metrics[k]) for k, _, _, f in per_joint
            ]
            cells += [_fmt(float(r.metrics[k]), f) for k, _, _, f in scalar]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def markdown_report(rows: list[Row], t_window: float) -> str:
    """metrics.md: both markdown tables under headings."""
    return (
        f"## After the transient (t >= {t_window:g} s)\n\n"
        + markdown_table(rows, t_window, "steady")
        + "\n## Whole run, transient included\n\n"
        + markdown_table(rows, t_window, "transient")
    )


def csv_rows(rows: list[Row]) -> list[dict]:
    """Flat records: one column per metric and joint (rms_window_j1, ...), full precision."""
    out = []
    for r in rows:
        rec = {
            "name": r.name,
            "law": r.law,
            "variant": r.variant,
            "diverged": r.diverged,
            "diverged_time": r.diverged_time,
        }
        for k in Metrics._fields:
            if k == "diverged":
                continue
            v = r.metrics[k]
            if v.ndim == 0:
                rec[k] = float(v)
            else:
                rec.update({f"{k}_j{j + 1}": float(x) for j, x in enumerate(v)})
        out.append(rec)
    return out


def to_csv(rows: list[Row]) -> str:
    records = csv_rows(rows)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(records[0]), lineterminator="\n")
    writer.writeheader()
    writer.writerows(records)
    return buf.getvalue()


def metrics_document(rows: list[Row], meta: dict) -> dict:
    """What metrics.json holds: ``meta`` (run settings) and, per controller name,
    law, variant, diverged, diverged_time and every ``Metrics`` field (lists per joint)."""
    controllers = {}
    for r in rows:
        rec = {
            "law": r.law,
            "variant": r.variant,
            "diverged": r.diverged,
            "diverged_time": r.diverged_time,
            "flags": list(r.flags),
        }
        for k, v in r.metrics.items():
            if k != "diverged":
                rec[k] = v.tolist() if v.ndim else v.item()
        controllers[r.name] = rec
    return {"meta": meta, "units": UNITS, "controllers": controllers}


UNITS = {
    "rms, rms_window, max, max_window, final": "deg (per joint)",
    "iae": "deg s",
    "ise": "deg^2 s",
    "itae": "deg s^2",
    "effort": "N^2 m^2 s (int ||tau||^2 dt)",
    "uk_cost": "int tau^T D^-1 tau dt",
    "peak_tau": "N m (per joint)",
    "chattering": "N m / s (total variation of tau per second)",
    "sigma_in_zeta, eq16_held": "fraction of steps (GSMC only, null otherwise)",
    "eq16_margin": "smallest margin of Eq. 16 (GSMC only)",
    "diverged_time": "s (null if none)",
}


def add_arguments(parser) -> None:
    from pathlib import Path

    parser.add_argument(
        "run",
        type=Path,
        metavar="RUN",
        help="a finished simulate run folder (it holds metrics.json)",
    )
    parser.add_argument(
        "--format",
        choices=("terminal", "markdown", "csv"),
        default="terminal",
        help="table format (default: terminal)",
    )


def run(args) -> int:
    """A finished run's tables, printed."""
    from jgsmc.app.runfiles import damaged, read_json
    from jgsmc.config.errors import ConfigError

    path = args.run / "metrics.json"
    if not path.is_file():
        raise ConfigError("RUN", f"{args.run} holds no metrics.json", "give a simulate run folder")
    doc = read_json(path)
    try:  # a hand-edited file: a missing key, a string for a number, a list for a table
        rows, t_window = rows_from_document(doc), float(doc["meta"]["t_window"])
        if args.format == "terminal":
            text = terminal_table(rows, t_window) + "\n"
        else:
            text = markdown_report(rows, t_window) if args.format == "markdown" else to_csv(rows)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as e:
        raise damaged(path, f"{type(e).__name__}: {' '.join(str(e).split())[:200]}") from None
    print(text, end="")
    return 0
