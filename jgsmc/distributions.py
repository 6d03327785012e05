"""Uncertainty distributions for Monte-Carlo studies: the data, its support, sampling.

A ``Sampler`` holds a centre ``Scenario`` and, per sampled field of
``jgsmc.scenario.Uncertainty`` (or ``ChainUncertainty`` for a 3-D chain), plus
the initial state ``q0`` and ``dq0``, a ``FieldDist``: how the field spreads
around its centre, the value the scenario already has. ``low``, ``high``,
``mean`` and ``std`` describe the deviation from the centre (absolute, or
relative: centre (1 + x)); 'fixed' replaces the centre with ``value``.
Sampling is a pure function of a key: the same key gives the same samples, and
each field draws from its own sub-key, so adding a field leaves the others'
draws unchanged.

Reading these from a ``[montecarlo.distributions]`` table, with the checks
that keep every sample physical, is the application's job
(``jgsmc.config.distributions``).
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

from jgsmc.scenario import ChainUncertainty, Scenario, Uncertainty

FIELDS = Uncertainty._fields + ("q0", "dq0")
# A 3-D chain's scenario (``ChainUncertainty``): its own fields; the payload's mount is
# the model's, not sampled.
CHAIN_FIELDS = tuple(
    f for f in ChainUncertainty._fields if f not in ("mount_rotation", "mount_translation")
) + ("q0", "dq0")
# Each field draws from key fold_in(key, index): the planar fields keep their indices
# (so their draws, and the noise keys at len(FIELDS), are what they were), the chain's
# own fields come after.
_CHAIN_ONLY = tuple(f for f in CHAIN_FIELDS if f not in FIELDS)
KINDS = {
    "uniform": ("low", "high", "relative"),
    "normal": ("mean", "std", "relative"),
    "truncnormal": ("mean", "std", "low", "high", "relative"),
    "fixed": ("value",),
}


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

    def varying(self) -> Scenario:
        """``varying(sampler)``: which leaves the samples differ in."""
        return varying(self)


def fields_of(base: Scenario) -> tuple[str, ...]:
    """The fields a ``Sampler`` around ``base`` may sample (planar or chain)."""
    return CHAIN_FIELDS if isinstance(base.uncertainty, ChainUncertainty) else FIELDS


def _field_index(field: str) -> int:
    if field in FIELDS:
        return FIELDS.index(field)
    return len(FIELDS) + 1 + _CHAIN_ONLY.index(field)


def centre(base: Scenario, name: str) -> np.ndarray:
    """The value a field has in the configured scenario (the distribution's centre)."""
    owner = base if name in ("q0", "dq0") else base.uncertainty
    return np.asarray(getattr(owner, name), dtype=np.float64)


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
        sub = jax.random.fold_in(key, _field_index(field))
        owner = base if field in ("q0", "dq0") else base.uncertainty
        c = jnp.asarray(getattr(owner, field), dtype)
        x = _draw(kind, sub, (n,) + c.shape, dtype, low, high, mean, std, value)
        values[field] = x if kind == "fixed" else (c * (1 + x) if relative else c + x)
    noise = jax.random.split(jax.random.fold_in(key, len(FIELDS)), n)
    drawn = {k: v for k, v in values.items() if k in base.uncertainty._fields}
    return batched._replace(
        uncertainty=batched.uncertainty._replace(**drawn),
        q0=values.get("q0", batched.q0),
        dq0=values.get("dq0", batched.dq0),
        key=jax.random.key_data(noise),
    )


def varying(sampler: Sampler) -> Scenario:
    """A ``Scenario`` of booleans: True for the leaves that differ between samples
    (the sampled fields and the per-sample noise key), False for the leaves every
    sample shares with the centre scenario.

    ``jgsmc.montecarlo.simulate(..., varying=mask)`` then keeps the shared ones
    unbatched, so what depends on them only (the reference, the nominal model's
    constants, cos(w t) of a frequency that is not sampled) is computed once per
    step instead of once per sample.
    """
    fields = {d.field for d in sampler.dists}
    mask = jax.tree.map(lambda _: False, sampler.base)
    unc = mask.uncertainty._replace(**{f: True for f in fields if f in mask.uncertainty._fields})
    return mask._replace(uncertainty=unc, q0="q0" in fields, dq0="dq0" in fields, key=True)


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


__all__ = [
    "CHAIN_FIELDS",
    "FIELDS",
    "KINDS",
    "FieldDist",
    "Sampler",
    "centre",
    "describe",
    "fields_of",
    "sample",
    "support",
    "varying",
]
