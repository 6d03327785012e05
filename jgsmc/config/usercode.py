"""A config's own laws and arms: ``law = "package.module:Class"`` in a
``[[controller]]``, ``model = "package.module:factory"`` in ``[plant]``.

The module is imported from the folder in the table's ``path`` (default: the
config's folder), then from ``sys.path``. A law is a class with ``init`` and
``output`` (``jgsmc.controllers.base.Controller``) whose gains NamedTuple is
its ``Gains`` attribute (or the annotation of ``output``'s ``gains``); a
factory returns ``(Plant, ArmParams)`` or ``(ChainModel, ChainParams)``. Each
bad case is one ``ConfigError`` naming the field.
"""

from __future__ import annotations

import dataclasses
import importlib
import math
import sys
import typing
from pathlib import Path

from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import type_name

_FACTORIES: dict = {}  # (spec, folder) -> the factory's (model, params)


def is_spec(value) -> bool:
    """Whether a config value names user code ("package.module:Name")."""
    return isinstance(value, str) and ":" in value


def folder_of(t: dict, where: str, config_path) -> str:
    """The absolute folder user code imports from: the table's ``path``, relative
    to the config's folder, or the config's folder itself."""
    base = Path(config_path).resolve().parent if config_path is not None else Path.cwd()
    given = t.get("path", ".")
    if not isinstance(given, str) or not given:
        raise ConfigError(f"{where}.path", f"is {type_name(given)}, expected a folder", 'write "."')
    return str((base / Path(given).expanduser()).resolve())


def load_object(spec: str, where: str, folder: str):
    """The object ``spec`` names, its module imported from ``folder`` first."""
    module_name, _, attr = spec.partition(":")
    if not module_name or not attr or ":" in attr:
        raise ConfigError(where, f"{spec!r} is not 'package.module:Name'", "write module:Name")
    sys.path.insert(0, folder)
    try:
        module = importlib.import_module(module_name)
    except Exception as e:  # the user's module: any error on import is theirs
        detail = " ".join(f"{type(e).__name__}: {e}".split())
        raise ConfigError(
            where,
            f"module '{module_name}' does not import ({detail})",
            f"put {module_name.replace('.', '/')}.py in {folder} or on sys.path",
        ) from None
    finally:
        sys.path.remove(folder)
    if not hasattr(module, attr):
        raise ConfigError(
            where, f"module '{module_name}' has no attribute '{attr}'", "check the name after ':'"
        )
    return getattr(module, attr)


def law_classes(spec: str, where: str, folder: str):
    """(the law's class, its gains NamedTuple) of ``law = spec``."""
    cls = load_object(spec, where, folder)
    missing = [m for m in ("init", "output") if not callable(getattr(cls, m, None))]
    if not isinstance(cls, type) or missing:
        lacks = f"it lacks {' and '.join(missing)}" if missing else f"it is {type_name(cls)}"
        raise ConfigError(
            where,
            f"{spec!r} is not a controller class: {lacks}",
            "define init(gains, nominal, t0, q0, dq0) and output(gains, state, t, q, dq, "
            "ref, nominal) (docs/api/protocols.md)",
        )
    gains = getattr(cls, "Gains", None)
    if gains is None:
        try:
            gains = typing.get_type_hints(cls.output).get("gains")
        except Exception:  # an annotation that does not resolve: no gains type found
            gains = None
    if not (isinstance(gains, type) and issubclass(gains, tuple) and hasattr(gains, "_fields")):
        raise ConfigError(
            where,
            f"{spec!r} names no gains NamedTuple",
            "set Gains = YourGains on the class (a typing.NamedTuple)",
        )
    return cls, gains


def law_table(t: dict, where: str, n: int, config_path) -> dict:
    """A ``[[controller]]`` with a user law, resolved: name, law, path, gains."""
    from jgsmc.config.fields import check_keys, table

    check_keys(t, ("name", "law", "path", "gains"), where, f"law '{t['law']}'")
    folder = folder_of(t, where, config_path)
    _, gains_cls = law_classes(t["law"], f"{where}.law", folder)
    gains = _gain_values(table(t, "gains", where, required=False), gains_cls, f"{where}.gains", n)
    return {"name": t.get("name", t["law"]), "law": t["law"], "path": folder, "gains": gains}


def _gain_values(t: dict, gains_cls, where: str, n: int) -> dict:
    """``t`` mapped onto the NamedTuple's fields: a number (a scalar gain) or a
    list of n numbers (a per-joint gain) each; the NamedTuple's defaults fill in."""
    fields, defaults = gains_cls._fields, gains_cls._field_defaults
    for key in t:
        if key not in fields:
            raise ConfigError(
                f"{where}.{key}",
                f"is not a field of {gains_cls.__name__}",
                f"use the fields {', '.join(fields)}",
            )
    out = {}
    for key in fields:
        if key not in t and key not in defaults:
            raise ConfigError(
                f"{where}.{key}",
                f"{gains_cls.__name__} needs it and it is missing",
                f"add {key} = ... (a number, or a list of {n})",
            )
        out[key] = _gain(t[key] if key in t else _plain(defaults[key]), f"{where}.{key}", n)
    return out


def _plain(value):
    import numpy as np

    return np.asarray(value, dtype=float).tolist()


def _gain(v, where: str, n: int):
    if isinstance(v, bool) or not isinstance(v, int | float | list):
        raise ConfigError(where, f"is {type_name(v)}, expected a number or a list of {n}")
    values = v if isinstance(v, list) else [v]
    if isinstance(v, list) and len(v) != n:
        raise ConfigError(where, f"has {len(v)} entries for {n} joints", f"give {n} numbers")
    for x in values:
        if isinstance(x, bool) or not isinstance(x, int | float) or not math.isfinite(x):
            raise ConfigError(where, f"has {x!r}, expected finite numbers")
    return [float(x) for x in v] if isinstance(v, list) else float(v)


def build_law(c: dict, plant):
    """The law object and its gains class of a resolved user ``[[controller]]``;
    a dataclass field ``plant`` gets the config's plant (its nominal model)."""
    cls, gains_cls = law_classes(c["law"], "controller.law", c["path"])
    names = {f.name for f in dataclasses.fields(cls)} if dataclasses.is_dataclass(cls) else ()
    try:
        law = cls(plant=plant) if "plant" in names else cls()
    except Exception as e:  # the user's constructor
        raise ConfigError("controller.law", f"{c['law']!r} cannot be built ({e})") from None
    return law, gains_cls


def factory_result(spec: str, where: str, folder: str):
    """``(model, params)`` of ``[plant] model = spec`` (called once per process):
    a ``Plant``-like model with ``ArmParams``, or a ``ChainModel`` with ``ChainParams``."""
    key = (spec, folder)
    if key not in _FACTORIES:
        import jax

        factory = load_object(spec, where, folder)
        try:
            with jax.enable_x64(True):  # float64 parameters whatever the precision
                result = factory()
        except Exception as e:  # the user's factory
            raise ConfigError(where, f"{spec!r} fails: {' '.join(str(e).split())}") from None
        _FACTORIES[key] = _check_result(result, spec, where)
    return _FACTORIES[key]


def _check_result(result, spec: str, where: str):
    from jgsmc.plants import ArmParams, ChainModel, ChainParams

    ok = isinstance(result, tuple) and len(result) == 2
    model, params = result if ok else (None, None)
    if ok and isinstance(model, ChainModel):
        ok = isinstance(params, ChainParams)
    elif ok:
        names = ("mass_matrix", "coriolis", "gravity", "bias", "potential_energy")
        ok = isinstance(params, ArmParams) and all(callable(getattr(model, f, None)) for f in names)
    if not ok:
        raise ConfigError(
            where,
            f"{spec!r} returns {type_name(result)}, not (Plant, ArmParams) or "
            "(ChainModel, ChainParams)",
            "return the model and its parameters",
        )
    return model, params


def check_plant_shapes(model, params, n: int, spec: str, where: str) -> None:
    """The model's functions answer (n, n), (n,) and () for the config's n joints."""
    import jax
    import jax.numpy as jnp

    q = jax.ShapeDtypeStruct((n,), jnp.float32)
    p = jax.tree.map(lambda a: jax.ShapeDtypeStruct(jnp.shape(a), jnp.float32), params)
    want = {"mass_matrix": (n, n), "coriolis": (n, n), "gravity": (n,), "bias": (n,)}
    want["potential_energy"] = ()
    for name, shape in want.items():
        args = (p, q, q) if name in ("coriolis", "bias") else (p, q)
        try:
            got = jax.eval_shape(getattr(model, name), *args).shape
        except Exception as e:  # the user's function on the config's joints
            detail = " ".join(f"{type(e).__name__}: {e}".split())[:200]
            got = f"an error ({detail})"
        if got != shape:
            raise ConfigError(
                where,
                f"{spec!r}'s {name} gives {got} for the config's {n} joints, not {shape}",
                f"make the arm's parameters and functions agree on {n} joints",
            )


def import_folder(cls) -> str | None:
    """The folder a user class's module was imported from (for a written-back config)."""
    module = sys.modules.get(cls.__module__)
    file = getattr(module, "__file__", None)
    if file is None:
        return None
    return str(Path(file).resolve().parents[cls.__module__.count(".")])
