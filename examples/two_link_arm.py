"""The paper's two-link arm (Eqs. 27-32) written as a user would: plain jax.numpy
on (2,) arrays, no jgsmc helpers. ``arm()`` is the factory a config names:

    [plant]
    model = "two_link_arm:arm"
"""

import jax.numpy as jnp

from jgsmc import Plant, paper_arm


def mass_matrix(p, q):
    """D(q), (2, 2), Eq. 30 with centre-of-mass offsets c_i."""
    m1, m2, l1, c1, c2 = p.mass[0], p.mass[1], p.length[0], p.com[0], p.com[1]
    i1, i2 = p.inertia[0], p.inertia[1]
    k = jnp.cos(q[1])
    d11 = i1 + i2 + m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * k)
    d12 = i2 + m2 * (c2**2 + l1 * c2 * k)
    return jnp.array([[d11, d12], [d12, i2 + m2 * c2**2]])


def coriolis(p, q, dq):
    """V(q, dq), (2, 2), Eq. 31."""
    h = p.mass[1] * p.length[0] * p.com[1] * jnp.sin(q[1])
    return jnp.array([[-h * dq[1], -h * (dq[0] + dq[1])], [h * dq[0], 0.0]])


def gravity(p, q):
    """G(q), (2,), Eq. 32 (with l1 in G1's first term: reading note 1)."""
    m1, m2, l1, c1, c2 = p.mass[0], p.mass[1], p.length[0], p.com[0], p.com[1]
    g2 = m2 * c2 * p.gravity * jnp.cos(q[0] + q[1])
    return jnp.array([(m1 * c1 + m2 * l1) * p.gravity * jnp.cos(q[0]) + g2, g2])


def bias(p, q, dq):
    """V(q, dq) dq + G(q), (2,)."""
    return coriolis(p, q, dq) @ dq + gravity(p, q)


def potential_energy(p, q):
    """P(q), (), whose gradient is G."""
    y1 = p.com[0] * jnp.sin(q[0])
    y2 = p.length[0] * jnp.sin(q[0]) + p.com[1] * jnp.sin(q[0] + q[1])
    return p.gravity * (p.mass[0] * y1 + p.mass[1] * y2)


ARM = Plant("my_two_link", mass_matrix, coriolis, gravity, bias, potential_energy)


def arm():
    """The factory: the arm and its nominal parameters (the paper's, Table 1)."""
    return ARM, paper_arm()
