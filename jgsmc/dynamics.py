"""Plant-independent dynamics built from a ``Plant``'s stage functions (Eq. 1)."""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array

from jgsmc.plants.base import Plant
from jgsmc.plants.params import ArmParams


def forward_dynamics(plant: Plant, p: ArmParams, q: Array, dq: Array, tau: Array) -> Array:
    """q'' = D^-1 (tau - V dq - G), shape (n,). External torques go into ``tau``."""
    d = plant.mass_matrix(p, q)
    return jnp.linalg.solve(d, tau - plant.bias(p, q, dq))


def inverse_dynamics(plant: Plant, p: ArmParams, q: Array, dq: Array, ddq: Array) -> Array:
    """tau = D q'' + V dq + G, shape (n,)."""
    return plant.mass_matrix(p, q) @ ddq + plant.bias(p, q, dq)


def kinetic_energy(plant: Plant, p: ArmParams, q: Array, dq: Array) -> Array:
    """T = 1/2 dq^T D(q) dq."""
    return 0.5 * dq @ plant.mass_matrix(p, q) @ dq


def total_energy(plant: Plant, p: ArmParams, q: Array, dq: Array) -> Array:
    """T + P; conserved when tau = 0 and nothing else acts."""
    return kinetic_energy(plant, p, q, dq) + plant.potential_energy(p, q)
