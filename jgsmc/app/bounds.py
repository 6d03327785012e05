"""Bounds on a run's time and on the file names it makes, checked before the work.

Each check raises ``ConfigError`` naming the field, the estimate and the bound,
so every command refuses in one line, ``--check`` included. docs/cli.md ("Size
bounds") lists them for users with how each is derived; the bounds on the config
itself (file, seeds, joints, control delay, step counts) are checked while it is
read (``jgsmc.config.limits``):

- a run's time: before it starts, a floor from the operations its steps take
  at least and the machine's peak rate (``check_time_floor``); once units of
  work (steps, chunks, segments) are timed, the whole run's estimated from
  them (``check_eta``). A run past the budget (``--budget``, hours) is
  refused, unless ``--budget inf``;
- file names made from user names: at most ``MAX_STEM`` characters, escaped,
  the rest replaced by a hash (``file_stem``).
"""

from __future__ import annotations

import hashlib
import math
import os
import re

from jgsmc.config.errors import ConfigError

MAX_STEM = 64
DEFAULT_BUDGET_HOURS = 24.0

_budget = {"hours": DEFAULT_BUDGET_HOURS}


def file_stem(name: str) -> str:
    """A user's name as part of a file name (after a prefix of the caller's):
    characters other than letters, digits, '_', '.' and '-' become '_' (so no
    '/'), and a name longer than ``MAX_STEM`` keeps its first characters and a
    hash of the whole name."""
    slug = re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "_"
    if len(slug) <= MAX_STEM:
        return slug
    digest = hashlib.sha256(name.encode("utf-8", "surrogatepass")).hexdigest()[:12]
    return f"{slug[: MAX_STEM - 13]}-{digest}"


# ---------------------------------------------------------------------------
# A run's time


def set_budget(hours: float) -> None:
    """The time budget of this process's run, in hours (inf: none); the CLI's --budget."""
    _budget["hours"] = hours


def budget_hours() -> float:
    return _budget["hours"]


def check_eta(done: float, total: float, elapsed: float, field: str, unit: str) -> None:
    """Refuse a run whose estimate from ``done`` of ``total`` units timed over
    ``elapsed`` seconds is past the budget."""
    hours = _budget["hours"]
    if not (done > 0 and elapsed > 0) or math.isinf(hours):
        return
    estimate = elapsed / done * total
    if estimate > hours * 3600.0:
        raise ConfigError(
            field,
            f"{total:,.0f} {unit} at {elapsed / done:.3g} s each would take about "
            f"{human_time(estimate)}, past the budget of {hours:g} h",
            f"lower {field.rsplit('.', 1)[-1]}, or pass --budget HOURS (--budget inf: no limit)",
        )


# A floor on a run's time, known before anything is compiled: every RK4 step
# evaluates the dynamics 4 times and each evaluation touches at least the n**2
# entries of the mass matrix, so a step costs at least 4 n**2 floating-point
# operations (a gradient step at least twice that). No CPU core does more than
# PEAK_CORE_FLOPS (2 FMA units x 8 float64 lanes x 2 flops at 6 GHz, above any
# made) and no accelerator more than PEAK_DEVICE_FLOPS, so a run whose floor
# is past the budget cannot finish in it on this machine, whatever it compiles to.
PEAK_CORE_FLOPS = 2e11
PEAK_DEVICE_FLOPS = 1e15


def step_flops(n_joints: int, gradient: bool = False) -> float:
    """The fewest floating-point operations one RK4 step of an n-joint arm takes."""
    return (8.0 if gradient else 4.0) * n_joints**2


def peak_flops() -> float:
    """What this machine's JAX devices can do at most, per second."""
    import jax

    devices = jax.devices()
    if devices[0].platform == "cpu":
        return (os.cpu_count() or 1) * PEAK_CORE_FLOPS
    return len(devices) * PEAK_DEVICE_FLOPS


def check_time_floor(flops: float, field: str, what: str) -> None:
    """Refuse, before any work, a run of ``flops`` that cannot end within the budget
    even at this machine's peak rate (``what``: the run, for the message)."""
    hours = _budget["hours"]
    if math.isinf(hours):
        return
    floor = flops / peak_flops()
    if floor > hours * 3600.0:
        raise ConfigError(
            field,
            f"{what} takes at least {human_time(floor)} on this machine (at its peak "
            f"rate), past the budget of {hours:g} h",
            f"lower {field.rsplit('.', 1)[-1]}, or pass --budget HOURS (--budget inf: no limit)",
        )


def human_time(seconds: float) -> str:
    for unit, size in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:.3g} {unit}"
    return f"{seconds:.3g} s"
