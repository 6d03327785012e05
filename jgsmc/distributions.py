"""Uncertainty distributions for Monte-Carlo studies: parse, validate, sample.

A ``[montecarlo.distributions]`` table names fields of ``jgsmc.scenario.Uncertainty``
(plus the initial-state offsets ``q0`` and ``dq0``) and how each is spread around
its centre, the value the configured scenario already has (the paper's Section
4.1 model by default):

    mass_offset = { dist = "uniform", low = -0.1, high = 0.1 }        # centre + U(low, high)
    dist_amp    = { dist = "normal", std = 0.1, relative = true }    # centre (1 + N(0, std))
    payload     = { dist = "truncnormal", std = 0.2, low = 0, high = 0.5 }
    noise_q     = { dist = "fixed", value = 1e-3 }                   # replaces the centre

``low``, ``high``, ``mean`` and ``std`` describe the deviation from the centre
(absolute, or relative with ``relative = true``); a number applies to every
joint, a list gives one value per joint. A distribution whose support leaves a
field's physical range (a mass, length or inertia that can reach zero, a
negative payload, friction or noise level) is refused with ``ConfigError``
before anything runs. Sampling is a pure function of a key: the same key gives
the same samples, and each field draws from its own sub-key so adding a field
leaves the others' draws unchanged.
"""

from __future__ import annotations

import math
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jgsmc.config import UNCERTAINTY_FIELDS
from jgsmc.errors import ConfigError
from jgsmc.fields import BOUNDS, Field, check_keys, vector
from jgsmc.fields import number as check_number
from jgsmc.scenario import Scenario, Uncertainty

FIELDS = Uncertainty._fields + ("q0", "dq0")
KINDS = {
    "uniform": ("low", "high", "relative"),
    "normal": ("mean", "std", "relative"),
    "truncnormal": ("mean", "std", "low", "high", "relative"),
    "fixed": ("value",),
}
# What leaving a field's range would mean, for the error message.
_MEANING = {
    "mass_offset": "a non-positive mass", "length_offset": "a non-positive length",
    "com_offset": "a centre of mass behind the joint", "inertia_offset": "a non-positive inertia",
    "payload": "a negative payload", "mod_amp": "a mass modulated to zero or below",
    "viscous": "friction that adds energy", "coulomb": "friction that adds energy",
    "coulomb_vel": "a Coulomb velocity scale <= 0", "noise_q": "a negative noise level",
    "noise_dq": "a negative noise level",
}  # fmt: skip


class FieldDist(NamedTuple):
    """One field's distribution. low/high/mean/std/value: arrays of the field's shape."""

    field: str
    kind: str
    low: np.ndarray
    high: np.ndarray
    mean: np.ndarray
    std: np.ndarray
    value: np.ndarray
    relative: bool


class Sampler(NamedTuple):
    """The centre scenario and the distributions around it; ``sample(key, n)``."""

    base: Scenario
    dists: tuple[FieldDist, ...]

    def sample(self, key, n: int) -> Scenario:
        return sample(self, key, n)


# ---------------------------------------------------------------------------
# Parsing and validation


def parse_distributions(table: dict, base: Scenario, where: str = "montecarlo.distributions"):
    """Validate a ``[montecarlo.distributions]`` table against ``base`` -> ``Sampler``."""
    if not isinstance(table, dict):
        raise ConfigError(where, "is not a table", f"write it as a [{where}] table")
    check_keys(table, FIELDS, where)
    dists = tuple(_parse_field(name, spec, base, f"{where}.{name}") for name, spec in table.items())
    return Sampler(base, dists)


def centre(base: Scenario, name: str) -> np.ndarray:
    """The value a field has in the configured scenario (the distribution's centre)."""
    owner = base if name in ("q0", "dq0") else base.uncertainty
    return np.asarray(getattr(owner, name), dtype=np.float64)


def _parse_field(name: str, spec, base: Scenario, where: str) -> FieldDist:
    if not isinstance(spec, dict) or "dist" not in spec:
        example = f'{name} = {{ dist = "uniform", low = -0.1, high = 0.1 }}'
        raise ConfigError(where, "expected a table with a 'dist' key", f"write e.g. {example}")
    kind = spec["dist"]
    if kind not in KINDS:
        raise ConfigError(f"{where}.dist", f"unknown {kind!r}", f"use one of {', '.join(KINDS)}")
    check_keys(spec, ("dist",) + KINDS[kind], where, f"dist '{kind}'")
    c = centre(base, name)
    number = _reader(c.shape, where)
    inf = math.inf
    d = FieldDist(
        field=name, kind=kind,
        low=number(spec, "low", -inf), high=number(spec, "high", inf),
        mean=number(spec, "mean", 0.0), std=number(spec, "std", 0.0, ">= 0"),
        value=number(spec, "value", 0.0), relative=_flag(spec, "relative", where),
    )  # fmt: skip
    if kind in ("uniform", "fixed", "truncnormal"):
        _require(spec, ("value",) if kind == "fixed" else ("low", "high"), where)
    if kind in ("normal", "truncnormal"):
        _require(spec, ("std",), where)
    if kind == "uniform" and not np.all(np.isfinite(d.low) & np.isfinite(d.high)):
        raise ConfigError(f"{where}.low", "a uniform needs finite low and high",
                          "give finite bounds or use dist = 'normal'")  # fmt: skip
    bad = np.flatnonzero(np.atleast_1d(d.low > d.high))
    if bad.size:
        j = bad[0]
        raise ConfigError(f"{where}.low", f"{np.ravel(d.low)[j]} is above high = "
                          f"{np.ravel(d.high)[j]}", "make low <= high")  # fmt: skip
    _check_support(d, c, where)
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
            raise ConfigError(f"{where}.{key}", f"is required for dist '{spec['dist']}'",
                              f"add {key} = ...")  # fmt: skip


def support(d: FieldDist, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Smallest and largest value the field can take (per entry; may be infinite)."""
    if d.kind == "fixed":
        return d.value, d.value
    if d.kind == "uniform":
        lo, hi = d.low, d.high
    elif d.kind == "normal":
        spread = np.where(d.std > 0, np.inf, 0.0)
        lo, hi = d.mean - spread, d.mean + spread
    else:
        lo = np.where(d.std > 0, d.low, np.clip(d.mean, d.low, d.high))
        hi = np.where(d.std > 0, d.high, np.clip(d.mean, d.low, d.high))
    if not d.relative:
        return c + lo, c + hi
    # c (1 + x): zero centre stays zero (and avoids 0 * inf).
    a = np.where(c == 0, 0.0, c * (1 + np.where(c == 0, 0.0, lo)))
    b = np.where(c == 0, 0.0, c * (1 + np.where(c == 0, 0.0, hi)))
    return np.minimum(a, b), np.maximum(a, b)


def _check_support(d: FieldDist, c: np.ndarray, where: str) -> None:
    if d.field not in UNCERTAINTY_FIELDS or not UNCERTAINTY_FIELDS[d.field].bound:
        return
    bound = UNCERTAINTY_FIELDS[d.field].bound
    lo, hi = support(d, c)
    for x in (*np.ravel(lo), *np.ravel(hi)):
        if not BOUNDS[bound](x):
            raise ConfigError(where, f"{d.kind} can reach {x:g}, must stay {bound} "
                              f"({_MEANING[d.field]})", _fix(d, bound))  # fmt: skip


def _fix(d: FieldDist, bound: str) -> str:
    if d.kind == "normal":
        return f"use dist = 'truncnormal' with low/high keeping the value {bound}"
    return f"narrow low/high so the value stays {bound}"


# ---------------------------------------------------------------------------
# Sampling


def sample(sampler: Sampler, key, n: int) -> Scenario:
    """``n`` scenarios, every leaf with a leading axis of size n (pure; jits with n static).

    key: a typed PRNG key or raw uint32 key data. Each sample also gets its own
    measurement-noise key (``Scenario.key``), split from ``key``.
    """
    key = key if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else jax.random.wrap_key_data(key)
    kinds = tuple((d.field, d.kind, d.relative) for d in sampler.dists)
    numbers = tuple((d.low, d.high, d.mean, d.std, d.value) for d in sampler.dists)
    return _sample(sampler.base, kinds, numbers, key, n)


@partial(jax.jit, static_argnames=("kinds", "n"))
def _sample(base: Scenario, kinds, numbers, key, n: int) -> Scenario:
    # One compiled program instead of a few dozen eagerly dispatched ones.
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (n,) + jnp.shape(a)), base)
    dtype = jnp.result_type(base.q0)
    values = {}
    for (field, kind, relative), (low, high, mean, std, value) in zip(kinds, numbers, strict=True):
        sub = jax.random.fold_in(key, FIELDS.index(field))
        owner = base if field in ("q0", "dq0") else base.uncertainty
        c = jnp.asarray(getattr(owner, field), dtype)
        x = _draw(kind, sub, (n,) + c.shape, dtype, low, high, mean, std, value)
        values[field] = x if kind == "fixed" else (c * (1 + x) if relative else c + x)
    noise = jax.random.split(jax.random.fold_in(key, len(FIELDS)), n)
    drawn = {k: v for k, v in values.items() if k in Uncertainty._fields}
    return batched._replace(
        uncertainty=batched.uncertainty._replace(**drawn),
        q0=values.get("q0", batched.q0),
        dq0=values.get("dq0", batched.dq0),
        key=jax.random.key_data(noise),
    )


def _draw(kind: str, key, shape, dtype, low, high, mean, std, value) -> Array:
    """Draws of the deviation from the centre (of the value itself for 'fixed')."""
    if kind == "fixed":
        return jnp.broadcast_to(jnp.asarray(value, dtype), shape)
    if kind == "uniform":
        return jax.random.uniform(key, shape, dtype, low, high)
    if kind == "normal":
        return mean + std * jax.random.normal(key, shape, dtype)
    scale = jnp.where(std > 0, std, 1.0)
    z = jax.random.truncated_normal(key, (low - mean) / scale, (high - mean) / scale, shape, dtype)
    return jnp.where(std > 0, mean + std * z, jnp.clip(mean, low, high)).astype(dtype)


def describe(d: FieldDist) -> str:
    """One line for reports, e.g. 'mass_offset: centre + uniform(-0.1, 0.1)'."""
    f = _fmt
    if d.kind == "fixed":
        return f"{d.field} = {f(d.value)}"
    if d.kind == "uniform":
        law = f"uniform({f(d.low)}, {f(d.high)})"
    elif d.kind == "normal":
        law = f"normal(mean {f(d.mean)}, std {f(d.std)})"
    else:
        law = f"truncnormal(mean {f(d.mean)}, std {f(d.std)}, on [{f(d.low)}, {f(d.high)}])"
    return f"{d.field}: centre x (1 + {law})" if d.relative else f"{d.field}: centre + {law}"


def _fmt(x: np.ndarray) -> str:
    # One number when every joint has the same value.
    flat = np.ravel(x)
    if flat.size and np.all(flat == flat[0]):
        return f"{flat[0]:g}"
    return "[" + ", ".join(f"{v:g}" for v in flat) + "]"


__all__ = ["FIELDS", "KINDS", "FieldDist", "Sampler", "centre", "describe", "parse_distributions",
           "sample", "support"]  # fmt: skip
