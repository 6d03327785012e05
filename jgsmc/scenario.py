"""The world the controller does not see: the true arm, its disturbances,
the reference and the initial state (Section 4.1's uncertainty model, as data).

The controller only ever gets ``Scenario.nominal``; the rollout builds the
true arm from ``nominal`` and ``Uncertainty`` at each time. Every field is an
array, so Monte-Carlo studies sample and ``vmap`` any of them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import cos
from jgsmc.jointvec import apply
from jgsmc.plants import chain
from jgsmc.plants.chain import ChainModel, ChainParams
from jgsmc.plants.params import ArmParams, add_payload, paper_arm
from jgsmc.reference import Quintic, Sinusoid, paper_reference


class Uncertainty(NamedTuple):
    """How the true arm departs from the nominal one. Shapes (n,) unless noted.

    mass_offset, length_offset, com_offset, inertia_offset:
        constant relative offsets, true = nominal * (1 + offset).
    payload: () point mass [kg] at the tip of the last link.
    mod_amp, mod_freq, mod_phase:
        time-varying masses m_i(t) = m_i (1 + a_i cos(w_i t + p_i));
        the paper: a = 0.1, w = pi, p = 0 (Section 4.1, Delta m_i).
    dist_amp, dist_freq, dist_phase:
        external torque f_i(t) = b_i cos(v_i t + r_i) entering Eq. 1 as +f;
        the paper: b = 0.5 N m, v = 5, r = 0 (Delta f_i).
    viscous, coulomb: joint friction b_v dq + b_c tanh(dq / coulomb_vel) [N m].
    coulomb_vel: () velocity scale of the smooth Coulomb term [rad/s].
    noise_q, noise_dq: standard deviation of measurement noise on q, dq seen by
        the controller (used only with ``rollout(..., measurement_noise=True)``).
    """

    mass_offset: Array
    length_offset: Array
    com_offset: Array
    inertia_offset: Array
    payload: Array
    mod_amp: Array
    mod_freq: Array
    mod_phase: Array
    dist_amp: Array
    dist_freq: Array
    dist_phase: Array
    viscous: Array
    coulomb: Array
    coulomb_vel: Array
    noise_q: Array
    noise_dq: Array


class ChainUncertainty(NamedTuple):
    """How a 3-D chain's true arm (``jgsmc.plants.chain``) departs from the nominal one.

    Shapes (n,) unless noted; ``no_chain_uncertainty(model)`` gives the neutral one.

    mass_offset, armature_offset: relative, true = nominal (1 + offset), per link.
    com_offset, inertia_offset: relative, per link (n,) (the whole vector / tensor
        scales, so it stays physical) or per entry, (n, 3) and (n, 6).
    payload_mass: () [kg]; payload_com (3,) [m] and payload_inertia (6,) [kg m^2],
        packed (ixx, iyy, izz, ixy, ixz, iyz) about its centre of mass, both in the
        payload frame; mount_rotation (3, 3) and mount_translation (3,): that frame
        in the last link's frame (the model's flange; constants, not sampled).
    mod_amp, mod_freq, mod_phase, dist_amp, dist_freq, dist_phase: as ``Uncertainty``.
    viscous, coulomb, coulomb_vel (): viscous and smooth Coulomb friction, as
        ``Uncertainty``; coulomb_asym: asymmetry a, |a| < 1: F_c (1 + a) moving
        forward, F_c (1 - a) backward; stribeck: extra breakaway friction F_s [N m],
        fading with exp(-(dq / stribeck_vel)^2) (``chain.joint_friction``).
    noise_q, noise_dq: as ``Uncertainty``.
    """

    mass_offset: Array
    com_offset: Array
    inertia_offset: Array
    armature_offset: Array
    payload_mass: Array
    payload_com: Array
    payload_inertia: Array
    mount_rotation: Array
    mount_translation: Array
    mod_amp: Array
    mod_freq: Array
    mod_phase: Array
    dist_amp: Array
    dist_freq: Array
    dist_phase: Array
    viscous: Array
    coulomb: Array
    coulomb_asym: Array
    coulomb_vel: Array
    stribeck: Array
    stribeck_vel: Array
    noise_q: Array
    noise_dq: Array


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


def no_uncertainty(n: int) -> Uncertainty:
    """The true arm equals the nominal one; nothing disturbs it."""
    z = jnp.zeros(n)
    return Uncertainty(
        mass_offset=z,
        length_offset=z,
        com_offset=z,
        inertia_offset=z,
        payload=jnp.zeros(()),
        mod_amp=z,
        mod_freq=z,
        mod_phase=z,
        dist_amp=z,
        dist_freq=z,
        dist_phase=z,
        viscous=z,
        coulomb=z,
        coulomb_vel=jnp.array(0.01, dtype=float),
        noise_q=z,
        noise_dq=z,
    )


def no_chain_uncertainty(model: ChainModel) -> ChainUncertainty:
    """A chain's true arm equals the nominal one; the payload mount is the model's flange."""
    n = model.n
    z = jnp.zeros(n)
    return ChainUncertainty(
        mass_offset=z,
        com_offset=z,
        inertia_offset=z,
        armature_offset=z,
        payload_mass=jnp.zeros(()),
        payload_com=jnp.zeros(3),
        payload_inertia=jnp.zeros(6),
        mount_rotation=jnp.asarray(model.flange_rotation, float).reshape(3, 3),
        mount_translation=jnp.asarray(model.flange_translation, float),
        mod_amp=z,
        mod_freq=z,
        mod_phase=z,
        dist_amp=z,
        dist_freq=z,
        dist_phase=z,
        viscous=z,
        coulomb=z,
        coulomb_asym=z,
        coulomb_vel=jnp.array(0.01, dtype=float),
        stribeck=z,
        stribeck_vel=jnp.full(n, 0.1, dtype=float),
        noise_q=z,
        noise_dq=z,
    )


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
    (for a chain, ``chain.perturbed_params``)."""
    p, u = scn.nominal, scn.uncertainty
    if isinstance(u, ChainUncertainty):
        return chain.perturbed_params(p, u)
    scaled = p._replace(
        mass=p.mass * (1 + u.mass_offset),
        length=p.length * (1 + u.length_offset),
        com=p.com * (1 + u.com_offset),
        inertia=p.inertia * (1 + u.inertia_offset),
    )
    return add_payload(scaled, u.payload)


def modulate_masses(p: ArmParams, u: Uncertainty, t: Array) -> ArmParams:
    """m_i(t) = m_i (1 + a_i cos(w_i t + p_i)). The paper puts m_i(t) into D, V, G
    as if it were constant (no dm/dt term); reading note 3: the faithful reading.
    The same for ``ChainParams`` with a ``ChainUncertainty``."""
    return p._replace(mass=p.mass * (1 + u.mod_amp * apply(cos, u.mod_freq * t + u.mod_phase)))


def true_params(scn: Scenario, t: Array) -> ArmParams:
    """The true arm at time t."""
    return modulate_masses(static_true_params(scn), scn.uncertainty, t)


def external_torque(scn: Scenario, t: Array, dq: Array) -> Array:
    """Everything on Eq. 1's left side besides D, V, G: f(t) plus joint friction
    (for a chain, ``chain.joint_friction``: Stribeck and asymmetric Coulomb too)."""
    u = scn.uncertainty
    if isinstance(u, ChainUncertainty):
        return chain.disturbance(u, t) + chain.joint_friction(u, dq)
    friction = u.viscous * dq + u.coulomb * apply(jnp.tanh, dq / u.coulomb_vel)
    return chain.disturbance(u, t) + friction


__all__ = [
    "ChainUncertainty",
    "Quintic",
    "Scenario",
    "Sinusoid",
    "Uncertainty",
    "chain_scenario",
    "external_torque",
    "modulate_masses",
    "no_chain_uncertainty",
    "no_uncertainty",
    "paper_scenario",
    "paper_uncertainty",
    "static_true_params",
    "true_params",
]
