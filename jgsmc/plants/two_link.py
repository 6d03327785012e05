"""The paper's two-link arm in closed form, Eqs. 27-32.

Written with a general centre-of-mass offset c_i; with c_i = l_i / 2 (the
paper's convention, ``paper_arm``) every entry reduces to the printed one,
except G1, where the printed ``1/2 m1 l2`` is the typo ``l2`` for ``l1``
(reading note 1; ``gravity_as_printed`` keeps the printed form for the test
that shows the difference).
"""

from __future__ import annotations

from jax import Array

from jgsmc.fastmath import cos, sin, sincos
from jgsmc.jointvec import like
from jgsmc.plants.params import ArmParams

# Each function takes q (and dq) as (2,) arrays or as JVs of two scalars
# (jgsmc.jointvec) and returns its result in the same form.


def mass_matrix(p: ArmParams, q: Array) -> Array:
    """D(q), shape (2, 2), Eq. 30."""
    m1, m2 = p.mass[0], p.mass[1]
    l1 = p.length[0]
    c1, c2 = p.com[0], p.com[1]
    i1, i2 = p.inertia[0], p.inertia[1]
    cos2 = cos(q[1])
    d11 = i1 + i2 + m1 * c1**2 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * cos2)
    d12 = i2 + m2 * (c2**2 + l1 * c2 * cos2)
    d22 = i2 + m2 * c2**2
    return like(((d11, d12), (d12, d22)), q)


def coriolis(p: ArmParams, q: Array, dq: Array) -> Array:
    """V(q, dq), shape (2, 2), Eq. 31 (Christoffel symbols of Eq. 30's D)."""
    h = p.mass[1] * p.length[0] * p.com[1] * sin(q[1])
    return like(((-h * dq[1], -h * (dq[0] + dq[1])), (h * dq[0], 0.0 * h)), q)


def gravity(p: ArmParams, q: Array) -> Array:
    """G(q) = dP/dq, shape (2,), Eq. 32 with l1 in G1's first term (note 1)."""
    m1, m2, l1, c1, c2, g = p.mass[0], p.mass[1], p.length[0], p.com[0], p.com[1], p.gravity
    g2 = m2 * c2 * g * cos(q[0] + q[1])
    g1 = (m1 * c1 + m2 * l1) * g * cos(q[0]) + g2
    return like((g1, g2), q)


def bias(p: ArmParams, q, dq):
    """V dq + G, shape (2,), in one pass (Eqs. 31-32): what the rollout needs.

    Two sincos evaluations (of q1 and q2) serve every term: cos(q1 + q2) by
    the addition theorem, one polynomial evaluation fewer per call."""
    m1, m2, l1, c1, c2, g = p.mass[0], p.mass[1], p.length[0], p.com[0], p.com[1], p.gravity
    s1, co1 = sincos(q[0])
    s2, co2 = sincos(q[1])
    h = m2 * l1 * c2 * s2
    g2 = m2 * c2 * g * (co1 * co2 - s1 * s2)
    g1 = (m1 * c1 + m2 * l1) * g * co1 + g2
    b1 = -h * dq[1] * dq[0] - h * (dq[0] + dq[1]) * dq[1] + g1
    b2 = h * dq[0] * dq[0] + g2
    return like((b1, b2), q)


def gravity_as_printed(p: ArmParams, q: Array) -> Array:
    """Eq. 32 exactly as printed (``1/2 m1 l2 g cos q1``); not used by any model."""
    m1, m2, l1, l2, g = p.mass[0], p.mass[1], p.length[0], p.length[1], p.gravity
    g2 = 0.5 * m2 * l2 * g * cos(q[0] + q[1])
    g1 = 0.5 * m1 * l2 * g * cos(q[0]) + m2 * l1 * g * cos(q[0]) + g2
    return like((g1, g2), q)


def potential_energy(p: ArmParams, q: Array) -> Array:
    """P(q), the potential whose gradient is ``gravity``."""
    m1, m2, l1, c1, c2, g = p.mass[0], p.mass[1], p.length[0], p.com[0], p.com[1], p.gravity
    s1 = sin(q[0])
    y1 = c1 * s1
    y2 = l1 * s1 + c2 * sin(q[0] + q[1])
    return g * (m1 * y1 + m2 * y2)
