"""The one error users see for bad input: a field name, what is wrong, and the fix.

The command line prints ``str(err)`` as a single line and exits with status
2. The kernel raises plain ``ValueError`` in the same '<field>: <problem>;
<fix>' form; ``config_errors`` turns those into ``ConfigError`` where the
application builds kernel objects from a config it has already validated.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator


class ConfigError(ValueError):
    """Bad input. ``field`` is a dotted path such as ``controller[0].gains.rho``."""

    def __init__(self, field: str, problem: str, fix: str = ""):
        self.field, self.problem, self.fix = field, problem, fix
        msg = f"{field}: {problem}"
        super().__init__(f"{msg}; {fix}" if fix else msg)


@contextlib.contextmanager
def config_errors() -> Iterator[None]:
    """Re-raise the kernel's ``ValueError('<field>: <problem>; <fix>')`` as a ``ConfigError``."""
    try:
        yield
    except ConfigError:
        raise
    except ValueError as e:
        field, _, rest = str(e).partition(": ")
        problem, _, fix = rest.partition("; ")
        raise ConfigError(field, problem or str(e), fix) from None


def one_line(err: Exception) -> str:
    """An exception's message on one line (a parser's or a loader's, inside a ``ConfigError``)."""
    return " ".join(str(err).split())
