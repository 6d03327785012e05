"""Checks for configuration values: each raises ``ConfigError`` naming the
dotted field, what is wrong and the fix, so every command reports bad input in
one line. Shared by the run config, the Monte-Carlo distributions and the
tuning sections.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from typing import NamedTuple

from jgsmc.config.errors import ConfigError


class Field(NamedTuple):
    """A value's schema: per joint or scalar, default (None: required), allowed range."""

    per_joint: bool
    default: float | None = None
    bound: str = ""  # a key of BOUNDS; "" allows any finite number
    finite: bool = True
    size: int = 0  # a fixed-length vector (a 3-D point, a packed inertia) when > 0


BOUNDS = {
    "": lambda x: True,
    "> 0": lambda x: x > 0,
    ">= 0": lambda x: x >= 0,
    "> -1": lambda x: x > -1,
    "in (-1, 1)": lambda x: -1 < x < 1,
}


def number(v, field: str, f: Field) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ConfigError(field, f"is {type_name(v)}, expected a number", "write e.g. 1.0")
    x = float(v)
    if math.isnan(x):
        expected = "a finite number" if f.finite else "a number (inf is allowed)"
        raise ConfigError(field, f"is nan, expected {expected}", "write a number")
    if f.finite and math.isinf(x):
        raise ConfigError(field, f"is {x}, expected a finite number", "write a finite value")
    if not BOUNDS[f.bound](x):
        raise ConfigError(field, f"is {x}, must be {f.bound}", f"choose a value {f.bound}")
    return x


def vector(v, field: str, n: int, f: Field) -> list[float]:
    """A per-joint list of n numbers; a single number applies to every joint.
    A fixed-size field (``f.size``) is a list of exactly that many numbers."""
    if f.size:
        items = as_list(v, field)
        if len(items) != f.size:
            raise ConfigError(
                field, f"has {len(items)} entries, expected {f.size}", f"give {f.size} numbers"
            )
        return [number(x, field, f) for x in items]
    if isinstance(v, (int, float)) and not isinstance(v, bool):
        return [number(v, field, f)] * n
    items = as_list(v, field)
    if len(items) != n:
        raise ConfigError(
            field,
            f"has {len(items)} entries, expected {n} (one per joint)",
            f"give {n} values or a single number for all joints",
        )
    out = []
    for j, x in enumerate(items):
        try:
            out.append(number(x, field, f))
        except ConfigError as e:
            raise ConfigError(field, f"entry {j} {e.problem}", e.fix) from None
    return out


def as_list(v, field: str) -> list:
    if not isinstance(v, list):
        raise ConfigError(field, f"is {type_name(v)}, expected an array", "write e.g. [1.0, 2.0]")
    return v


def integer(v, field: str, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(field, f"is {type_name(v)}, expected an integer", "write e.g. 10")
    if v < minimum:
        raise ConfigError(field, f"is {v}, must be >= {minimum}", f"choose an integer >= {minimum}")
    return v


def choice(v, field: str, choices: Iterable[str]) -> str:
    choices = tuple(choices)
    if not isinstance(v, str):
        raise ConfigError(field, f"is {type_name(v)}, expected a string", f"use one of {choices}")
    if v not in choices:
        raise ConfigError(
            field, f"unknown '{v}'{_did_you_mean(v, choices)}", f"use one of {', '.join(choices)}"
        )
    return v


def table(doc: dict, key: str, where: str = "", required: bool = True) -> dict:
    path = join(where, key)
    if key not in doc:
        if required:
            raise ConfigError(path, "section is missing", f"add a [{path}] table")
        return {}
    if not isinstance(doc[key], dict):
        raise ConfigError(
            path, f"is {type_name(doc[key])}, expected a table", f"write it as a [{path}] table"
        )
    return doc[key]


def check_keys(t: dict, allowed: Iterable[str], where: str, context: str = "") -> None:
    allowed = tuple(allowed)
    for key in t:
        if key not in allowed:
            scope = f" for {context}" if context else ""
            raise ConfigError(
                join(where, key),
                f"unknown key{scope}{_did_you_mean(key, allowed)}",
                f"allowed keys: {', '.join(allowed)}",
            )


def _did_you_mean(word: str, choices: tuple[str, ...]) -> str:
    close = difflib.get_close_matches(word, choices, n=1)
    if not close:
        close = [c for c in choices if c.lower() == word.lower()]
    return f" (did you mean '{close[0]}'?)" if close else ""


def join(where: str, key: str) -> str:
    return f"{where}.{key}" if where else key


def type_name(v) -> str:
    names = {
        bool: "a boolean",
        str: "a string",
        int: "an integer",
        float: "a float",
        list: "an array",
        dict: "a table",
        type(None): "missing",
    }
    return names.get(type(v), f"a {type(v).__name__}")
