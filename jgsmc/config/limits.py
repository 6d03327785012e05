"""Bounds on what a config may ask for, checked while it is read, before anything is built.

Each check raises ``ConfigError`` naming the field, the value and the bound, so
every command refuses in one line, ``--check`` included, before JAX allocates
or compiles anything. docs/cli.md ("Size bounds") lists them for users with how
each is derived:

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
- step counts: the one-shot rollout indexes its steps with int32
  (``INT32_MAX``); ``simulate`` runs in segments with int64 step indices in
  float64, up to ``EXACT_MAX`` = 2**53 steps, where t = k dt stays exact.

The bounds on a run's time and memory, which depend on the machine and the
command's ``--budget``, are the application's (``jgsmc.app.bounds``,
``jgsmc.app.guards``).
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

from jgsmc.config.errors import ConfigError

SEED_END = 2**63
MAX_CONFIG_BYTES = 4 * 2**20
MAX_DEPTH = 32
MAX_JOINTS = 32
MAX_DELAY = 100
INT32_MAX = 2**31 - 1
EXACT_MAX = 2**53  # steps: past this k dt (float64) no longer names every step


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


def check_steps(
    steps: float, dt: float, horizon: float, where: str, limit: int = INT32_MAX
) -> None:
    """Refuse a step count (horizon / dt, or its rounding) past ``limit``: the
    one-shot rollout's int32 step index by default; also inf, from a subnormal dt."""
    if not steps <= limit + 0.5:
        index = {INT32_MAX: "int32 step index", EXACT_MAX: "float64 time grid"}
        raise ConfigError(
            where,
            f"{horizon:g} s at dt = {dt:g} s is {steps:.3g} steps, past the rollout's "
            f"{index.get(limit, 'step limit')} ({limit:.3g} steps)",
            f"raise dt or shorten the horizon to at most {limit * dt:.4g} s",
        )
