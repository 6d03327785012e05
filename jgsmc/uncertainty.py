"""How the true arm departs from the nominal one, and the functions of it.

Two records, one per parameter type: ``Uncertainty`` for the planar arms
(``ArmParams``), ``ChainUncertainty`` for 3-D chains (``ChainParams``). Each
carries its true-arm functions as methods (``perturb``: offsets and payload;
``external_torque``: disturbance and friction), so a caller dispatches on the
record's type once, by calling the method, and never tests which arm it has.
Every field is an array, so Monte-Carlo studies sample and ``vmap`` any of them.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import cos
from jgsmc.jointvec import apply
from jgsmc.plants.params import ArmParams, add_payload
from jgsmc.plants.types import ChainModel, ChainParams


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

    def perturb(self, nominal: ArmParams) -> ArmParams:
        """The true arm's constant part: ``nominal`` with the offsets and the payload."""
        return scaled_params(nominal, self)

    def external_torque(self, t: Array, dq: Array) -> Array:
        """f(t) plus viscous and smooth Coulomb friction at joint velocity dq."""
        return disturbance(self, t) + planar_friction(self, dq)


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
        fading with exp(-(dq / stribeck_vel)^2) (``joint_friction``).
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

    def perturb(self, nominal: ChainParams) -> ChainParams:
        """The true arm's constant part: ``perturbed_params(nominal, self)``."""
        return perturbed_params(nominal, self)

    def external_torque(self, t: Array, dq: Array) -> Array:
        """f(t) plus ``joint_friction`` at joint velocity dq."""
        return disturbance(self, t) + joint_friction(self, dq)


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


def scaled_params(nominal: ArmParams, u: Uncertainty) -> ArmParams:
    """A planar arm's true constant part: true = nominal (1 + offset) per link, then
    the point payload at the tip (``add_payload``)."""
    scaled = nominal._replace(
        mass=nominal.mass * (1 + u.mass_offset),
        length=nominal.length * (1 + u.length_offset),
        com=nominal.com * (1 + u.com_offset),
        inertia=nominal.inertia * (1 + u.inertia_offset),
    )
    return add_payload(scaled, u.payload)


def _per_link(offset) -> Array:
    """A relative offset given per link (n,) or per entry (n, width), as (n, width)."""
    offset = jnp.asarray(offset)
    return offset[..., None] if offset.ndim == 1 else offset


def perturbed_params(nominal: ChainParams, u: ChainUncertainty) -> ChainParams:
    """A chain's true constant part: ``nominal`` with the relative offsets of ``u`` and
    its payload applied.

    mass, armature: true = nominal (1 + offset), per link; com (n, 3) and inertia
    (n, 6) scale by (1 + offset), an offset given per link (n,) or per entry.
    Scaling a link's whole inertia keeps it physical. The payload (``payload_mass``,
    ``payload_com``, ``payload_inertia``, given in the frame ``mount_rotation``,
    ``mount_translation`` of the last link: the flange) is merged into the last link
    by the parallel-axis theorem (``add_payload``). Differentiable in every field.
    """
    p = nominal._replace(
        mass=nominal.mass * (1 + u.mass_offset),
        com=nominal.com * (1 + _per_link(u.com_offset)),
        inertia=nominal.inertia * (1 + _per_link(u.inertia_offset)),
        armature=nominal.armature * (1 + u.armature_offset),
    )
    frame = (u.mount_rotation, u.mount_translation)
    return add_payload(p, u.payload_mass, u.payload_com, u.payload_inertia, frame)


def disturbance(u: Uncertainty | ChainUncertainty, t: Array) -> Array:
    """f(t) = b cos(v t + r), entering Eq. 1 as +f (Section 4.1's Delta f_i)."""
    return u.dist_amp * apply(cos, u.dist_freq * t + u.dist_phase)


def planar_friction(u: Uncertainty, dq: Array) -> Array:
    """b_v dq + b_c tanh(dq / coulomb_vel) [N m]: viscous and smooth Coulomb friction."""
    return u.viscous * dq + u.coulomb * apply(jnp.tanh, dq / u.coulomb_vel)


def joint_friction(u: ChainUncertainty, dq: Array) -> Array:
    """A chain's joint friction [N m] at joint velocity dq:

    b_v dq + F_c s (1 + a s) + F_s exp(-(dq / v_s)^2) s,  s = tanh(dq / v_c)

    viscous b_v; smooth Coulomb F_c (``coulomb``, ``coulomb_vel`` v_c, as the planar
    arms) whose asymmetry a (``coulomb_asym``, |a| < 1) makes it F_c (1 + a) moving
    forward and F_c (1 - a) backward; Stribeck: the extra breakaway friction F_s
    (``stribeck``) fading over ``stribeck_vel`` v_s. Smooth, so differentiable.
    """
    s = apply(jnp.tanh, dq / u.coulomb_vel)
    x = dq / u.stribeck_vel
    stribeck = u.stribeck * apply(jnp.exp, -(x * x)) * s
    return u.viscous * dq + u.coulomb * s * (1 + u.coulomb_asym * s) + stribeck


def modulate_masses(p: ArmParams, u: Uncertainty, t: Array) -> ArmParams:
    """m_i(t) = m_i (1 + a_i cos(w_i t + p_i)). The paper puts m_i(t) into D, V, G
    as if it were constant (no dm/dt term); reading note 3: the faithful reading.
    The same for ``ChainParams`` with a ``ChainUncertainty``."""
    return p._replace(mass=p.mass * (1 + u.mod_amp * apply(cos, u.mod_freq * t + u.mod_phase)))


__all__ = [
    "ChainUncertainty",
    "Uncertainty",
    "disturbance",
    "joint_friction",
    "modulate_masses",
    "no_chain_uncertainty",
    "no_uncertainty",
    "perturbed_params",
    "planar_friction",
    "scaled_params",
]
