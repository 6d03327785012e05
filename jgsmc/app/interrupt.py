"""Clean interruption: Ctrl-C and SIGTERM stop a command at once, with exit 130.

Why not Python's default ``KeyboardInterrupt``: it is raised at whatever
bytecode runs when the signal lands, which includes JAX's own callbacks (one
landed in ``_xla_gc_callback`` and was swallowed as "Exception ignored"), and
the interpreter then tears down with XLA's threads still running, which
crashed it (exit 139) in most tries. And a signal is only handled between
bytecodes of the main thread, so a long XLA call (a compile, a 2e6-step
rollout) delayed it until the call returned.

So ``handling()`` installs a flag-setting handler first thing (before the
command's module is imported), and ``run(fn)`` runs the command in a worker
thread while the main thread only waits: the signal handler sets a flag, the
main thread sees it within 50 ms, takes ``WRITE_LOCK`` (no file is ever
half-written: every write of a run holds it), runs the cleanups the command
registered (remove a staging folder, release the run's lock), prints the
command's message (what was kept, how to resume), flushes, and leaves with
``os._exit(130)``: no teardown, nothing for a live XLA thread to crash. A
second signal while that is under way exits at once.

Commands also check ``check()`` between their units of work (chunks,
controllers, steps), which raises ``Interrupted`` in the worker; the test hook
``request()`` uses that path, so in-process tests get 130 back without the
process exiting.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator

WRITE_LOCK = threading.RLock()
_SIGNALS = (signal.SIGINT, signal.SIGTERM)
_POLL = 0.05  # s: how often the waiting main thread looks at the flag


class Interrupted(BaseException):
    """Raised by ``check()`` once a stop was requested (not an ``Exception``, like
    ``KeyboardInterrupt``, so ``except Exception`` in library code lets it through)."""


class _State:
    def __init__(self) -> None:
        self.flag = threading.Event()
        self.signum: int | None = None
        self.cleanups: list[Callable[[], None]] = []
        self.message: Callable[[], str] | str = "interrupted; nothing was written"
        self.prefix = "jgsmc"
        self.reported = False
        self.installed = False


_state = _State()


def requested() -> bool:
    """Whether Ctrl-C, SIGTERM or ``request()`` asked the command to stop."""
    return _state.flag.is_set()


def check() -> None:
    """Raise ``Interrupted`` if a stop was requested (call between units of work)."""
    if _state.flag.is_set():
        raise Interrupted


def wait_requested(timeout: float) -> bool:
    """Wait until a stop was requested (a signal's handler ran), at most ``timeout`` s."""
    return _state.flag.wait(timeout)


def request() -> None:
    """Ask the command to stop at its next ``check()``, as a signal would (test hook)."""
    _state.flag.set()


def set_message(message: Callable[[], str] | str) -> None:
    """What to print when interrupted: text, or a function called at that moment
    (so it can count what was kept). Printed as '<prefix>: <message>'."""
    _state.message = message


def add_cleanup(fn: Callable[[], None]) -> Callable[[], None]:
    """Run ``fn`` on interruption (last added first), before the message."""
    _state.cleanups.append(fn)
    return fn


def remove_cleanup(fn: Callable[[], None]) -> None:
    if fn in _state.cleanups:
        _state.cleanups.remove(fn)


def message() -> str:
    m = _state.message
    try:
        return m() if callable(m) else m
    except Exception as e:  # never let the message hide the interruption
        return f"interrupted ({type(e).__name__} while describing what was kept)"


@contextlib.contextmanager
def handling(prefix: str = "jgsmc") -> Iterator[None]:
    """Install the SIGINT/SIGTERM handlers for a command's whole life (parsing and
    imports included), restoring the old ones after. Only in the main thread:
    elsewhere signals are left alone and ``run`` just calls the command."""
    global _state
    _state = _State()
    _state.prefix = prefix
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    old = {s: signal.getsignal(s) for s in _SIGNALS}
    for s in _SIGNALS:
        signal.signal(s, _handler)
    _state.installed = True
    try:
        yield
    finally:
        _state.installed = False
        for s, h in old.items():
            signal.signal(s, h)


def set_prefix(prefix: str) -> None:
    """The message's prefix, e.g. 'jgsmc montecarlo'."""
    _state.prefix = prefix


def run(fn: Callable[[], int]) -> int:
    """Run ``fn()`` (a command) so that SIGINT/SIGTERM end it cleanly; its return
    value, or 130 if interrupted. Exceptions from ``fn`` are re-raised here.

    Inside ``handling()`` in the main thread: ``fn`` runs in a worker and a real
    signal ends the process from here with ``os._exit(130)``. Otherwise ``fn``
    just runs; ``Interrupted`` (from ``check()``) still gives 130."""
    if not _state.installed:
        return _call(fn)
    if _state.signum is not None:  # arrived while parsing or importing
        _stop_now()
    box: dict = {}
    worker = threading.Thread(target=_target, args=(fn, box), name="jgsmc-command", daemon=True)
    worker.start()
    while worker.is_alive():
        worker.join(_POLL)
        if _state.signum is not None:
            _stop_now()  # never returns
    if "error" in box:
        raise box["error"]
    return box["value"]


def _target(fn, box: dict) -> None:
    try:
        box["value"] = _call(fn)
    except BaseException as e:  # handed to the main thread
        box["error"] = e


def _call(fn) -> int:
    try:
        return fn()
    except Interrupted:
        _cleanup_and_report()
        return 130


def _handler(signum, frame) -> None:
    if _state.signum is not None:  # a second signal: stop waiting for anything
        _exit(130)
    _state.signum = signum
    _state.flag.set()


def _stop_now() -> None:
    """The main thread's exit after a signal: no half-written file, cleanups, message."""
    WRITE_LOCK.acquire(timeout=30)  # kept: the worker can start no other write
    _cleanup_and_report()
    _exit(130)


def _cleanup_and_report() -> None:
    with WRITE_LOCK:
        if _state.reported:
            return
        _state.reported = True
        for fn in reversed(_state.cleanups):
            try:
                fn()
            except Exception as e:
                print(f"{_state.prefix}: warning: cleanup failed: {e}", file=sys.stderr)
        _state.cleanups.clear()
        why = {signal.SIGINT: "Ctrl-C: ", signal.SIGTERM: "SIGTERM: "}.get(_state.signum, "")
        print(f"{_state.prefix}: {why}{message()}", file=sys.stderr)


def _exit(code: int) -> None:
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except Exception:
            pass
    os._exit(code)


__all__ = [
    "WRITE_LOCK",
    "Interrupted",
    "add_cleanup",
    "check",
    "remove_cleanup",
    "request",
    "requested",
    "wait_requested",
    "handling",
    "run",
    "set_message",
    "set_prefix",
]
