"""jgsmc.linalg: the unrolled solve against LAPACK, values and both derivative modes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgsmc import linalg
from jgsmc.linalg import matvec, max_eigenvalue_sym, spd_solve


def spd(n: int, seed: int) -> jnp.ndarray:
    m = np.random.default_rng(seed).normal(size=(n, n))
    return jnp.asarray(m @ m.T + n * np.eye(n))


@pytest.mark.slow
@pytest.mark.parametrize("n, rhs", [(2, ()), (2, (3,)), (3, ()), (4, (2,))])
def test_spd_solve_matches_lapack_in_value_and_derivatives(n, rhs):
    a = spd(n, n)
    b = jnp.asarray(np.random.default_rng(7).normal(size=(n, *rhs)))
    np.testing.assert_allclose(spd_solve(a, b), jnp.linalg.solve(a, b), rtol=1e-13, atol=1e-15)
    # Derivatives in a (all n^2 entries, as a general matrix) and in b, both modes:
    # the custom JVP and its transpose against differentiating LAPACK's solve.
    for jac in (jax.jacfwd, jax.jacrev):
        ours = jac(spd_solve, argnums=(0, 1))(a, b)
        ref = jac(lambda a, b: jnp.linalg.solve(a, b), argnums=(0, 1))(a, b)
        for o, r in zip(ours, ref, strict=True):
            np.testing.assert_allclose(o, r, rtol=1e-11, atol=1e-14)


@pytest.mark.slow
def test_spd_solve_derivative_matches_finite_differences_along_a_symmetric_path():
    a, b = spd(2, 0), jnp.array([0.3, -1.2])
    da = jnp.array([[0.4, -0.1], [-0.1, 0.7]])  # symmetric, as a mass matrix's change is
    f = lambda s: spd_solve(a + s * da, b)  # noqa: E731
    h = 1e-6
    fd = (f(h) - f(-h)) / (2 * h)
    np.testing.assert_allclose(jax.jvp(f, (0.0,), (1.0,))[1], fd, rtol=1e-8)


@pytest.mark.slow
def test_matvec_is_the_matrix_product():
    a, x = spd(3, 1), jnp.array([1.0, -2.0, 0.5])
    np.testing.assert_allclose(matvec(a, x), a @ x, rtol=1e-14)
    xs = jnp.stack([x, 2.0 * x + 1.0], axis=-1)  # (n, m): the solve's matrix right-hand side
    np.testing.assert_allclose(matvec(a, xs), a @ xs, rtol=1e-14)


def _spd(rng, n, cond):
    q, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return (q * np.geomspace(1.0, cond, n)) @ q.T


@pytest.mark.parametrize("n", range(3, linalg.JACOBI_MAX_N + 1))
@pytest.mark.slow
def test_largest_eigenvalue_by_jacobi_matches_lapack_with_its_derivative(n):
    # Every size the sweeps serve (above JACOBI_MAX_N the law calls eigvalsh), so
    # the sweep count is checked where it is tightest, at the largest.
    rng = np.random.default_rng(n)
    conds = (1.0 + 1e-3, 10.0, 1e4, 1e8)
    mats = np.stack([_spd(rng, n, cond) * rng.uniform(0.1, 10.0) for cond in conds])
    # All four at once, op by op (vmap, not jit: XLA compiles the sweeps' gradient
    # slowly); the values equal one matrix at a time bitwise.
    tops = np.asarray(jax.vmap(max_eigenvalue_sym)(jnp.asarray(mats)))
    grads = np.asarray(jax.vmap(jax.grad(max_eigenvalue_sym))(jnp.asarray(mats)))
    for cond, a, got, g in zip(conds, mats, tops, grads, strict=True):
        want = np.linalg.eigvalsh(a)[-1]
        assert abs(got - want) <= 1e-13 * want, (cond, got, want)
        rows = tuple(tuple(jnp.asarray(a[i, j]) for j in range(n)) for i in range(n))
        assert float(max_eigenvalue_sym(rows)) == got  # nested scalars: the same arithmetic
        # d lambda_max / dA = v v^T for a simple top eigenvalue.
        w, v = np.linalg.eigh(a)
        if w[-1] - w[-2] > 1e-6 * w[-1]:
            sym = 0.5 * (g + g.T)
            np.testing.assert_allclose(sym, np.outer(v[:, -1], v[:, -1]), atol=1e-9)


@pytest.mark.slow
def test_largest_eigenvalue_is_differentiable_where_it_repeats():
    for a in (np.eye(4), np.diag([3.0, 3.0, 1.0]), np.diag([2.0, 5.0, 5.0, 1.0])):
        g = np.asarray(jax.grad(lambda m: max_eigenvalue_sym(m))(jnp.asarray(a)))
        assert np.all(np.isfinite(g)) and abs(np.trace(g) - 1.0) < 1e-12
        assert float(max_eigenvalue_sym(jnp.asarray(a))) == a.max()
