"""Link parameters of a planar serial arm, as a pytree.

Every plant in jgsmc is a planar serial arm moving in a vertical plane, so one
parameter record serves them all; Monte-Carlo is ``vmap`` over a batched
``ArmParams`` and tuning never touches it.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array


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


def add_payload(p: ArmParams, payload: Array) -> ArmParams:
    """Attach a point mass ``payload`` [kg] at the tip of the last link.

    The last link's mass, centre of mass and inertia about the new centre of
    mass are replaced by those of the rigid link-plus-payload (parallel-axis
    theorem), so every plant model sees it without a special case.
    """
    m, c, inertia, l_tip = p.mass[-1], p.com[-1], p.inertia[-1], p.length[-1]
    m_new = m + payload
    c_new = (m * c + payload * l_tip) / m_new
    i_new = inertia + m * (c - c_new) ** 2 + payload * (l_tip - c_new) ** 2
    return p._replace(
        mass=p.mass.at[-1].set(m_new),
        com=p.com.at[-1].set(c_new),
        inertia=p.inertia.at[-1].set(i_new),
    )
