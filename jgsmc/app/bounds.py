"""Bounds on what a config and a run may ask for, checked before anything is built.

Each check raises ``ConfigError`` naming the field, the value (or the
estimate) and the bound, so every command refuses in one line, ``--check``
included, before JAX allocates or compiles anything. docs/cli.md ("Size
bounds") lists them for users with how each is derived:

- the config file: a regular file (a FIFO or a device would block or never
  end), at most ``MAX_CONFIG_BYTES``, nested at most ``MAX_DEPTH`` deep
  (tables and arrays; Python's parser recurses once per level);
- seeds: in [0, 2**63), what ``jax.random.key`` takes (a C int64);
- joints: at most ``MAX_JOINTS``. The dynamics are unrolled into scalar
  arithmetic (jgsmc.plants.planar, jgsmc.linalg), so the compiled step grows
  as n**3 (the mass matrix's LDL solve) and its compile time with it;
- a control delay: at most the horizon, and at most ``MAX_DELAY`` samples
  (each sample of delay is one buffer of the step loop's carry,
  ``jgsmc.scan.Sampled.queue``, so the compiled loop grows with it);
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
import stat
from pathlib import Path

from jgsmc.app.errors import ConfigError

SEED_END = 2**63
MAX_CONFIG_BYTES = 4 * 2**20
MAX_DEPTH = 32
MAX_JOINTS = 32
MAX_DELAY = 100
MAX_STEM = 64
DEFAULT_BUDGET_HOURS = 24.0

_budget = {"hours": DEFAULT_BUDGET_HOURS}


# ---------------------------------------------------------------------------
# The config file


def read_config_text(path: Path) -> str:
    """The text of a config file, refused in one line unless it is a regular file
    of at most ``MAX_CONFIG_BYTES``: stat first, and opened without blocking, so
    a FIFO, /dev/zero or a socket is never read."""
    where = str(path)
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise ConfigError(where, "no such file", "check the path") from None
    except OSError as e:
        raise ConfigError(where, f"cannot be read ({e.strerror})") from None
    _check_regular(st, where)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except OSError as e:
        raise ConfigError(where, f"cannot be read ({e.strerror})") from None
    with os.fdopen(fd, "rb") as f:
        _check_regular(os.fstat(f.fileno()), where)  # replaced since the stat
        data = f.read(MAX_CONFIG_BYTES + 1)
    _check_size(len(data), where)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(where, f"is not valid TOML: not UTF-8 text ({e.reason})") from None


def _check_regular(st: os.stat_result, where: str) -> None:
    if stat.S_ISDIR(st.st_mode):
        raise ConfigError(where, "is a folder, not a config file", "give the path of a .toml file")
    if not stat.S_ISREG(st.st_mode):
        raise ConfigError(
            where,
            "is not a regular file (a device, FIFO or socket)",
            "give the path of a .toml file",
        )
    _check_size(st.st_size, where)


def _check_size(size: int, where: str) -> None:
    if size > MAX_CONFIG_BYTES:
        raise ConfigError(
            where,
            f"is larger than {MAX_CONFIG_BYTES // 2**20} MiB: not a config",
            "give the path of a .toml config",
        )


def check_depth(doc, where: str) -> None:
    """Refuse a parsed document nested deeper than ``MAX_DEPTH`` (without recursing)."""
    stack = [(doc, 1)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise ConfigError(
                where,
                f"is nested more than {MAX_DEPTH} tables or arrays deep",
                "flatten it; no config field is nested that deep",
            )
        items = node.values() if isinstance(node, dict) else node
        stack += [(v, depth + 1) for v in items if isinstance(v, (dict, list))]


def too_deep(where: str) -> ConfigError:
    """What to raise when the TOML parser itself ran out of recursion."""
    return ConfigError(
        where,
        f"is not valid TOML here: nested more than {MAX_DEPTH} tables or arrays deep",
        "flatten it; no config field is nested that deep",
    )


# ---------------------------------------------------------------------------
# Values


def check_seed(v: int, field: str) -> int:
    """A seed (already an integer >= 0) below 2**63."""
    if v >= SEED_END:
        raise ConfigError(field, f"is {v}, must be < 2**63", "choose a seed in [0, 2**63)")
    return v


def check_joints(n: int, field: str) -> None:
    if n > MAX_JOINTS:
        raise ConfigError(
            field,
            f"has {n} joints; at most {MAX_JOINTS} compile in reasonable time "
            "(the unrolled dynamics grow as joints**3)",
            f"model at most {MAX_JOINTS} joints",
        )


def check_delay(delay: int, period: int, dt: float, horizon: float, where: str) -> None:
    """``control_delay`` (samples of ``period`` steps): within the horizon and ``MAX_DELAY``."""
    if delay * period * dt > horizon:
        raise ConfigError(
            where,
            f"{delay} samples of {period * dt:g} s is {delay * period * dt:g} s, "
            f"longer than the horizon {horizon:g} s",
            f"use at most {int(horizon / (period * dt))} samples",
        )
    if delay > MAX_DELAY:
        raise ConfigError(
            where,
            f"is {delay} samples, more than the {MAX_DELAY} the step loop carries",
            f"use at most {MAX_DELAY} samples (or a longer control_period)",
        )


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
