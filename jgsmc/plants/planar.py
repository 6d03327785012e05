"""A general n-link planar serial arm in a vertical plane, by spatial-vector algorithms.

Same conventions as ``two_link``: revolute joints, relative angles q_i, angle 0 is
horizontal, gravity along -y, link i runs from joint i to joint i+1 with its centre
of mass ``com_i`` along it and inertia ``inertia_i`` about that centre of mass.

The algorithms are Featherstone's (Rigid Body Dynamics Algorithms, 2008): the
composite-rigid-body algorithm (CRBA, Sec. 6.2) for D(q) and the recursive
Newton-Euler algorithm (RNEA, Sec. 5.3) for inverse dynamics, in planar spatial
vectors (3-vectors: motion (omega_z, v_x, v_y), force (n_z, f_x, f_y)).

Every spatial quantity is expressed in base coordinates at the base origin (the
"absolute coordinates" form of both algorithms), so no coordinate transforms are
needed: the outward recursions are running sums over links and the inward ones
reverse running sums.

Per scalar: the links are unrolled in Python and every quantity is a scalar
(``jgsmc.jointvec``), so under ``vmap`` each intermediate is one ``[B]`` array
and an RK4 step fuses into a few loops. Each public function takes q (and dq,
ddq) as (n,) arrays or as JVs and answers in the same form.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import sincos
from jgsmc.jointvec import JV, like, split, split_leaves, stack
from jgsmc.plants.params import ArmParams


def _frames(p: ArmParams, q):
    """Per link: the unit direction (c, s), the joint position r and the COM g,
    all in base coordinates, as lists of scalars."""
    theta, cs, joints, coms = 0.0, [], [], []
    rx, ry = 0.0 * q[0], 0.0 * q[0]
    for i in range(len(q)):
        theta = theta + q[i]  # relative angles add up to absolute ones
        s, c = sincos(theta)
        cs.append((c, s))
        joints.append((rx, ry))
        coms.append((rx + p.com[i] * c, ry + p.com[i] * s))
        rx, ry = rx + p.length[i] * c, ry + p.length[i] * s
    return cs, joints, coms, (rx, ry)


def _inertias(p: ArmParams, coms):
    """Planar rigid-body inertia of each link about the origin, as (a, b, c, m):
    [[a, b, c], [b, m, 0], [c, 0, m]] with a = I + m |g|^2, b = -m g_y, c = m g_x."""
    out = []
    for i, (gx, gy) in enumerate(coms):
        m = p.mass[i]
        out.append((p.inertia[i] + m * (gx * gx + gy * gy), -m * gy, m * gx, m))
    return out


def _times(inertia, v):
    """I v for a planar inertia (a, b, c, m) and a motion 3-vector v."""
    a, b, c, m = inertia
    return (a * v[0] + b * v[1] + c * v[2], b * v[0] + m * v[1], c * v[0] + m * v[2])


def _scalars(p: ArmParams, q):
    n = len(q)
    return split_leaves(p, n), split(q) if not isinstance(q, JV) else q


def mass_matrix(p: ArmParams, q):
    """D(q), shape (n, n), by the CRBA (Featherstone Sec. 6.2) in base coordinates."""
    ps, qs = _scalars(p, q)
    n = len(qs)
    _, joints, coms, _ = _frames(ps, qs)
    inertia = _inertias(ps, coms)
    # Composite inertias I^c_i (links i..n as one body): reverse running sums.
    comp = [None] * n
    acc = None
    for i in reversed(range(n)):
        acc = (
            inertia[i]
            if acc is None
            else tuple(x + y for x, y in zip(acc, inertia[i], strict=True))
        )
        comp[i] = acc
    # S_i = (1, r_y, -r_x): a unit rotation about joint i seen at the origin.
    axes = [(1.0, ry, -rx) for rx, ry in joints]
    d = [[None] * n for _ in range(n)]
    for i in range(n):
        f = _times(comp[i], axes[i])  # F_i = I^c_i S_i
        for j in range(i + 1):
            d[j][i] = d[i][j] = f[0] + axes[j][1] * f[1] + axes[j][2] * f[2]  # S_j^T F_i
    return like(tuple(tuple(row) for row in d), q)


def inverse_dynamics(p: ArmParams, q, dq, ddq):
    """tau = D ddq + V dq + G, shape (n,), by the RNEA (Featherstone Sec. 5.3)."""
    ps, qs = _scalars(p, q)
    dqs, ddqs = split(dq), split(ddq)
    n = len(qs)
    _, joints, coms, _ = _frames(ps, qs)
    inertia = _inertias(ps, coms)
    zero = 0.0 * qs[0]
    # Outward: v_i = v_{i-1} + S_i dq_i; a_i = a_{i-1} + S_i ddq_i + (v_i x S_i) dq_i
    # (dS_i/dt = v_i x S_i); gravity as an upward acceleration of the base.
    v, a = (zero, zero, zero), (zero, zero, zero + ps.gravity)
    forces = []
    for i in range(n):
        rx, ry = joints[i]
        s = (1.0, ry, -rx)
        v = (v[0] + dqs[i], v[1] + s[1] * dqs[i], v[2] + s[2] * dqs[i])
        w, vx, vy = v
        vxs = (0.0, vy - w * s[2], w * s[1] - vx)  # crm(v, S)
        a = (a[0] + ddqs[i], a[1] + s[1] * ddqs[i] + vxs[1] * dqs[i],
             a[2] + s[2] * ddqs[i] + vxs[2] * dqs[i])  # fmt: skip
        iv, ia = _times(inertia[i], v), _times(inertia[i], a)
        # f_i = I a + v x* (I v), with v x* f = (vx f_y - vy f_x, -w f_y, w f_x).
        forces.append((ia[0] + vx * iv[2] - vy * iv[1], ia[1] - w * iv[2], ia[2] + w * iv[1]))
    # Inward: the force across joint i is the sum of the forces outboard of it.
    tau, acc = [None] * n, None
    for i in reversed(range(n)):
        acc = (
            forces[i] if acc is None else tuple(x + y for x, y in zip(acc, forces[i], strict=True))
        )
        rx, ry = joints[i]
        tau[i] = acc[0] + ry * acc[1] - rx * acc[2]
    return like(tuple(tau), q)


def bias(p: ArmParams, q, dq):
    """V(q, dq) dq + G(q), shape (n,): the RNEA with ddq = 0."""
    return inverse_dynamics(p, q, dq, JV(0.0 * x for x in split(dq)))


def gravity(p: ArmParams, q):
    """G(q) = dP/dq, shape (n,): the RNEA with dq = ddq = 0."""
    zero = JV(0.0 * x for x in split(q))
    return inverse_dynamics(p, q, zero, zero)


def coriolis(p: ArmParams, q, dq):
    """V(q, dq), shape (n, n), Christoffel symbols of ``mass_matrix`` (dD/dt - 2V skew)."""
    qa, dqa = stack(q), stack(dq)
    dd = jax.jacfwd(mass_matrix, argnums=1)(p, qa)  # dd[i, j, k] = dD_ij / dq_k
    # V_ij = sum_k 1/2 (dD_ij/dq_k + dD_ik/dq_j - dD_jk/dq_i) dq_k
    christoffel = 0.5 * (dd + jnp.swapaxes(dd, 1, 2) - jnp.transpose(dd, (2, 0, 1)))
    v = christoffel @ dqa
    if isinstance(q, JV):
        return tuple(split(v[i]) for i in range(v.shape[0]))
    return v


def forward_kinematics(p: ArmParams, q: Array) -> Array:
    """Joint positions, shape (n + 1, 2): base at the origin first, tip last."""
    _, joints, _, tip = _frames(p, split(q))
    return stack(tuple(tuple(r) for r in joints + [tip]))


def com_positions(p: ArmParams, q: Array) -> Array:
    """Centre-of-mass positions of the links, shape (n, 2)."""
    _, _, coms, _ = _frames(p, split(q))
    return stack(tuple(tuple(g) for g in coms))


def potential_energy(p: ArmParams, q) -> Array:
    """P(q) = sum_i m_i g y_com_i, shape ()."""
    ps, qs = _scalars(p, q)
    _, _, coms, _ = _frames(ps, qs)
    return ps.gravity * sum(ps.mass[i] * gy for i, (_, gy) in enumerate(coms))
