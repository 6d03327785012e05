"""The world the controller does not see: the true arm, its disturbances,
the reference and the initial state (Section 4.1's uncertainty model, as data).

The controller only ever gets ``Scenario.nominal``; the rollout builds the
true arm from ``nominal`` and ``Uncertainty`` at each time. Every field is an
array, so Monte-Carlo studies sample and ``vmap`` any of them. The uncertainty
records and their true-arm functions are ``jgsmc.uncertainty``'s, re-exported
here.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.plants.params import ArmParams, paper_arm
from jgsmc.plants.types import ChainModel, ChainParams
from jgsmc.reference import Quintic, Sinusoid, paper_reference
from jgsmc.uncertainty import (
    ChainUncertainty,
    Uncertainty,
    modulate_masses,
    no_chain_uncertainty,
    no_uncertainty,
)


class Scenario(NamedTuple):
    """One closed-loop experiment, minus the controller and its gains.

    nominal: the model the controller uses (D~, V~, G~ of Eq. 4): ``ArmParams``
        for the planar arms, ``ChainParams`` for a 3-D chain.
    uncertainty: how the true arm differs (Eq. 2's Delta terms): ``Uncertainty``
        with ``ArmParams``, ``ChainUncertainty`` with ``ChainParams``.
    reference: a ``Sinusoid`` or ``Quintic`` (any pytree with __call__(t)).
    q0, dq0: the arm's initial state, (n,) each.
    tau_max: actuator torque limits, (n,) [N m]; inf for none.
    key: PRNG key for measurement noise (jax.random.key_data form, uint32 (2,)).
    torque_lag: None (the joints get the commanded torque at once), or (n,) time
        constants T > 0 [s] of a first-order actuator lag, T dtau/dt = tau_c - tau,
        between the commanded (clipped) torque tau_c and the torque tau at the joint:
        a current or torque loop's bandwidth 1 / T, which the controllers do not
        model. The rollout integrates tau with the arm (``SimState.act``) from the
        law's torque at t = 0; resolving it needs T of at least a step.
    """

    nominal: ArmParams | ChainParams
    uncertainty: Uncertainty | ChainUncertainty
    reference: Sinusoid | Quintic
    q0: Array
    dq0: Array
    tau_max: Array
    key: Array
    torque_lag: Array | None = None


def chain_scenario(
    model: ChainModel,
    nominal: ChainParams,
    reference,
    q0,
    dq0=None,
    uncertainty: ChainUncertainty | None = None,
    tau_max=None,
    seed: int = 0,
    torque_lag=None,
) -> Scenario:
    """A ``Scenario`` for a 3-D chain; the uncertainty defaults to none, tau_max to
    inf, torque_lag to none."""
    n = model.n
    return Scenario(
        nominal=nominal,
        uncertainty=no_chain_uncertainty(model) if uncertainty is None else uncertainty,
        reference=reference,
        q0=jnp.asarray(q0, float),
        dq0=jnp.zeros(n) if dq0 is None else jnp.asarray(dq0, float),
        tau_max=jnp.full(n, jnp.inf) if tau_max is None else jnp.asarray(tau_max, float),
        key=jax.random.key_data(jax.random.key(seed)),
        torque_lag=None
        if torque_lag is None
        else jnp.broadcast_to(jnp.asarray(torque_lag, float), (n,)),
    )


def paper_uncertainty() -> Uncertainty:
    """Section 4.1: Delta m_i = 0.1 m~_i cos(pi t), Delta f_i = 0.5 cos(5 t) N m."""
    return no_uncertainty(2)._replace(
        mod_amp=jnp.full(2, 0.1, dtype=float),
        mod_freq=jnp.full(2, jnp.pi, dtype=float),
        dist_amp=jnp.full(2, 0.5, dtype=float),
        dist_freq=jnp.full(2, 5.0, dtype=float),
    )


def paper_scenario() -> Scenario:
    """Section 4.1 with reading note 4: the printed '[-pi/18, pi/9]' is the arm's
    own initial position Theta(0), at rest, so e(0) = [-10 deg, +10 deg]."""
    return Scenario(
        nominal=paper_arm(),
        uncertainty=paper_uncertainty(),
        reference=paper_reference(),
        q0=jnp.array([-jnp.pi / 18, jnp.pi / 9]),
        dq0=jnp.zeros(2),
        tau_max=jnp.full(2, jnp.inf, dtype=float),
        key=jax.random.key_data(jax.random.key(0)),
    )


def static_true_params(scn: Scenario) -> ArmParams | ChainParams:
    """The true arm's constant part: nominal with offsets and payload applied
    (``scn.uncertainty.perturb``: ``scaled_params`` or ``perturbed_params``)."""
    return scn.uncertainty.perturb(scn.nominal)


def true_params(scn: Scenario, t: Array) -> ArmParams:
    """The true arm at time t."""
    return modulate_masses(static_true_params(scn), scn.uncertainty, t)


def external_torque(scn: Scenario, t: Array, dq: Array) -> Array:
    """Everything on Eq. 1's left side besides D, V, G: f(t) plus joint friction
    (``scn.uncertainty.external_torque``; for a chain Stribeck and asymmetric
    Coulomb too)."""
    return scn.uncertainty.external_torque(t, dq)


# ChainUncertainty, Uncertainty, modulate_masses, no_chain_uncertainty and
# no_uncertainty stay importable from here; their home (and API page) is jgsmc.uncertainty.
__all__ = [
    "Quintic",
    "Scenario",
    "Sinusoid",
    "chain_scenario",
    "external_torque",
    "paper_scenario",
    "paper_uncertainty",
    "static_true_params",
    "true_params",
]
