"""Faults at exact points of a run, for tests: ``JGSMC_FAULT=POINT[:N]:ACTION``.

A test facility (docs/architecture.md, "Fault injection"): instead of aiming
a signal at a moment with sleeps, a test names the point where the fault
lands, so the state it leaves is the same on every machine, however fast or
loaded. Read once per command (``load()``, from ``jgsmc.app.cli.main``); when
``JGSMC_FAULT`` is unset, ``at()`` is one test of a module global.

POINT, counted in this process from 1 (N, default 1):

- ``before-import``: the command starts, before its modules and JAX import;
- ``write``: inside the N-th file write (``writes.atomic_write``), half the
  data in its temporary file;
- ``after-chunk``: the N-th Monte-Carlo chunk (or ``jgsmc worst`` controller) this
  process computed is durable;
- ``after-snapshot``: the N-th tuning snapshot (the resume file) is durable;
- ``before-replace``: the run is complete, before its staging folder is
  renamed into place.

ACTION: ``kill`` (SIGKILL: no cleanup at all), ``sigint`` / ``term`` (the
process signals itself, as Ctrl-C or SIGTERM would, and waits until the
handler has seen it, so nothing after this point is written), ``enospc`` /
``efbig`` / ``eio`` (the OSError a full disk, a file-size limit or a failing
disk gives), ``ready`` (prints ``jgsmc: fault: ready POINT`` on stderr and
goes on: a handshake for a test that sends the signal itself), ``pause``
(prints the same line, then waits there for Ctrl-C or SIGTERM: the run holds
its lock and staging folder while the test looks).

Only the app layer calls ``at()``; the kernel never sees a fault.
"""

from __future__ import annotations

import errno
import os
import signal
import sys

from jgsmc.config.errors import ConfigError

ENV = "JGSMC_FAULT"
POINTS = ("before-import", "write", "after-chunk", "after-snapshot", "before-replace")
SIGNALS = {"kill": signal.SIGKILL, "sigint": signal.SIGINT, "term": signal.SIGTERM}
ERRORS = {"enospc": errno.ENOSPC, "efbig": errno.EFBIG, "eio": errno.EIO}
ACTIONS = (*SIGNALS, *ERRORS, "ready", "pause")
_PAUSE = 600.0  # s: a paused run whose test never signals it goes on after this

_armed: tuple[str, int, str] | None = None  # (point, n, action) of this command
_seen: dict[str, int] = {}


def parse(text: str) -> tuple[str, int, str]:
    """``POINT[:N]:ACTION`` as (point, n, action); a ConfigError naming JGSMC_FAULT."""
    parts = text.split(":")
    n = "1" if len(parts) == 2 else (parts[1] if len(parts) == 3 else "")
    if len(parts) not in (2, 3) or parts[0] not in POINTS or parts[-1] not in ACTIONS:
        raise ConfigError(
            ENV,
            f"is {text!r}, expected POINT[:N]:ACTION",
            f"POINT one of {', '.join(POINTS)}; ACTION one of {', '.join(ACTIONS)}",
        )
    if not n.isdigit() or int(n) < 1:
        raise ConfigError(ENV, f"count {n!r} in {text!r} is not a whole number >= 1", "e.g. 2")
    return parts[0], int(n), parts[-1]


def load(environ=os.environ) -> None:
    """Arm the fault ``JGSMC_FAULT`` names (or none), with fresh counts."""
    global _armed
    text = environ.get(ENV, "")
    _armed = parse(text) if text else None
    _seen.clear()


def at(point: str, path: object = None) -> None:
    """The program reached ``point`` (``path``: the file being written, if any);
    fire the armed fault if it is this point's N-th time."""
    if _armed is None or _armed[0] != point:
        return
    _seen[point] = _seen.get(point, 0) + 1
    if _seen[point] == _armed[1]:
        _fire(point, _armed[2], path)


def _fire(point: str, action: str, path: object) -> None:
    from jgsmc.app import interrupt

    if action in ("ready", "pause"):
        print(f"jgsmc: fault: ready {point}", file=sys.stderr, flush=True)
        if action == "pause":
            interrupt.wait_requested(timeout=_PAUSE)
    elif action in ERRORS:
        code = ERRORS[action]
        raise OSError(code, os.strerror(code), None if path is None else str(path))
    else:
        os.kill(os.getpid(), SIGNALS[action])
        # The handler runs in the main thread: wait for it, so that this worker
        # writes nothing more (atomic_write refuses once a stop is requested).
        interrupt.wait_requested(timeout=30.0)
