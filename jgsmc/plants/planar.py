"""A general n-link planar serial arm in a vertical plane, by spatial-vector algorithms.

Same conventions as ``two_link``: revolute joints, relative angles q_i, angle 0 is
horizontal, gravity along -y, link i runs from joint i to joint i+1 with its centre
of mass ``com_i`` along it and inertia ``inertia_i`` about that centre of mass.

The algorithms are Featherstone's (Rigid Body Dynamics Algorithms, 2008): the
composite-rigid-body algorithm (CRBA, Sec. 6.2) for D(q) and the recursive
Newton-Euler algorithm (RNEA, Sec. 5.3) for inverse dynamics, in planar spatial
vectors (3-vectors: motion (omega_z, v_x, v_y), force (n_z, f_x, f_y)).

Every spatial quantity is expressed in base coordinates at the base origin (the
"absolute coordinates" form of both algorithms) rather than in link frames. Then
no coordinate transforms are needed: the RNEA's outward recursions are cumulative
sums over links, its inward recursion and the CRBA's composite inertias are reverse
cumulative sums. Nothing loops in Python, so jit compiles in the same time for any n
and everything vmaps and differentiates.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.plants.params import ArmParams


def _directions(q: Array) -> Array:
    """Unit vectors along each link in base coordinates, shape (n, 2)."""
    theta = jnp.cumsum(q)  # relative angles add up to absolute ones
    return jnp.stack([jnp.cos(theta), jnp.sin(theta)], axis=-1)


def forward_kinematics(p: ArmParams, q: Array) -> Array:
    """Joint positions, shape (n + 1, 2): base at the origin first, tip last."""
    links = p.length[:, None] * _directions(q)
    origin = jnp.zeros((1, 2), links.dtype)
    return jnp.concatenate([origin, jnp.cumsum(links, axis=0)], axis=0)


def com_positions(p: ArmParams, q: Array) -> Array:
    """Centre-of-mass positions of the links, shape (n, 2)."""
    return forward_kinematics(p, q)[:-1] + p.com[:, None] * _directions(q)


def _axes_and_inertias(p: ArmParams, q: Array) -> tuple[Array, Array]:
    """Joint motion subspaces S, shape (n, 3), and link spatial inertias, shape (n, 3, 3)."""
    joints = forward_kinematics(p, q)[:-1]
    # Unit rotation about joint i at r_i moves the point at the origin with
    # velocity omega x (0 - r_i) = (r_y, -r_x).
    one = jnp.ones_like(joints[:, 0])
    s = jnp.stack([one, joints[:, 1], -joints[:, 0]], axis=-1)
    # Planar rigid-body inertia about the origin of a body with mass m, COM c and
    # inertia I_c about c: [[I_c + m c.c, -m c_y, m c_x], [-m c_y, m, 0], [m c_x, 0, m]].
    m, c = p.mass, com_positions(p, q)
    mcx, mcy, zero = m * c[:, 0], m * c[:, 1], jnp.zeros_like(m)
    rows = (
        jnp.stack([p.inertia + m * jnp.sum(c**2, axis=-1), -mcy, mcx], axis=-1),
        jnp.stack([-mcy, m, zero], axis=-1),
        jnp.stack([mcx, zero, m], axis=-1),
    )
    return s, jnp.stack(rows, axis=-2)


def _crm(v: Array, m: Array) -> Array:
    """Planar motion cross product v x m, row-wise over shape (n, 3)."""
    w, vx, vy = v[:, 0], v[:, 1], v[:, 2]
    lin_x = vy * m[:, 0] - w * m[:, 2]
    lin_y = w * m[:, 1] - vx * m[:, 0]
    return jnp.stack([jnp.zeros_like(w), lin_x, lin_y], axis=-1)


def _crf(v: Array, f: Array) -> Array:
    """Planar force cross product v x* f = -crm(v)^T f, row-wise over shape (n, 3)."""
    w, vx, vy = v[:, 0], v[:, 1], v[:, 2]
    return jnp.stack([vx * f[:, 2] - vy * f[:, 1], -w * f[:, 2], w * f[:, 1]], axis=-1)


def _reverse_cumsum(x: Array) -> Array:
    """sum_{k >= i} x_k along axis 0: what link i carries of the links outboard of it."""
    return jnp.flip(jnp.cumsum(jnp.flip(x, 0), axis=0), 0)


def mass_matrix(p: ArmParams, q: Array) -> Array:
    """D(q), shape (n, n), by the CRBA (Featherstone Sec. 6.2) in base coordinates."""
    s, inertia = _axes_and_inertias(p, q)
    composite = _reverse_cumsum(inertia)  # I^c_i: links i..n as one rigid body
    f = jnp.einsum("iab,ib->ia", composite, s)  # F_i = I^c_i S_i
    h = s @ f.T  # h[j, i] = S_j^T F_i, which is D_ji for j <= i
    # Mirror the upper triangle so D is symmetric to the last bit.
    return jnp.triu(h) + jnp.triu(h, 1).T


def inverse_dynamics(p: ArmParams, q: Array, dq: Array, ddq: Array) -> Array:
    """tau = D ddq + V dq + G, shape (n,), by the RNEA (Featherstone Sec. 5.3)."""
    s, inertia = _axes_and_inertias(p, q)
    # Outward pass: v_i = v_{i-1} + S_i dq_i, a_i = a_{i-1} + S_i ddq_i + (v_i x S_i) dq_i.
    # dS_i/dt = v_i x S_i since S_i is fixed in link i in base coordinates. Gravity
    # enters as an upward acceleration of the base (Featherstone's fictitious a_0).
    v = jnp.cumsum(s * dq[:, None], axis=0)
    g = jnp.asarray(p.gravity, s.dtype)
    a_base = jnp.stack([jnp.zeros_like(g), jnp.zeros_like(g), g])
    a = a_base + jnp.cumsum(s * ddq[:, None] + _crm(v, s) * dq[:, None], axis=0)
    # Newton-Euler per link, then the inward pass sums the forces outboard of each joint.
    f = jnp.einsum("iab,ib->ia", inertia, a) + _crf(v, jnp.einsum("iab,ib->ia", inertia, v))
    return jnp.sum(s * _reverse_cumsum(f), axis=-1)


def bias(p: ArmParams, q: Array, dq: Array) -> Array:
    """V(q, dq) dq + G(q), shape (n,): the RNEA with ddq = 0."""
    return inverse_dynamics(p, q, dq, jnp.zeros_like(dq))


def gravity(p: ArmParams, q: Array) -> Array:
    """G(q) = dP/dq, shape (n,): the RNEA with dq = ddq = 0."""
    zero = jnp.zeros_like(q)
    return inverse_dynamics(p, q, zero, zero)


def coriolis(p: ArmParams, q: Array, dq: Array) -> Array:
    """V(q, dq), shape (n, n), Christoffel symbols of ``mass_matrix`` (dD/dt - 2V skew)."""
    dd = jax.jacfwd(mass_matrix, argnums=1)(p, q)  # dd[i, j, k] = dD_ij / dq_k
    # V_ij = sum_k 1/2 (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) dq_k
    christoffel = 0.5 * (dd + jnp.swapaxes(dd, 1, 2) - jnp.transpose(dd, (2, 0, 1)))
    return christoffel @ dq


def potential_energy(p: ArmParams, q: Array) -> Array:
    """P(q) = sum_i m_i g y_com_i, shape ()."""
    return p.gravity * jnp.sum(p.mass * com_positions(p, q)[:, 1])
