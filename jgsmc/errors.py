"""The one error users see for bad input: a field name, what is wrong, and the fix.

The CLI prints ``str(err)`` as a single line and exits with status 2; the
library raises it from validation so API callers get the same message.
"""


class ConfigError(ValueError):
    """Bad input. ``field`` is a dotted path such as ``controller[0].gains.rho``."""

    def __init__(self, field: str, problem: str, fix: str = ""):
        self.field, self.problem, self.fix = field, problem, fix
        msg = f"{field}: {problem}"
        super().__init__(f"{msg}; {fix}" if fix else msg)
