"""Small dense linear algebra written as plain arithmetic.

Arm mass matrices are tiny (n <= ~7) and solved four times per RK4 step. On
CPU, ``jnp.linalg.solve`` lowers to a LAPACK call per solve (and a loop of
them under ``vmap``), which costs far more than the arithmetic and blocks
fusion; an unrolled factorisation is a handful of fused multiply-adds instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import fence, opaque_one
from jgsmc.jointvec import JV, like, total


def materialise(v, like_value):
    """v (a JV, an array or a tuple of them) computed once by XLA:CPU instead of in
    every loop that consumes it (``fastmath.fence``); the same values. NaN where
    ``like_value`` (a scalar of the same computation: its 1 is ``0 x + 1``) is
    not finite."""
    one = opaque_one(like_value)
    if isinstance(v, JV):
        return JV(fence(tuple(v), one))
    if isinstance(v, tuple):
        return tuple(materialise(x, like_value) for x in v)
    return fence((v,), one)[0]


def ldl(a) -> tuple[list[list[Array]], list[Array]]:
    """a = L diag(d) L^T for an SPD (n, n) matrix (an array, or nested tuples of
    scalars): (L's strictly lower entries as nested lists, the reciprocals 1/d).

    One division per pivot and no square root: XLA:CPU never copies a division
    into its consumers, so each one is a loop of its own (``fastmath.fence``),
    and the Cholesky's n square roots and n (n + 1) / 2 divisions were as many
    loops per solve; here the n reciprocals are, and the rest is multiply-adds."""
    n = len(a)
    low = [[None] * n for _ in range(n)]
    d, inv = [None] * n, [None] * n
    for j in range(n):
        # w[k] = L[j][k] d[k], shared by the pivot and the column below it.
        w = [low[j][k] * d[k] for k in range(j)]
        d[j] = a[j][j] - sum(w[k] * low[j][k] for k in range(j))
        inv[j] = 1.0 / d[j]
        for i in range(j + 1, n):
            low[i][j] = (a[i][j] - sum(low[i][k] * w[k] for k in range(j))) * inv[j]
    return low, inv


class _Adjugate(tuple):
    """The 2 x 2 inverse as (a11, a01, a00) and 1 / det: x = adj(a) b / det."""


def _factor(a):
    """What ``_substitute`` solves with: the adjugate for 2 x 2 (one division,
    the determinant's reciprocal), else ``ldl``."""
    if len(a) == 2:
        det = a[0][0] * a[1][1] - a[0][1] * a[1][0]
        return _Adjugate((a[1][1], a[0][1], a[0][0], 1.0 / det))
    return ldl(a)


@jax.custom_jvp
def spd_solve(a, b):
    """x with a x = b for SPD a (n, n).

    a: an array or nested tuples of scalars; b: (n,) or (n, m) array, a
    ``JV``, or a tuple of JVs (several right-hand sides, one factor); x has
    b's form. 2 x 2 in closed form (the adjugate over the determinant), larger
    by an LDL^T factorisation (``ldl``): one reciprocal per pivot, shared by
    every right-hand side, and multiply-adds.

    Differentiated as a linear solve, not through the factorisation: the
    tangent is a^-1 (db - da x) with the same factor, so reverse mode
    transposes the substitutions instead of the factorisation's divisions,
    and stores the factor instead of its intermediates."""
    return _solve_all(_factor(a), b)


@spd_solve.defjvp
def _spd_solve_jvp(primals, tangents):
    (a, b), (da, db) = primals, tangents
    factor = _factor(a)
    x = _solve_all(factor, b)
    if _many(b):
        dx = tuple(_substitute(factor, dbi - matvec(da, xi)) for dbi, xi in zip(db, x, strict=True))
        return x, dx
    return x, _substitute(factor, db - matvec(da, x))


def _many(b) -> bool:
    return isinstance(b, tuple) and not isinstance(b, JV)


def _solve_all(factor, b):
    return tuple(_substitute(factor, bi) for bi in b) if _many(b) else _substitute(factor, b)


def _substitute(factor, b):
    """x with a x = b, from ``_factor(a)``; x in b's form."""
    if isinstance(factor, _Adjugate):
        a11, a01, a00, inv_det = factor
        if not isinstance(b, JV):
            return jnp.stack([(a11 * b[0] - a01 * b[1]), (a00 * b[1] - a01 * b[0])]) * inv_det
        # Per scalar (the rollout): b and x fenced (linalg.materialise). Each entry of
        # x reads both of b's, and x feeds many loops (the next RK4 stage, the
        # integrands), which would each recompute b's cone (the law, the bias) and x's.
        b = materialise(b, inv_det)
        x = JV(((a11 * b[0] - a01 * b[1]) * inv_det, (a00 * b[1] - a01 * b[0]) * inv_det))
        return materialise(x, inv_det)
    low, inv = factor
    n = len(inv)
    y = [None] * n
    for i in range(n):  # L y = b (unit diagonal)
        y[i] = b[i] - sum(low[i][k] * y[k] for k in range(i))
    x = [None] * n
    for i in reversed(range(n)):  # L^T x = diag(1/d) y
        x[i] = y[i] * inv[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))
    return materialise(JV(x), inv[0]) if isinstance(b, JV) else jnp.stack(x)


def safe_sqrt(x: Array) -> Array:
    """sqrt(x) for x >= 0 whose derivative at 0 is 0 instead of inf (a plain sqrt's
    inf times a zero cotangent is NaN): the double where keeps sqrt off 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def max_eigenvalue_sym(a) -> Array:
    """Largest eigenvalue of a symmetric matrix (an array or nested tuples of
    scalars): closed form for 2 x 2, cyclic Jacobi sweeps above. Its derivative is
    finite at a repeated eigenvalue, where the true one is not defined.

    Jacobi for n <= JACOBI_MAX_N, not ``eigvalsh``: the LAPACK call that lowers to
    is a custom call, which keeps XLA:CPU from compiling the step loop around it
    as one function (jgsmc.xla_cpu; docs/performance.md#fused-step-loops, the
    3- and 4-link rows against the larger ones). Above, the sweeps' n^2
    rotations cost more compile time than the fused loop saves.

    Args:
      a: the (n, n) symmetric matrix.
    """
    if len(a) == 2:
        mean, half_gap = 0.5 * (a[0][0] + a[1][1]), 0.5 * (a[0][0] - a[1][1])
        return mean + safe_sqrt(half_gap**2 + a[0][1] ** 2)
    n = len(a)
    if n > JACOBI_MAX_N:
        return jnp.linalg.eigvalsh(like(a, None) if isinstance(a, tuple) else a)[-1]
    w = [[a[i][j] for j in range(n)] for i in range(n)]
    for _ in range(JACOBI_SWEEPS):
        for p in range(n - 1):
            for q in range(p + 1, n):
                _rotate(w, p, q)
    top = w[0][0]
    for i in range(1, n):
        top = jnp.maximum(top, w[i][i])
    return top


# Cyclic Jacobi converges quadratically once the off-diagonal is small; for n <= 4
# (JACOBI_MAX_N) six sweeps leave it below rounding on SPD matrices of condition up
# to 1e8 (tests/test_linalg.py checks the eigenvalue against eigvalsh to 1e-13 at
# each n it serves). Raising JACOBI_MAX_N needs that check at the new sizes.
JACOBI_SWEEPS = 6
JACOBI_MAX_N = 4


def _rotate(w, p: int, q: int) -> None:
    """One Jacobi rotation zeroing w[p][q] in place (Numerical Recipes' update,
    symmetric storage: both triangles kept)."""
    apq, diff = w[p][q], w[q][q] - w[p][p]
    # theta = diff / (2 apq) beyond 5e49 (or apq = 0): t = 1 / (2 theta) = apq / diff to
    # rounding, computed so; the general formula never sees that apq, whose derivative
    # through theta would be 0 x inf in reverse mode.
    small = (jnp.abs(apq) * 1e50 < jnp.abs(diff)) | (apq == 0)
    theta = diff / (2 * jnp.where(small, 1.0, apq))
    t = jnp.where(theta >= 0, 1.0, -1.0) / (jnp.abs(theta) + jnp.sqrt(theta * theta + 1.0))
    t = jnp.where(small, apq / jnp.where(diff == 0, 1.0, diff), t)
    c = 1.0 / jnp.sqrt(t * t + 1.0)
    s = t * c
    for r in range(len(w)):
        if r in (p, q):
            continue
        wrp, wrq = w[r][p], w[r][q]
        w[r][p] = w[p][r] = c * wrp - s * wrq
        w[r][q] = w[q][r] = s * wrp + c * wrq
    w[p][p] = w[p][p] - t * apq
    w[q][q] = w[q][q] + t * apq
    w[p][q] = w[q][p] = jnp.zeros_like(apq)


def matvec(a, x):
    """a @ x for a small (n, n) a and x (n,) or (n, m), as n fused multiply-adds
    (a dot would not fuse). With a nested tuple ``a`` and a ``JV`` x, the
    result is a JV."""
    if isinstance(x, JV):
        return JV(total(JV(a[i][j] * x[j] for j in range(len(x)))) for i in range(len(x)))
    column = (-1,) + (1,) * (x.ndim - 1)
    return sum(a[:, j].reshape(column) * x[j] for j in range(a.shape[-1]))
