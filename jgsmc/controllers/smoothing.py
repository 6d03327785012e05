"""Continuous replacements of sign(sigma) for sliding-mode terms (reading note 10)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array


def _safe_norm(x: Array) -> Array:
    # The plain norm has an undefined gradient at 0; this one's is 0 there.
    sq = jnp.sum(x**2)
    nonzero = sq > 0
    return jnp.where(nonzero, jnp.sqrt(jnp.where(nonzero, sq, 1.0)), 0.0)


def linear(sigma: Array, width: Array) -> Array:
    """sigma / zeta: Eq. 18 as printed (rho and zeta then act only as rho/zeta)."""
    return sigma / width


def boundary_layer(sigma: Array, width: Array) -> Array:
    """sigma/zeta inside ||sigma|| <= zeta, sigma/||sigma|| outside (unit-vector sat)."""
    return sigma / jnp.maximum(_safe_norm(sigma), width)


def tanh(sigma: Array, width: Array) -> Array:
    """tanh(sigma/zeta) per component."""
    return jnp.tanh(sigma / width)


def sat(s: Array, width: Array) -> Array:
    """Per-component saturation clip(s/width, -1, 1), the 'sat' of Eq. 33."""
    return jnp.clip(s / width, -1.0, 1.0)


SMOOTHING = {"linear": linear, "sat": boundary_layer, "tanh": tanh}
