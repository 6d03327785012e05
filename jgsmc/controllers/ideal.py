"""The Udwadia-Kalaba ideal controller (Section 3.1, Eqs. 4-9).

The tracking requirement is posed as a constraint on the motion, and the
control force is the Udwadia-Kalaba force that makes the nominal arm satisfy
it exactly while minimising tau^T D^-1 tau at each instant. Eq. 9 as printed
does not type-check (reading note 5); this is the general form it stands for.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.controllers.base import ControlOutput, Stateless
from jgsmc.jointvec import JV, split, stack
from jgsmc.linalg import materialise, matvec
from jgsmc.plants import TWO_LINK, Plant
from jgsmc.plants.params import ArmParams
from jgsmc.reference import RefPoint


class IdealGains(NamedTuple):
    """gamma: Eq. 6's constraint gain, (n,); kappa: constraint-stabilisation
    (Baumgarte) gain, (n,) - kappa = 0 is exactly the paper (reading note 6)."""

    gamma: Array
    kappa: Array


def udwadia_kalaba_force(d: Array, a: Array, a_mat: Array, b: Array) -> Array:
    """Q_c = D^{1/2} (A D^{-1/2})^+ (b - A a): the force that makes D q'' = Q + Q_c
    satisfy A q'' = b, with a = D^-1 Q the unconstrained acceleration."""
    w, v = jnp.linalg.eigh(d)
    d_half = (v * jnp.sqrt(w)) @ v.T
    d_inv_half = (v / jnp.sqrt(w)) @ v.T
    return d_half @ jnp.linalg.pinv(a_mat @ d_inv_half) @ (b - a_mat @ a)


def trajectory_constraint(gains: IdealGains, q: Array, dq: Array, ref: RefPoint):
    """Eqs. 6-8 with A = I: q'' = b, b = q''_d - gamma de - kappa (de + gamma e).

    Returns (b, c) with c = de + gamma e, the violation of Eq. 6. With kappa = 0
    (Eq. 7) c stays at its initial value; kappa > 0 makes it decay as e^{-kappa t}.
    """
    e, de = q - ref.q, dq - ref.dq
    c = de + gains.gamma * e
    return ref.ddq - gains.gamma * de - gains.kappa * c, c


def tracking_torque(plant: Plant, gains: IdealGains, nominal: ArmParams, q, dq, ref):
    """u~ = D~ (q''_d - gamma de - kappa c) + V~ dq + G~ (reading note 5).

    With A = I, Udwadia-Kalaba reduces to Q_c = D (b - a), so u~ = D~ b + bias~
    and the nominal closed-loop acceleration is b itself. Returns (u~, b, c).
    """
    b, c = trajectory_constraint(gains, q, dq, ref)
    if isinstance(q, JV):  # b feeds every joint's torque and the law's state: once
        b = materialise(b, q[0])
    tau = matvec(plant.mass_matrix(nominal, q), b) + plant.bias(nominal, q, dq)
    return tau, b, c


# A general constraint: (gains, t, q, dq, ref) -> (A (m, n), b (m,), logged (n,)).
Constraint = Callable[[IdealGains, Array, Array, Array, RefPoint], tuple[Array, Array, Array]]


@dataclass(frozen=True)
class Ideal(Stateless):
    """The ideal controller alone. ``constraint=None`` is the paper's trajectory
    constraint (fast closed form); any other ``Constraint`` (a module-level
    function, so the controller stays hashable) uses the general UK force."""

    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)

    plant: Plant = TWO_LINK
    constraint: Constraint | None = None

    def output(self, gains, state, t, q, dq, ref, nominal) -> ControlOutput:
        if self.constraint is None:
            tau, _, c = tracking_torque(self.plant, gains, nominal, q, dq, ref)
            return ControlOutput(tau=tau, dstate=(), surface=c)
        # The general force works on arrays (pseudo-inverse, eigendecomposition).
        per_scalar = isinstance(q, JV)
        if per_scalar:
            gains, nominal, q, dq, ref = jax.tree.map(
                stack, (gains, nominal, q, dq, ref), is_leaf=lambda x: isinstance(x, JV)
            )
        a_mat, b, logged = self.constraint(gains, t, q, dq, ref)
        d = self.plant.mass_matrix(nominal, q)
        bias = self.plant.bias(nominal, q, dq)
        # Uncontrolled arm: D q'' = Q with Q = -(V dq + G); the control is Q_c itself.
        a = jnp.linalg.solve(d, -bias)
        tau = udwadia_kalaba_force(d, a, a_mat, b)
        if per_scalar:
            tau, logged = split(tau), split(logged)
        return ControlOutput(tau=tau, dstate=(), surface=logged)
