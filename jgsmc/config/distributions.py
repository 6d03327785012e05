"""``[montecarlo.distributions]`` and ``[tuning.distributions]`` tables: read and checked.

    mass_offset = { dist = "uniform", low = -0.1, high = 0.1 }        # centre + U(low, high)
    dist_amp    = { dist = "normal", std = 0.1, relative = true }    # centre (1 + N(0, std))
    payload     = { dist = "truncnormal", std = 0.2, low = 0, high = 0.5 }
    payload_mass = { dist = "uniform", low = 0, high = 2 }           # a 3-D chain's fields
    noise_q     = { dist = "fixed", value = 1e-3 }                   # replaces the centre

A number applies to every joint, a list gives one value per joint. A
distribution whose support leaves a field's physical range (a mass, length or
inertia that can reach zero, a negative payload, friction or noise level) is
refused with ``ConfigError`` before anything runs. The result is the kernel's
``jgsmc.distributions.Sampler``.
"""

from __future__ import annotations

import math

import numpy as np

from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import BOUNDS, Field, check_keys, vector
from jgsmc.config.fields import number as check_number
from jgsmc.config.schema import CHAIN_UNCERTAINTY_FIELDS, UNCERTAINTY_FIELDS
from jgsmc.distributions import KINDS, FieldDist, Sampler, centre, fields_of, support
from jgsmc.scenario import ChainUncertainty, Scenario

# What leaving a field's range would mean, for the error message.
_MEANING = {
    "mass_offset": "a non-positive mass",
    "length_offset": "a non-positive length",
    "com_offset": "a centre of mass behind the joint",
    "inertia_offset": "a non-positive inertia",
    "payload": "a negative payload",
    "mod_amp": "a mass modulated to zero or below",
    "viscous": "friction that adds energy",
    "coulomb": "friction that adds energy",
    "coulomb_vel": "a Coulomb velocity scale <= 0",
    "noise_q": "a negative noise level",
    "noise_dq": "a negative noise level",
    # 3-D chains (ChainUncertainty)
    "armature_offset": "a negative rotor inertia",
    "payload_mass": "a negative payload",
    "coulomb_asym": "a Coulomb level that changes sign with the direction",
    "stribeck": "friction that adds energy",
    "stribeck_vel": "a Stribeck velocity scale <= 0",
}


def parse_distributions(table: dict, base: Scenario, where: str = "montecarlo.distributions"):
    """Validate a ``[montecarlo.distributions]`` table against ``base`` -> ``Sampler``."""
    if not isinstance(table, dict):
        raise ConfigError(where, "is not a table", f"write it as a [{where}] table")
    check_keys(table, fields_of(base), where)
    dists = tuple(_parse_field(name, spec, base, f"{where}.{name}") for name, spec in table.items())
    return Sampler(base, dists)


def _parse_field(name: str, spec, base: Scenario, where: str) -> FieldDist:
    if not isinstance(spec, dict) or "dist" not in spec:
        example = f'{name} = {{ dist = "uniform", low = -0.1, high = 0.1 }}'
        raise ConfigError(where, "expected a table with a 'dist' key", f"write e.g. {example}")
    kind = spec["dist"]
    if not isinstance(kind, str) or kind not in KINDS:  # a list or table is not a name
        raise ConfigError(f"{where}.dist", f"unknown {kind!r}", f"use one of {', '.join(KINDS)}")
    check_keys(spec, ("dist",) + KINDS[kind], where, f"dist '{kind}'")
    c = centre(base, name)
    number = _reader(c.shape, where)
    inf = math.inf
    d = FieldDist(
        field=name,
        kind=kind,
        low=number(spec, "low", -inf),
        high=number(spec, "high", inf),
        mean=number(spec, "mean", 0.0),
        std=number(spec, "std", 0.0, ">= 0"),
        value=number(spec, "value", 0.0),
        relative=_flag(spec, "relative", where),
    )
    if kind in ("uniform", "fixed", "truncnormal"):
        _require(spec, ("value",) if kind == "fixed" else ("low", "high"), where)
    if kind in ("normal", "truncnormal"):
        _require(spec, ("std",), where)
    if kind == "uniform" and not np.all(np.isfinite(d.low) & np.isfinite(d.high)):
        raise ConfigError(
            f"{where}.low",
            "a uniform needs finite low and high",
            "give finite bounds or use dist = 'normal'",
        )
    bad = np.flatnonzero(np.atleast_1d(d.low > d.high))
    if bad.size:
        j = bad[0]
        raise ConfigError(
            f"{where}.low",
            f"{np.ravel(d.low)[j]} is above high = {np.ravel(d.high)[j]}",
            "make low <= high",
        )
    chain = isinstance(base.uncertainty, ChainUncertainty)
    _check_support(d, c, where, CHAIN_UNCERTAINTY_FIELDS if chain else UNCERTAINTY_FIELDS)
    return d


def _reader(shape: tuple, where: str):
    """Read a key as an array of the field's shape (a number, or a per-joint list)."""

    def number(spec: dict, key: str, default: float, bound: str = "") -> np.ndarray:
        if key not in spec:
            return np.full(shape, default)
        f = Field(bool(shape), bound=bound, finite=key in ("mean", "std", "value"))
        if shape:
            return np.asarray(vector(spec[key], f"{where}.{key}", shape[0], f))
        return np.asarray(check_number(spec[key], f"{where}.{key}", f))

    return number


def _flag(spec: dict, key: str, where: str) -> bool:
    v = spec.get(key, False)
    if not isinstance(v, bool):
        raise ConfigError(f"{where}.{key}", f"is {v!r}, expected true or false", "write true")
    return v


def _require(spec: dict, keys: tuple[str, ...], where: str) -> None:
    for key in keys:
        if key not in spec:
            raise ConfigError(
                f"{where}.{key}", f"is required for dist '{spec['dist']}'", f"add {key} = ..."
            )


def _check_support(d: FieldDist, c: np.ndarray, where: str, schema=UNCERTAINTY_FIELDS) -> None:
    if d.field not in schema or not schema[d.field].bound:
        return
    bound = schema[d.field].bound
    lo, hi = support(d, c)
    for x in (*np.ravel(lo), *np.ravel(hi)):
        if not BOUNDS[bound](x):
            raise ConfigError(
                where,
                f"{d.kind} can reach {x:g}, must stay {bound} ({_MEANING[d.field]})",
                _fix(d, bound),
            )


def _fix(d: FieldDist, bound: str) -> str:
    if d.kind == "normal":
        return f"use dist = 'truncnormal' with low/high keeping the value {bound}"
    return f"narrow low/high so the value stays {bound}"


__all__ = ["parse_distributions"]
