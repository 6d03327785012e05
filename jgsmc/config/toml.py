"""Configs written back as TOML: a resolved config, tuned ``[[controller]]`` tables.

The text is ``tomli_w``'s; ``tomllib`` reads it back to the same document, so a
resolved config (``Config.raw``) loads to the same ``Config``
(tests/test_app_config.py).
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
    return tomli_w.dumps(doc)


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
