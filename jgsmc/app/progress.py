"""A long run's progress: a tqdm bar on a terminal, plain lines in a log, and its time budget.

When stderr is not a terminal (``nohup``, a batch scheduler, a pipe) a bar
would be invisible or garbage, so a plain line with the time so far and the
estimate left is printed every ``EVERY`` seconds (a run that ends sooner
prints none). Either way the run's whole time is estimated from the
units timed after the first (the first holds the compile), and a run past the
budget is refused (``jgsmc.app.bounds.check_eta``), naming ``field``.
"""

from __future__ import annotations

import sys
import time

from jgsmc.app import bounds

EVERY = 30.0  # s between progress lines when stderr is not a terminal


class Progress:
    """``total`` units of work (``unit``: 'step', 'chunk'), ``initial`` of them
    already done (a resumed run); ``field``: the config field that sets their
    number, named if the run is refused for its time; quiet: no bar or lines."""

    def __init__(
        self,
        total: int,
        desc: str,
        unit: str,
        field: str,
        initial: int = 0,
        quiet: bool = False,
    ):
        from tqdm import tqdm

        self.total, self.done, self.desc, self.unit, self.field = total, initial, desc, unit, field
        self.quiet, self.start, self.last, self.timed = quiet, time.perf_counter(), 0.0, None
        self.lines = not quiet and not sys.stderr.isatty()
        self.bar = tqdm(
            total=total,
            initial=initial,
            unit=unit,
            unit_scale=unit == "step",
            desc=desc,
            file=sys.stderr,
            disable=quiet or self.lines,
        )

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.bar.close()

    def say(self, line: str) -> None:
        if self.bar.disable:
            print(line, file=sys.stderr, flush=True)
        else:
            self.bar.write(line, file=sys.stderr)

    def set_postfix(self, **values) -> None:
        self.bar.set_postfix(**values)

    def update(self, units: int = 1) -> None:
        """``units`` more done; may raise ``ConfigError`` (past the time budget)."""
        self.bar.update(units)
        self.done += units
        now = time.perf_counter() - self.start
        if self.timed is None:  # the first unit holds the compile: time from here
            self.timed = (self.done, now)
        elif self.done > self.timed[0]:
            done, then = self.done - self.timed[0], now - self.timed[1]
            bounds.check_eta(done, self.total - self.timed[0], then, self.field, f"{self.unit}s")
        if self.lines and self.done < self.total and now - self.last >= EVERY:
            self.last = now
            self.say(self._line(now))

    def _line(self, now: float) -> str:
        text = f"  {self.desc}: {self.done / self.total:.0%} of {self.total:,} {self.unit}s"
        if self.timed is not None and self.done > self.timed[0]:
            rate = (now - self.timed[1]) / (self.done - self.timed[0])
            left = bounds.human_time(rate * (self.total - self.done))
            return f"{text}, {now:.0f} s so far, about {left} left"
        return f"{text}, {now:.0f} s so far"
