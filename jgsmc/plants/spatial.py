# Longer than 500 lines: three algorithms of RBDA (CRBA, RNEA, ABA) on one private per-scalar
# algebra with constant folding and fences; split apart, that algebra would become an API with
# this one caller.
"""Featherstone's rigid-body algorithms for a fixed-base serial chain, written per scalar.

Names follow Pinocchio: ``crba`` (D(q)), ``rnea`` (inverse dynamics), ``aba``
(forward dynamics), ``gravity`` (computeGeneralizedGravity) and ``bias``
(nonLinearEffects, V(q, dq) dq + G(q)). The algorithms are those of
Featherstone, *Rigid Body Dynamics Algorithms* (RBDA, Springer 2008): spatial
vectors (Ch. 2), the recursive Newton-Euler algorithm (Sec. 5.3),
the composite-rigid-body algorithm (Sec. 6.2) and the articulated-body
algorithm (Sec. 7.3, Table 7.1), all in link coordinates.

Why per scalar: under ``jax.vmap`` every intermediate below is one [B] array
and XLA fuses each link's work into a few elementwise loops over the batch.
Small stacked arrays (3x3, 6x6) would become [B, 6, 6] tensors with dots and
transposes between them, which do not fuse on CPU. So nothing here stacks
until the public boundary: a rotation is a 3-tuple of row 3-tuples of
scalars, a spatial vector a pair of 3-tuples (angular, linear), Featherstone's
order. Between links the recursion state is materialised ("fences", below):
left to itself XLA would fuse the whole algorithm into a few huge loops, and
those duplicate work and compile to slow code.

A scalar is a jnp array or a Python float. Floats are the model's static
structure (joint axes, placements, 0 and 1 entries of rotations) and fold at
trace time: ``_mul`` drops products with 0.0, passes 1.0 and -1.0 through and
multiplies float by float in Python, ``_add`` drops 0.0 terms. A z-axis
revolute joint's rotation is then four multiplies, a placement by a 90 degree
twist (exactly 0 / +-1 entries, see ``chain.ChainModel``) costs nothing, and
zero velocities (``gravity``) remove the velocity terms of the RNEA entirely.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import sincos
from jgsmc.linalg import spd_solve
from jgsmc.plants.types import ChainModel, ChainParams

# --- fusion fences ----------------------------------------------------------------------
#
# XLA:CPU fuses every elementwise op it deems cheap (add, multiply, sin, cos, ...) into
# each of its consumers, duplicating it, and emits one loop per materialised value.
# Unfenced, a chain's ABA compiles to many times the ops it traces to, since each
# link's values are recomputed inside every later link's fusions, and runs far
# slower (docs/arms.md#design-notes; benchmarks/spatial.py --no-fences). XLA
# never duplicates a division (an "expensive" op), so ``x / one`` with an exact 1 it
# cannot see through (0 x + 1: not folded for floats, unless fast-math is switched on)
# materialises x once, for one division. The algorithms fence sin/cos and their
# recursion state at each link, which bounds every fusion by one link's work for any n.

FENCES = True  # diagnostic switch (benchmarks/spatial.py --no-fences); trace-time


def _opaque_one(x):
    """An exact 1 of x's shape that XLA cannot constant-fold (NaN where x is not finite)."""
    return 0.0 * x + 1.0


@jax.custom_jvp
def _fence_arrays(xs, one):
    return [x / one for x in xs]


@_fence_arrays.defjvp
def _fence_jvp(primals, tangents):
    (xs, one), (dxs, _) = primals, tangents
    return _fence_arrays(xs, one), _fence_arrays(dxs, one)


def _fence(tree, one):
    """``tree`` with its traced scalars materialised (its Python floats pass through)."""
    if not FENCES:
        return tree
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    idx = [k for k, x in enumerate(leaves) if not isinstance(x, float)]
    for k, x in zip(idx, _fence_arrays([leaves[k] for k in idx], one), strict=True):
        leaves[k] = x
    return jax.tree_util.tree_unflatten(treedef, leaves)


# --- scalar algebra with constant folding --------------------------------------------


def _mul(a, b):
    for x, y in ((a, b), (b, a)):
        if isinstance(x, float):
            if x == 0.0:
                return 0.0
            if x == 1.0:
                return y
            if x == -1.0:
                return -y
    return a * b


def _add(*terms):
    const, out = 0.0, None
    for t in terms:
        if isinstance(t, float):
            const += t
        else:
            out = t if out is None else out + t
    if out is None:
        return const
    return out if const == 0.0 else out + const


def _sub(a, b):
    return _add(a, -b)


def _dot(a, b):
    return _add(*map(_mul, a, b))


def _cross(a, b):
    return (
        _sub(_mul(a[1], b[2]), _mul(a[2], b[1])),
        _sub(_mul(a[2], b[0]), _mul(a[0], b[2])),
        _sub(_mul(a[0], b[1]), _mul(a[1], b[0])),
    )


def _vadd(*vs):
    return tuple(map(_add, *vs))


def _vscale(s, v):
    return tuple(_mul(s, x) for x in v)


def _rot(r, v):
    """R v."""
    return tuple(_dot(row, v) for row in r)


def _rot_t(r, v):
    """R^T v."""
    return tuple(_dot(col, v) for col in zip(*r, strict=True))


def _matmul(a, b):
    cols = tuple(zip(*b, strict=True))
    return tuple(tuple(_dot(row, col) for col in cols) for row in a)


def _transpose(a):
    return tuple(zip(*a, strict=True))


def _skew(p):
    return ((0.0, -p[2], p[1]), (p[2], 0.0, -p[0]), (-p[1], p[0], 0.0))


def _sym_full(s):
    """Rows of the symmetric matrix stored as (xx, yy, zz, xy, xz, yz)."""
    xx, yy, zz, xy, xz, yz = s
    return ((xx, xy, xz), (xy, yy, yz), (xz, yz, zz))


_SYM_INDEX = ((0, 0), (1, 1), (2, 2), (0, 1), (0, 2), (1, 2))


def _sym_product(a, b):
    """The upper entries of a b, packed, for a product known to be symmetric."""
    cols = tuple(zip(*b, strict=True))
    return tuple(_dot(a[i], cols[j]) for i, j in _SYM_INDEX)


def _sandwich(r, s):
    """R S R^T for a symmetric S, both packed."""
    return _sym_product(_matmul(r, _sym_full(s)), _transpose(r))


# --- joint transforms (RBDA Ch. 2: Plücker transforms, Table 2.2; Ch. 4: joint models) -----


def _joint_rotation(axis, q):
    """Rotation of the child frame in the joint frame by angle q about a unit ``axis``
    (static floats): an elementary rotation for +-x, +-y, +-z, else Rodrigues."""
    s, c = _fence(sincos(q), _opaque_one(q))  # jgsmc.fastmath: vectorised on CPU
    for k in range(3):
        if abs(axis[k]) == 1.0:
            s = s if axis[k] > 0 else -s
            i, j = (k + 1) % 3, (k + 2) % 3
            r = [[0.0] * 3 for _ in range(3)]
            r[k][k] = 1.0
            r[i][i], r[i][j], r[j][i], r[j][j] = c, -s, s, c
            return tuple(map(tuple, r))
    omc, (x, y, z), m = 1.0 - c, axis, _mul
    return (
        (_add(c, m(omc, x * x)), _sub(m(omc, x * y), m(s, z)), _add(m(omc, x * z), m(s, y))),
        (_add(m(omc, x * y), m(s, z)), _add(c, m(omc, y * y)), _sub(m(omc, y * z), m(s, x))),
        (_sub(m(omc, x * z), m(s, y)), _add(m(omc, y * z), m(s, x)), _add(c, m(omc, z * z))),
    )


def _joint_steps(model: ChainModel, q: Array) -> list[tuple]:
    """Per joint, the child frame in the parent frame as two steps (R, p), child
    outward: the joint's motion (R_J(q_i), 0) or (1, a q_i), then its fixed
    placement (R_T, p_T). X_i = X_J X_T (RBDA Ch. 4); keeping the steps apart
    keeps the traced R_J sparse and the static R_T folded."""
    ident = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    steps = []
    for i in range(model.n):
        axis, qi = model.axes[i], q[i]
        if model.joint_types[i] == "revolute":
            motion = (_joint_rotation(axis, qi), (0.0, 0.0, 0.0))
        else:
            motion = (ident, _vscale(qi, axis))
        rt = model.rotations[i]
        placement = ((rt[0:3], rt[3:6], rt[6:9]), model.translations[i])
        steps.append((motion, placement))
    return steps


def _motion_in(step, m):
    """A motion vector in parent coordinates to child coordinates (RBDA Table 2.2):
    w' = R^T w, v' = R^T (v + w x p)."""
    (r, p), (w, v) = step, m
    return _rot_t(r, w), _rot_t(r, _vadd(v, _cross(w, p)))


def _force_out(step, f):
    """A force in child coordinates to parent coordinates (X^T f, RBDA Table 2.2)."""
    (r, p), (n, lin) = step, f
    lin = _rot(r, lin)
    return _vadd(_rot(r, n), _cross(p, lin)), lin


def _motion_to_child(steps, m):
    motion, placement = steps
    return _motion_in(motion, _motion_in(placement, m))


def _force_to_parent(steps, f):
    motion, placement = steps
    return _force_out(placement, _force_out(motion, f))


# --- spatial cross products and inertias (RBDA Ch. 2) ----------------------------------


def _crm(v, m):
    """v x m for motion vectors (RBDA Ch. 2)."""
    (w, lin), (mw, mv) = v, m
    return _cross(w, mw), _vadd(_cross(w, mv), _cross(lin, mw))


def _crf(v, f):
    """v x* f = -(v x)^T f for a force f (RBDA Ch. 2)."""
    (w, lin), (n, fl) = v, f
    return _vadd(_cross(w, n), _cross(lin, fl)), _cross(w, fl)


def _subspace(model: ChainModel, i: int):
    """The joint's motion subspace S_i in link coordinates (RBDA Ch. 4), static."""
    zero = (0.0, 0.0, 0.0)
    axis = model.axes[i]
    return (axis, zero) if model.joint_types[i] == "revolute" else (zero, axis)


def _dot6(s, f):
    """s^T f for 6-vectors (S^T f, U^T a)."""
    return _add(_dot(s[0], f[0]), _dot(s[1], f[1]))


def _scale6(s, x):
    """A 6-vector s times a scalar x."""
    return _vscale(x, s[0]), _vscale(x, s[1])


def _rigid_bodies(p: ChainParams) -> list[tuple]:
    """Per link (m, h, Ibar): mass, first moment h = m c and the rotational inertia
    about the link origin, Ibar = I_c + m (c.c 1 - c c^T) (RBDA Ch. 2), in link
    coordinates, as scalars."""
    bodies = []
    for i in range(len(p.mass)):
        m, c, ic = p.mass[i], [p.com[i, k] for k in range(3)], p.inertia[i]
        cc = [[m * c[a] * c[b] for b in range(3)] for a in range(3)]
        ibar = (
            ic[0] + cc[1][1] + cc[2][2],
            ic[1] + cc[0][0] + cc[2][2],
            ic[2] + cc[0][0] + cc[1][1],
            ic[3] - cc[0][1],
            ic[4] - cc[0][2],
            ic[5] - cc[1][2],
        )
        bodies.append((m, tuple(m * x for x in c), ibar))
    return bodies


def _rigid_apply(body, m):
    """I m for a rigid body (m, h, Ibar): (Ibar w + h x v, m v - h x w)."""
    mass, h, ibar = body
    w, v = m
    return (
        _vadd(_rot(_sym_full(ibar), w), _cross(h, v)),
        _vadd(_vscale(mass, v), _cross(w, h)),
    )


def _rigid_out(step, body):
    """A rigid-body inertia in child coordinates to parent coordinates (X^T I X,
    RBDA Table 2.2): rotate, then shift the origin by p."""
    (r, p), (mass, h, ibar) = step, body
    h, ibar = _rot(r, h), _sandwich(r, ibar)
    hp, pp = _dot(h, p), _vscale(mass, p)
    # Ibar + 2 (h.p) 1 - p h^T - h p^T + m (p.p 1 - p p^T)
    d = [
        [_add(_mul(-p[a], h[b]), _mul(-h[a], p[b]), _mul(-pp[a], p[b])) for b in range(3)]
        for a in range(3)
    ]
    diag = _add(_mul(2.0, hp), _dot(pp, p))
    ibar = (
        _add(ibar[0], d[0][0], diag),
        _add(ibar[1], d[1][1], diag),
        _add(ibar[2], d[2][2], diag),
        _add(ibar[3], d[0][1]),
        _add(ibar[4], d[0][2]),
        _add(ibar[5], d[1][2]),
    )
    return mass, _vadd(h, pp), ibar


def _rigid_to_parent(steps, body):
    motion, placement = steps
    return _rigid_out(placement, _rigid_out(motion, body))


def _rigid_add(a, b):
    return _add(a[0], b[0]), _vadd(a[1], b[1]), _vadd(a[2], b[2])


# --- the algorithms ------------------------------------------------------------------


def _vadd2(x, y):
    return _vadd(x[0], y[0]), _vadd(x[1], y[1])


def rnea_scalars(model: ChainModel, p: ChainParams, q, dq, ddq) -> list:
    """tau as n scalars (the per-scalar entry point of ``rnea``, ``bias``, ``gravity``; q,
    dq, ddq index per joint: (n,) arrays or ``JV``s). RNEA, RBDA Sec. 5.3, in link
    coordinates; dq or ddq None means zero (folded away).
    Outward: v_i = X_i v_{i-1} + S_i dq_i, a_i = X_i a_{i-1} + S_i ddq_i + v_i x S_i dq_i
    from a_0 = -g (gravity as a fictitious base acceleration); f_i = I_i a_i + v_i x* I_i v_i.
    Inward: tau_i = S_i^T f_i (+ armature_i ddq_i), f_{i-1} += X_i^T f_i."""
    one = _opaque_one(q[0])
    steps, bodies, n = _joint_steps(model, q), _rigid_bodies(p), model.n
    v = ((0.0,) * 3, (0.0,) * 3)
    a = ((0.0,) * 3, tuple(-p.gravity[k] for k in range(3)))
    forces = []
    for i in range(n):
        s = _subspace(model, i)
        v, a = _motion_to_child(steps[i], v), _motion_to_child(steps[i], a)
        if dq is not None:
            vj = _scale6(s, dq[i])
            v = _vadd2(v, vj)
            a = _vadd2(a, _crm(v, vj))
        if ddq is not None:
            a = _vadd2(a, _scale6(s, ddq[i]))
        f = _rigid_apply(bodies[i], a)
        if dq is not None:
            f = _vadd2(f, _crf(v, _rigid_apply(bodies[i], v)))
        v, a, f = _fence((v, a, f), one)
        forces.append(f)
    tau = [None] * n
    for i in reversed(range(n)):
        tau[i] = _dot6(_subspace(model, i), forces[i])
        if ddq is not None:
            tau[i] = _add(tau[i], _mul(p.armature[i], ddq[i]))
        if i > 0:
            f = _vadd2(forces[i - 1], _force_to_parent(steps[i], forces[i]))
            forces[i - 1] = _fence(f, one)
    return tau


def crba_scalars(model: ChainModel, p: ChainParams, q) -> list[list]:
    """D(q) as n rows of n scalars (the per-scalar entry point of ``crba``).
    CRBA, RBDA Sec. 6.2: composite inertias I^c_{i-1} += X_i^T I^c_i X_i inward,
    then per column F = I^c_i S_i, H_ii = S_i^T F (+ armature_i) and, walking to the
    base, F = X_j^T F, H_ij = H_ji = S_{j-1}^T F."""
    one = _opaque_one(q[0])
    steps, n = _joint_steps(model, q), model.n
    comp = _rigid_bodies(p)
    for i in reversed(range(1, n)):
        comp[i - 1] = _fence(_rigid_add(comp[i - 1], _rigid_to_parent(steps[i], comp[i])), one)
    h = [[None] * n for _ in range(n)]
    for i in range(n):
        f = _rigid_apply(comp[i], _subspace(model, i))
        h[i][i] = _add(_dot6(_subspace(model, i), f), p.armature[i])
        for j in reversed(range(i)):
            f = _fence(_force_to_parent(steps[j + 1], f), one)
            h[i][j] = h[j][i] = _dot6(_subspace(model, j), f)
    return h


def _general_from_rigid(body):
    """A rigid body (m, h, Ibar) as a general spatial inertia (A, B, C) =
    [[Ibar, h x], [(h x)^T, m 1]] (RBDA Ch. 2), A and C packed symmetric."""
    mass, h, ibar = body
    return ibar, _skew(h), (mass, mass, mass, 0.0, 0.0, 0.0)


def _general_apply(inertia, m):
    """I m = (A w + B v, B^T w + C v)."""
    (a, b, c), (w, v) = inertia, m
    return (
        _vadd(_rot(_sym_full(a), w), _rot(b, v)),
        _vadd(_rot_t(b, w), _rot(_sym_full(c), v)),
    )


def _general_out(step, inertia):
    """A general spatial inertia in child coordinates to parent coordinates, X^T I X
    (RBDA Table 2.2; it holds for articulated inertias too): rotate each block, then
    move the origin by p: A + N + N^T + K (p x)^T, B + K, C with K = (p x) C, N = (p x) B^T."""
    (r, p), (a, b, c) = step, inertia
    a, b, c = _sandwich(r, a), _matmul(_matmul(r, b), _transpose(r)), _sandwich(r, c)
    px = _skew(p)
    k, nn = _matmul(px, _sym_full(c)), _matmul(px, _transpose(b))
    kp = _sym_product(k, _transpose(px))
    a = tuple(_add(a[e], nn[i][j], nn[j][i], kp[e]) for e, (i, j) in enumerate(_SYM_INDEX))
    b = tuple(tuple(map(_add, rb, rk)) for rb, rk in zip(b, k, strict=True))
    return a, b, c


def _general_to_parent(steps, inertia):
    motion, placement = steps
    return _general_out(placement, _general_out(motion, inertia))


def _general_add(x, y):
    return _vadd(x[0], y[0]), tuple(map(_vadd, x[1], y[1])), _vadd(x[2], y[2])


def _articulate(inertia, u, ud):
    """I^a = I^A - U U^T / D (RBDA Sec. 7.3), with ud = U / D."""
    (a, b, c), (uw, uv), (dw, dv) = inertia, u, ud
    a = tuple(_sub(a[e], _mul(uw[i], dw[j])) for e, (i, j) in enumerate(_SYM_INDEX))
    b = tuple(tuple(_sub(b[i][j], _mul(uw[i], dv[j])) for j in range(3)) for i in range(3))
    c = tuple(_sub(c[e], _mul(uv[i], dv[j])) for e, (i, j) in enumerate(_SYM_INDEX))
    return a, b, c


def _aba_outward(model, steps, bodies, dq, one):
    """ABA pass 1 (RBDA Table 7.1): v_i = X_i v_{i-1} + S_i dq_i, c_i = v_i x S_i dq_i,
    I^A_i = I_i, p^A_i = v_i x* I_i v_i."""
    v, cs, ia, pa = ((0.0,) * 3, (0.0,) * 3), [], [], []
    for i in range(model.n):
        vj = _scale6(_subspace(model, i), dq[i])
        v = _vadd2(_motion_to_child(steps[i], v), vj)
        v, c, pai = _fence((v, _crm(v, vj), _crf(v, _rigid_apply(bodies[i], v))), one)
        cs.append(c)
        ia.append(_general_from_rigid(bodies[i]))
        pa.append(pai)
    return cs, ia, pa


def _aba_inward(model, p, steps, tau, cs, ia, pa, one):
    """ABA pass 2: U_i = I^A_i S_i, D_i = S_i^T U_i + armature_i, u_i = tau_i - S_i^T p^A_i;
    I^a_i = I^A_i - U_i U_i^T / D_i, p^a_i = p^A_i + I^a_i c_i + U_i u_i / D_i (Sec. 7.3)
    added to the parent's, I^A_{i-1} += X_i^T I^a_i X_i, p^A_{i-1} += X_i^T p^a_i."""
    us, dinv, uu = [None] * model.n, [None] * model.n, [None] * model.n
    for i in reversed(range(model.n)):
        s = _subspace(model, i)
        us[i] = _general_apply(ia[i], s)
        dinv[i] = 1.0 / _add(_dot6(s, us[i]), p.armature[i])
        uu[i] = _sub(tau[i], _dot6(s, pa[i]))
        if i == 0:
            break
        ud = _scale6(us[i], dinv[i])
        ia_a = _articulate(ia[i], us[i], ud)
        pa_a = _vadd2(_vadd2(pa[i], _general_apply(ia_a, cs[i])), _scale6(ud, uu[i]))
        ia[i - 1] = _general_add(ia[i - 1], _general_to_parent(steps[i], ia_a))
        pa[i - 1] = _vadd2(pa[i - 1], _force_to_parent(steps[i], pa_a))
        ia[i - 1], pa[i - 1] = _fence((ia[i - 1], pa[i - 1]), one)
    return us, dinv, uu


def aba_scalars(model: ChainModel, p: ChainParams, q, dq, tau) -> list:
    """ddq as n scalars (the per-scalar entry point of ``aba``, no custom JVP).
    ABA, RBDA Table 7.1; pass 3 outward from a_0 = -g: a'_i = X_i a_{i-1} + c_i,
    ddq_i = (u_i - U_i^T a'_i) / D_i, a_i = a'_i + S_i ddq_i."""
    one = _opaque_one(q[0])
    steps, bodies = _joint_steps(model, q), _rigid_bodies(p)
    cs, ia, pa = _aba_outward(model, steps, bodies, dq, one)
    us, dinv, uu = _aba_inward(model, p, steps, tau, cs, ia, pa, one)
    a = ((0.0,) * 3, tuple(-p.gravity[k] for k in range(3)))
    ddq = []
    for i in range(model.n):
        a = _vadd2(_motion_to_child(steps[i], a), cs[i])
        ddq.append(_mul(_sub(uu[i], _dot6(a, us[i])), dinv[i]))
        a = _fence(_vadd2(a, _scale6(_subspace(model, i), ddq[-1])), one)
    return ddq


def stack_scalars(xs, like):
    """Stack the scalars of a ``*_scalars`` answer into one array (folded Python floats
    become arrays of ``like``'s dtype)."""
    return jnp.stack([jnp.asarray(x, like.dtype) if isinstance(x, float) else x for x in xs])


def crba(model: ChainModel, p: ChainParams, q: Array) -> Array:
    """D(q), shape (n, n), with the armature on the diagonal (pinocchio.crba, symmetric)."""
    return jnp.stack([stack_scalars(row, q) for row in crba_scalars(model, p, q)])


def rnea(model: ChainModel, p: ChainParams, q: Array, dq: Array, ddq: Array) -> Array:
    """tau = D ddq + V dq + G, shape (n,) (pinocchio.rnea, armature included)."""
    return stack_scalars(rnea_scalars(model, p, q, dq, ddq), q)


def bias(model: ChainModel, p: ChainParams, q: Array, dq: Array) -> Array:
    """V(q, dq) dq + G(q), shape (n,): the RNEA with ddq = 0 (pinocchio.nonLinearEffects)."""
    return stack_scalars(rnea_scalars(model, p, q, dq, None), q)


def gravity(model: ChainModel, p: ChainParams, q: Array) -> Array:
    """G(q), shape (n,): the RNEA with dq = ddq = 0 (pinocchio.computeGeneralizedGravity)."""
    return stack_scalars(rnea_scalars(model, p, q, None, None), q)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0,))
def aba(model: ChainModel, p: ChainParams, q: Array, dq: Array, tau: Array) -> Array:
    """ddq = D^-1 (tau - V dq - G), shape (n,), by the ABA (pinocchio.aba, armature included).

    Differentiated as Pinocchio's computeABADerivatives does, through the RNEA: from
    rnea(p, q, dq, ddq) = tau, d ddq = D^-1 (d tau - d rnea|_ddq (dp, dq, d dq)). The
    reverse pass of the ABA itself would store and revisit every articulated inertia
    (and XLA:CPU compiles it to duplicated, slow code)."""
    return stack_scalars(aba_scalars(model, p, q, dq, tau), q)


@aba.defjvp
def _aba_jvp(model, primals, tangents):
    (p, q, dq, tau), (t_p, t_q, t_dq, t_tau) = primals, tangents
    ddq = aba(model, p, q, dq, tau)
    _, t_rnea = jax.jvp(lambda p, q, dq: rnea(model, p, q, dq, ddq), (p, q, dq), (t_p, t_q, t_dq))
    return ddq, spd_solve(crba(model, p, q), t_tau - t_rnea)


def forward_kinematics(model: ChainModel, q: Array) -> tuple[Array, Array]:
    """Poses in the base frame of the n link frames, then the flange: rotations
    (n + 1, 3, 3) and origins (n + 1, 3)."""
    poses = _poses(model, q)
    r, t = poses[-1]
    rf = model.flange_rotation
    poses.append(
        (_matmul(r, (rf[0:3], rf[3:6], rf[6:9])), _vadd(t, _rot(r, model.flange_translation)))
    )
    rot = jnp.stack([jnp.stack([stack_scalars(row, q) for row in r]) for r, _ in poses])
    return rot, jnp.stack([stack_scalars(t, q) for _, t in poses])


def _poses(model: ChainModel, q) -> list[tuple]:
    """Link frames in the base frame, (R, t) per link."""
    one = _opaque_one(q[0])
    r = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))
    t = (0.0, 0.0, 0.0)
    poses = []
    for motion, placement in _joint_steps(model, q):
        for sr, sp in (placement, motion):
            r, t = _matmul(r, sr), _vadd(t, _rot(r, sp))
        r, t = _fence((r, t), one)
        poses.append((r, t))
    return poses


def potential_energy(model: ChainModel, p: ChainParams, q: Array) -> Array:
    """P(q) = -sum_i m_i g . c_i (world centres of mass), shape ()."""
    g = [p.gravity[k] for k in range(3)]
    terms = []
    for i, (r, t) in enumerate(_poses(model, q)):
        c = _vadd(t, _rot(r, [p.com[i, k] for k in range(3)]))
        terms.append(_mul(-p.mass[i], _dot(g, c)))
    return jnp.asarray(_add(*terms), jnp.result_type(q[0]))


__all__ = (
    "aba",
    "aba_scalars",
    "bias",
    "crba",
    "crba_scalars",
    "forward_kinematics",
    "gravity",
    "potential_energy",
    "rnea",
    "rnea_scalars",
    "stack_scalars",
)
