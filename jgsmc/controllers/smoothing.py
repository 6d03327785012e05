"""Continuous replacements of sign(sigma) for sliding-mode terms (reading note 10)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jgsmc.jointvec import apply, total

# sigma is an (n,) array or a JV of n scalars (jgsmc.jointvec); so is the result.


def safe_norm(x) -> Array:
    """||x||, with gradient 0 at x = 0 (the plain norm's is undefined there)."""
    sq = total(x * x)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def linear(sigma: Array, width: Array) -> Array:
    """sigma / zeta: Eq. 18 as printed (rho and zeta then act only as rho/zeta)."""
    return sigma / width


def boundary_layer(sigma: Array, width: Array) -> Array:
    """sigma/zeta inside ||sigma|| <= zeta, sigma/||sigma|| outside (unit-vector sat).

    One reciprocal for all components: XLA:CPU makes a loop of every division
    whose value several loops consume, one per component otherwise."""
    return sigma * (1.0 / jnp.maximum(safe_norm(sigma), width))


def tanh(sigma: Array, width: Array) -> Array:
    """tanh(sigma/zeta) per component (one reciprocal of zeta, as ``boundary_layer``)."""
    return apply(jnp.tanh, sigma * (1.0 / width))


def sat(s: Array, width: Array) -> Array:
    """Per-component saturation clip(s/width, -1, 1), the 'sat' of Eq. 33."""
    return apply(jnp.clip, s / width, -1.0, 1.0)


SMOOTHING = {"linear": linear, "sat": boundary_layer, "tanh": tanh}
