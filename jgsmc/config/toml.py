"""Configs written back as TOML: a resolved config, tuned ``[[controller]]`` tables.

The text is ``tomli_w``'s, with one change of layout: an array of scalars (numbers,
bools, strings) is written on one line, ``mass = [4.8152, 0.7134]``, where
``tomli_w`` writes one item a line. ``tomllib`` reads it back to the same document,
so a resolved config (``Config.raw``) loads to the same ``Config``
(tests/test_app_config.py, tests/test_config_toml.py).
"""

from __future__ import annotations

from collections.abc import Iterable

import tomli_w

from jgsmc.config import usercode
from jgsmc.config.build import ControllerSpec
from jgsmc.config.load import Config
from jgsmc.config.schema import law_options


def to_toml(doc: dict) -> str:
    """A dict of TOML types (what ``tomllib`` returns; tuples as arrays) as TOML text.

    Raises:
      TypeError: for a value TOML has no type for (a NumPy scalar, None).
    """
    return _inline_scalar_arrays(tomli_w.dumps(doc))


def _inline_scalar_arrays(text: str) -> str:
    """Join each array ``tomli_w`` wrote one scalar a line into one line.

    ``tomli_w`` (no multi-line strings) writes every scalar on one line, escaping a
    newline in a string, and opens every non-empty array with a line ending in ``[``,
    each item on its own line ``indent + 4`` deep ending in ``,``, closed by ``]`` (or
    ``],`` inside an array) at the opening's indent. Only a run of such lines whose
    items all are scalars (no ``[`` or ``{`` first, no deeper line) is joined, so an
    array of arrays keeps one inner array a line and an array of tables is untouched.
    """
    lines = text.split("\n")
    out = []
    i = 0
    while i < len(lines):
        end = _scalar_array_end(lines, i)
        if end is None:
            out.append(lines[i])
            i += 1
            continue
        depth = len(lines[i]) - len(lines[i].lstrip(" ")) + _INDENT
        items = ", ".join(line[depth:-1] for line in lines[i + 1 : end])
        out.append(lines[i] + items + lines[end].lstrip(" "))
        i = end + 1
    return "\n".join(out)


_INDENT = 4  # tomli_w's default indent of an array's items


def _scalar_array_end(lines: list[str], start: int) -> int | None:
    """The index of the closing line of the scalar array opened at ``lines[start]``,
    or None when that line opens no array or the array holds a non-scalar."""
    opening = lines[start]
    if not opening.endswith("["):
        return None
    indent = opening[: len(opening) - len(opening.lstrip(" "))]
    item = indent + " " * _INDENT
    for end in range(start + 1, len(lines)):
        line = lines[end]
        if line in (indent + "]", indent + "],"):
            return end if end > start + 1 else None
        scalar = line.startswith(item) and line[len(item) : len(item) + 1] not in " [{"
        if not (scalar and line.endswith(",")):
            return None
    return None


def resolved_toml(cfg: Config) -> str:
    """``cfg.raw`` as TOML, to be saved beside a run (``config.resolved.toml``)."""
    header = f"# Resolved from {cfg.path or 'a dict'} by jgsmc; every default filled in.\n"
    return header + to_toml(cfg.raw)


def gains_to_dict(gains) -> dict:
    """A gains NamedTuple as plain numbers (``tuning.params.gains_to_dict``; imported
    here when called, so that loading a config does not load JAX)."""
    from tuning.params import gains_to_dict as plain

    return plain(gains)


def controller_to_dict(spec: ControllerSpec) -> dict:
    """The ``[[controller]]`` table of a spec (the inverse of ``load.controller_table``)."""
    out = {"name": spec.label, "law": spec.law}
    if usercode.is_spec(spec.law):
        out["path"] = usercode.import_folder(type(spec.controller))
    for key in law_options(spec.law):
        out[key] = getattr(spec.controller, key)
    out["gains"] = gains_to_dict(spec.gains)
    return out


def controllers_to_toml(specs: Iterable[ControllerSpec]) -> str:
    """``[[controller]]`` tables that ``load_config`` accepts as they are (tuned gains)."""
    return to_toml({"controller": [controller_to_dict(s) for s in specs]})
