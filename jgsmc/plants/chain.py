"""The 3-D chain as a plant, and its actuators.

``ChainPlant`` binds a ``ChainModel`` (``jgsmc.plants.types``, re-exported here
with ``ChainParams`` and ``chain_params``) to the stage functions of
``jgsmc.plants.base.Plant`` (``mass_matrix``, ``coriolis``, ``gravity``,
``bias``, ``potential_energy``) so every controller and the rollout take it
unchanged. The algorithms are ``jgsmc.plants.spatial``'s; how a chain's true
arm departs from this model is ``jgsmc.uncertainty.ChainUncertainty``.
"""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.jointvec import JV, like, stack_tree
from jgsmc.plants import spatial
from jgsmc.plants.types import IDENTITY, JOINT_TYPES, ChainModel, ChainParams, chain_params


def reflected_inertia(gear, rotor_inertia) -> Array:
    """The armature G^2 J_m [kg m^2] of a rotor of inertia J_m behind a gear of ratio G
    (joint speed = motor speed / G): what ``ChainParams.armature`` holds, Pinocchio's
    ``model.armature``."""
    gear = jnp.asarray(gear, float)
    return gear**2 * jnp.asarray(rotor_inertia, float)


def with_actuators(p: ChainParams, gear, rotor_inertia) -> ChainParams:
    """``p`` with the reflected rotor inertias G^2 J_m added to its armature."""
    return p._replace(armature=p.armature + reflected_inertia(gear, rotor_inertia))


def joint_torque_limits(gear=1.0, motor=None, joint=None, n: int | None = None) -> Array:
    """Joint torque limits [N m] from a motor-side limit (times |G|) and/or a joint-side
    one; the smaller where both are given, inf where neither is."""
    limits = []
    if motor is not None:
        limits.append(jnp.abs(jnp.asarray(gear, float)) * jnp.asarray(motor, float))
    if joint is not None:
        limits.append(jnp.asarray(joint, float))
    if not limits:
        return jnp.full(() if n is None else (n,), jnp.inf)
    out = limits[0] if len(limits) == 1 else jnp.minimum(*limits)
    return out if n is None else jnp.broadcast_to(out, (n,))


def _dtype_of(q):
    return jnp.result_type(q[0]) if isinstance(q, JV) else q.dtype


@dataclass(frozen=True)
class ChainPlant:
    """A ``ChainModel`` with the ``Plant`` stage functions; hashable, so static under jit.

    mass_matrix(p, q) -> (n, n)      D, by the CRBA, armature on the diagonal
    coriolis(p, q, dq) -> (n, n)     V, Christoffel symbols of D (dD/dt - 2V skew)
    gravity(p, q) -> (n,)            G = dP/dq, RNEA with dq = ddq = 0
    bias(p, q, dq) -> (n,)           V dq + G, RNEA with ddq = 0
    potential_energy(p, q) -> ()     P
    inverse_dynamics(p, q, dq, ddq)  tau, RNEA
    forward_dynamics(p, q, dq, tau)  ddq, ABA

    q, dq may be (n,) arrays or ``jgsmc.jointvec.JV``s (inside ``rollout``); the
    answer has their form. How the true arm departs from this nominal one is the
    scenario's ``jgsmc.uncertainty.ChainUncertainty``.
    """

    model: ChainModel
    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)

    @property
    def name(self) -> str:
        return self.model.name

    @property
    def n(self) -> int:
        return self.model.n

    def mass_matrix(self, p: ChainParams, q: Array) -> Array:
        return _rows(spatial.crba_scalars(self.model, p, q), q)

    def coriolis(self, p: ChainParams, q: Array, dq: Array) -> Array:
        form = q
        p, q, dq = stack_tree((p, q, dq))
        dd = jax.jacfwd(self.mass_matrix, argnums=1)(p, q)  # dd[i, j, k] = dD_ij / dq_k
        # V_ij = sum_k 1/2 (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) dq_k
        christoffel = 0.5 * (dd + jnp.swapaxes(dd, 1, 2) - jnp.transpose(dd, (2, 0, 1)))
        v = christoffel @ dq
        return like(tuple(tuple(v[i, j] for j in range(self.n)) for i in range(self.n)), form)

    def gravity(self, p: ChainParams, q: Array) -> Array:
        return _vector(spatial.rnea_scalars(self.model, p, q, None, None), q)

    def bias(self, p: ChainParams, q: Array, dq: Array) -> Array:
        return _vector(spatial.rnea_scalars(self.model, p, q, dq, None), q)

    def potential_energy(self, p: ChainParams, q: Array) -> Array:
        return spatial.potential_energy(self.model, p, q)

    def inverse_dynamics(self, p: ChainParams, q: Array, dq: Array, ddq: Array) -> Array:
        if isinstance(q, JV):
            return _vector(spatial.rnea_scalars(self.model, p, q, dq, ddq), q)
        return spatial.rnea(self.model, p, q, dq, ddq)

    def forward_dynamics(self, p: ChainParams, q: Array, dq: Array, tau: Array) -> Array:
        if isinstance(q, JV):
            return _vector(spatial.aba_scalars(self.model, p, q, dq, tau), q)
        return spatial.aba(self.model, p, q, dq, tau)


def _fixed(x, dtype):
    return jnp.asarray(x, dtype) if isinstance(x, float) else x


def _vector(values, q):
    """Scalars of the per-scalar algorithms in q's form (a JV, or a stacked (n,) array)."""
    if isinstance(q, JV):
        dtype = _dtype_of(q)
        return JV(_fixed(x, dtype) for x in values)
    return spatial.stack_scalars(values, q)


def _rows(rows, q):
    """A matrix of scalars in q's form (a JV of JVs, or a stacked (n, n) array)."""
    if isinstance(q, JV):
        dtype = _dtype_of(q)
        return JV(JV(_fixed(x, dtype) for x in row) for row in rows)
    return jnp.stack([spatial.stack_scalars(row, q) for row in rows])


__all__ = [
    "IDENTITY",
    "JOINT_TYPES",
    "ChainModel",
    "ChainParams",
    "ChainPlant",
    "chain_params",
    "joint_torque_limits",
    "reflected_inertia",
    "with_actuators",
]
