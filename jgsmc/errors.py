"""Bad arguments to the kernel: a ``ValueError`` whose message names the argument.

The message reads ``<field>: <problem>; <fix>``, the same shape as the
application's ``ConfigError``, which turns one into the other
(``jgsmc.config.errors.config_errors``) when the field comes from a config.
"""


def invalid(field: str, problem: str, fix: str = "") -> ValueError:
    """A ``ValueError`` reading '<field>: <problem>; <fix>'."""
    msg = f"{field}: {problem}"
    return ValueError(f"{msg}; {fix}" if fix else msg)
