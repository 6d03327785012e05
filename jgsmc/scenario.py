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


class Scenario(NamedTuple):
    """One closed-loop experiment, minus the controller and its gains.

    nominal: the model the controller uses (D~, V~, G~ of Eq. 4).
    uncertainty: how the true arm differs (Eq. 2's Delta terms).
    reference: a ``Sinusoid`` or ``Quintic`` (any pytree with __call__(t)).
    q0, dq0: the arm's initial state, (n,) each.
    tau_max: actuator torque limits, (n,) [N m]; inf for none.
    key: PRNG key for measurement noise (jax.random.key_data form, uint32 (2,)).
    """

    nominal: ArmParams
    uncertainty: Uncertainty
    reference: Sinusoid | Quintic
    q0: Array
    dq0: Array
    tau_max: Array
    key: Array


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


def static_true_params(scn: Scenario) -> ArmParams:
    """The true arm's constant part: nominal with offsets and payload applied."""
    p, u = scn.nominal, scn.uncertainty
    scaled = p._replace(
        mass=p.mass * (1 + u.mass_offset),
        length=p.length * (1 + u.length_offset),
        com=p.com * (1 + u.com_offset),
        inertia=p.inertia * (1 + u.inertia_offset),
    )
    return add_payload(scaled, u.payload)


def modulate_masses(p: ArmParams, u: Uncertainty, t: Array) -> ArmParams:
    """m_i(t) = m_i (1 + a_i cos(w_i t + p_i)). The paper puts m_i(t) into D, V, G
    as if it were constant (no dm/dt term); reading note 3: the faithful reading."""
    return p._replace(mass=p.mass * (1 + u.mod_amp * apply(cos, u.mod_freq * t + u.mod_phase)))


def true_params(scn: Scenario, t: Array) -> ArmParams:
    """The true arm at time t."""
    return modulate_masses(static_true_params(scn), scn.uncertainty, t)


def external_torque(scn: Scenario, t: Array, dq: Array) -> Array:
    """Everything on Eq. 1's left side besides D, V, G: f(t) plus joint friction."""
    u = scn.uncertainty
    f = u.dist_amp * apply(cos, u.dist_freq * t + u.dist_phase)
    friction = u.viscous * dq + u.coulomb * apply(jnp.tanh, dq / u.coulomb_vel)
    return f + friction


__all__ = [
    "Quintic",
    "Scenario",
    "Sinusoid",
    "Uncertainty",
    "external_torque",
    "modulate_masses",
    "no_uncertainty",
    "paper_scenario",
    "paper_uncertainty",
    "static_true_params",
    "true_params",
]
