"""Link parameters of a planar serial arm, as a pytree, and the payload of any arm.

The planar plants (``two_link``, ``planar``) move in a vertical plane and share
one parameter record; Monte-Carlo is ``vmap`` over a batched ``ArmParams`` and
tuning never touches it. ``add_payload`` fixes a rigid payload to the last link
of a planar arm or of a 3-D chain (``ChainParams``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jgsmc.errors import invalid
from jgsmc.plants.types import ChainParams


class ArmParams(NamedTuple):
    """Physical parameters of an n-link planar arm (all arrays, shape (n,) or ()).

    mass:    link masses m_i [kg]
    length:  link lengths l_i [m] (joint i to joint i+1)
    com:     distance from joint i to the centre of mass of link i [m]
    inertia: link inertia about its own centre of mass, I_i [kg m^2]
    gravity: gravitational acceleration g [m/s^2] (scalar); joint angles are
             measured from the horizontal, so G contains cos terms (Eq. 32).
    """

    mass: Array
    length: Array
    com: Array
    inertia: Array
    gravity: Array

    @property
    def n(self) -> int:
        return self.mass.shape[-1]


def paper_arm() -> ArmParams:
    """The nominal two-link arm of Section 4.1 (centres of mass at mid-link)."""
    length = jnp.array([0.300, 0.268])
    return ArmParams(
        mass=jnp.array([4.8152, 0.7134]),
        length=length,
        com=0.5 * length,
        inertia=jnp.array([7.462, 0.106]),
        gravity=jnp.array(9.81, dtype=float),
    )


def add_payload(p, mass, com=None, inertia=None, frame=None):
    """A rigid payload fixed to the last link, merged into it (parallel-axis theorem).

    The last link's mass, centre of mass and inertia about the new centre of mass
    become those of the rigid link-plus-payload, so every plant model sees it
    without a special case. Differentiable and vmappable in every argument.

    Args:
      p: ``ArmParams`` (a planar arm) or ``ChainParams`` (a 3-D chain).
      mass: the payload's mass [kg].
      com: chains only: (3,) its centre of mass in the payload frame (default the
        frame's origin). A planar arm's payload is a point mass at the link's tip.
      inertia: chains only: (6,) about its centre of mass in the payload frame's
        axes, packed like ``ChainParams.inertia`` (default 0: a point mass).
      frame: chains only, required: (rotation (3, 3) or row-major (9,),
        translation (3,)), the payload frame in the last link's frame, e.g.
        ``model.flange``.

    Returns:
      ``p`` with its last link replaced.
    """
    if isinstance(p, ChainParams):
        if frame is None:
            raise invalid(
                "add_payload frame", "a chain's payload needs its frame", "pass frame=model.flange"
            )
        dtype = p.mass.dtype
        com = jnp.zeros(3, dtype) if com is None else com
        inertia = jnp.zeros(6, dtype) if inertia is None else inertia
        return _merge_rigid(p, mass, com, inertia, *frame)
    if com is not None or inertia is not None or frame is not None:
        raise invalid(
            "add_payload", "a planar arm's payload is a point mass at the tip", "pass mass only"
        )
    return _merge_point(p, mass)


def _merge_point(p: ArmParams, payload: Array) -> ArmParams:
    """A point mass ``payload`` [kg] at the tip of a planar arm's last link."""
    m, c, inertia, l_tip = p.mass[-1], p.com[-1], p.inertia[-1], p.length[-1]
    m_new = m + payload
    c_new = (m * c + payload * l_tip) / m_new
    i_new = inertia + m * (c - c_new) ** 2 + payload * (l_tip - c_new) ** 2
    return p._replace(
        mass=p.mass.at[-1].set(m_new),
        com=p.com.at[-1].set(c_new),
        inertia=p.inertia.at[-1].set(i_new),
    )


def _sym(v: Array) -> Array:
    """(..., 6) packed (ixx, iyy, izz, ixy, ixz, iyz) -> (..., 3, 3)."""
    xx, yy, zz, xy, xz, yz = (v[..., k] for k in range(6))
    return jnp.stack(
        [jnp.stack([xx, xy, xz], -1), jnp.stack([xy, yy, yz], -1), jnp.stack([xz, yz, zz], -1)],
        -2,
    )


def _packed(m: Array) -> Array:
    return jnp.stack(
        [m[..., 0, 0], m[..., 1, 1], m[..., 2, 2], m[..., 0, 1], m[..., 0, 2], m[..., 1, 2]], -1
    )


def _shifted(inertia: Array, mass: Array, d: Array) -> Array:
    """Inertia (3, 3) about a point at -d from the centre of mass (parallel axis)."""
    return inertia + mass * (jnp.dot(d, d) * jnp.eye(3, dtype=d.dtype) - jnp.outer(d, d))


def _merge_rigid(p: ChainParams, mass, com, inertia, rotation, translation) -> ChainParams:
    """A rigid body in the frame (rotation, translation) of a chain's last link, merged
    into that link (3-D parallel-axis theorem)."""
    dtype = p.mass.dtype
    rf = jnp.asarray(rotation, dtype).reshape(3, 3)
    tf = jnp.asarray(translation, dtype)
    mass = jnp.asarray(mass, dtype)
    c_pay = tf + rf @ jnp.asarray(com, dtype)
    i_pay = rf @ _sym(jnp.asarray(inertia, dtype)) @ rf.T
    m_link, c_link, i_link = p.mass[-1], p.com[-1], _sym(p.inertia[-1])
    m_new = m_link + mass
    safe = jnp.where(m_new > 0, m_new, 1.0)
    c_new = jnp.where(m_new > 0, (m_link * c_link + mass * c_pay) / safe, c_link)
    i_new = _shifted(i_link, m_link, c_link - c_new) + _shifted(i_pay, mass, c_pay - c_new)
    return p._replace(
        mass=p.mass.at[-1].set(m_new),
        com=p.com.at[-1].set(c_new),
        inertia=p.inertia.at[-1].set(_packed(i_new)),
    )
