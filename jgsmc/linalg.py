"""Small dense linear algebra written as plain arithmetic.

Arm mass matrices are tiny (n <= ~7) and solved four times per RK4 step. On
CPU, ``jnp.linalg.solve`` lowers to a LAPACK call per solve (and a loop of
them under ``vmap``), which costs far more than the arithmetic and blocks
fusion; an unrolled Cholesky is a handful of fused multiply-adds instead.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.jointvec import JV, like, total


def cholesky(a) -> list[list[Array]]:
    """Lower Cholesky factor of an SPD (n, n) matrix (an array, or nested tuples
    of scalars), as nested lists of scalars."""
    n = len(a)
    low = [[None] * n for _ in range(n)]
    for j in range(n):
        diag = a[j][j] - sum(low[j][k] ** 2 for k in range(j))
        low[j][j] = jnp.sqrt(diag)
        for i in range(j + 1, n):
            low[i][j] = (a[i][j] - sum(low[i][k] * low[j][k] for k in range(j))) / low[j][j]
    return low


@jax.custom_jvp
def spd_solve(a, b):
    """x with a x = b for SPD a (n, n).

    a: an array or nested tuples of scalars; b: (n,) or (n, m) array, a
    ``JV``, or a tuple of JVs (several right-hand sides, one factor); x has
    b's form.

    Differentiated as a linear solve, not through the factorisation: the
    tangent is a^-1 (db - da x) with the same factor, so reverse mode
    transposes two triangular substitutions instead of the Cholesky's square
    roots and divisions, and stores the factor instead of its intermediates."""
    return _solve_all(cholesky(a), b)


@spd_solve.defjvp
def _spd_solve_jvp(primals, tangents):
    (a, b), (da, db) = primals, tangents
    low = cholesky(a)
    x = _solve_all(low, b)
    if _many(b):
        dx = tuple(_substitute(low, dbi - matvec(da, xi)) for dbi, xi in zip(db, x, strict=True))
        return x, dx
    return x, _substitute(low, db - matvec(da, x))


def _many(b) -> bool:
    return isinstance(b, tuple) and not isinstance(b, JV)


def _solve_all(low, b):
    return tuple(_substitute(low, bi) for bi in b) if _many(b) else _substitute(low, b)


def _substitute(low: list[list[Array]], b):
    """x with L L^T x = b, from the factor of ``cholesky``; x in b's form."""
    n = len(low)
    y = [None] * n
    for i in range(n):  # forward substitution, L y = b
        y[i] = (b[i] - sum(low[i][k] * y[k] for k in range(i))) / low[i][i]
    x = [None] * n
    for i in reversed(range(n)):  # back substitution, L^T x = y
        x[i] = (y[i] - sum(low[k][i] * x[k] for k in range(i + 1, n))) / low[i][i]
    return JV(x) if isinstance(b, JV) else jnp.stack(x)


def safe_sqrt(x: Array) -> Array:
    """sqrt(x) for x >= 0 whose derivative at 0 is 0 instead of inf (a plain sqrt's
    inf times a zero cotangent is NaN): the double where keeps sqrt off 0."""
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, 1.0)), 0.0)


def max_eigenvalue_sym(a) -> Array:
    """Largest eigenvalue of a symmetric matrix (closed form for 2 x 2; its derivative
    is finite at a repeated eigenvalue, where the true one is not defined)."""
    if len(a) == 2:
        mean, half_gap = 0.5 * (a[0][0] + a[1][1]), 0.5 * (a[0][0] - a[1][1])
        return mean + safe_sqrt(half_gap**2 + a[0][1] ** 2)
    return jnp.linalg.eigvalsh(like(a, None) if isinstance(a, tuple) else a)[-1]


def matvec(a, x):
    """a @ x for a small (n, n) a and x (n,) or (n, m), as n fused multiply-adds
    (a dot would not fuse). With a nested tuple ``a`` and a ``JV`` x, the
    result is a JV."""
    if isinstance(x, JV):
        return JV(total(JV(a[i][j] * x[j] for j in range(len(x)))) for i in range(len(x)))
    column = (-1,) + (1,) * (x.ndim - 1)
    return sum(a[:, j].reshape(column) * x[j] for j in range(a.shape[-1]))
