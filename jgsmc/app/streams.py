"""The process's standard streams while a command runs: a write error on stdout
and a library's warnings, each as one line on stderr.

A command's results go to its run folder; what it prints on stdout (a table,
"results in DIR") is lost when stdout is ``/dev/full``, a full disk or a
closed pipe. That is reported as ``StdoutError`` (exit 1, one line), told
apart from an error on the run's own files. Warnings (matplotlib's missing
glyphs, one per character of a name its font lacks; NumPy's) are printed as
``jgsmc: warning: ...`` once each, without the source path and line.
"""

from __future__ import annotations

import contextlib
import os
import sys
import warnings
from collections.abc import Iterator


class StdoutError(Exception):
    """Standard output could not be written (a full disk, /dev/full, a closed pipe)."""


class _Stdout:
    """A stream whose write errors are raised as ``StdoutError``."""

    def __init__(self, stream):
        self.stream = stream

    def write(self, text: str) -> int:
        try:
            return self.stream.write(text)
        except OSError as e:
            raise StdoutError(e.strerror or str(e)) from None

    def flush(self) -> None:
        try:
            self.stream.flush()
        except OSError as e:
            raise StdoutError(e.strerror or str(e)) from None

    def __getattr__(self, name):
        return getattr(self.stream, name)


_said: set[str] = set()


def _warning_line(message, category, filename, lineno, file=None, line=None) -> None:
    text = " ".join(str(message).split())
    if "missing from" in text and "font" in text:  # matplotlib, one per character
        text = "some characters of the names are not in matplotlib's font; figures show boxes"
    if text not in _said:
        _said.add(text)
        print(f"jgsmc: warning: {text}", file=sys.stderr)


@contextlib.contextmanager
def guarded() -> Iterator[None]:
    """stdout's write errors as ``StdoutError``, warnings as one line each; both
    restored after (in-process callers, tests, keep their own)."""
    stream, show = sys.stdout, warnings.showwarning
    sys.stdout, warnings.showwarning = _Stdout(stream), _warning_line
    _said.clear()
    try:
        yield
        sys.stdout.flush()  # what is still buffered: its error is ours too
    finally:
        sys.stdout, warnings.showwarning = stream, show


def silence() -> None:
    """After a write error on the process's own stdout: point it at /dev/null, so
    that the interpreter's flush at exit does not fail again with a traceback."""
    if sys.stdout is not sys.__stdout__ or sys.stdout is None:
        return
    try:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
    except (OSError, ValueError):
        pass
