"""jgsmc.fastmath: ulp accuracy against NumPy, the far range, both branches, the
custom JVP against the analytic and finite-difference derivatives, and the
compiled CPU code being free of scalar sin/cos calls."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgsmc import fastmath as fm

DTYPES = [np.float64, np.float32]
poly = jax.jit(fm.sincos_poly)


def ulps(a, b) -> np.ndarray:
    """Distance between a and b in representable numbers (0 and -0 coincide)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype
    bits = np.int64 if a.dtype == np.float64 else np.int32
    lo = np.iinfo(bits).min

    def key(v):
        i = v.view(bits).astype(np.int64)
        return np.where(i < 0, lo - i, i)

    return np.abs(key(a) - key(b))


def reference(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """NumPy's sin and cos; for float32 computed in float64 and rounded, i.e. the
    correctly rounded value (NumPy's own float32 sin is up to 1 ulp off it)."""
    x64 = x.astype(np.float64)
    return np.sin(x64).astype(x.dtype), np.cos(x64).astype(x.dtype)


def max_ulps(x: np.ndarray) -> tuple[int, int]:
    s, c = poly(jnp.asarray(x))
    rs, rc = reference(x)
    return int(ulps(s, rs).max()), int(ulps(c, rc).max())


def near_multiples_of_pi_over_2(dtype) -> np.ndarray:
    """The floats nearest k pi/2 for |k pi/2| <= LIMIT, and two neighbours each."""
    k = np.arange(-6366, 6367).astype(np.longdouble)
    pio2 = np.longdouble(np.pi) / 2 + np.longdouble(6.123233995736766e-17) / 2
    m = (k * pio2).astype(dtype)
    m = m[m != 0]  # k = 0's neighbours are subnormal, flushed to zero on CPU
    up, down = np.nextafter(m, dtype(np.inf)), np.nextafter(m, dtype(-np.inf))
    return np.concatenate([m, up, down])


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.slow
def test_within_one_ulp_on_a_dense_grid_up_to_the_limit(dtype):
    rng = np.random.default_rng(0)
    x = np.concatenate(
        [
            np.linspace(-fm.LIMIT, fm.LIMIT, 1_000_001),
            rng.uniform(-fm.LIMIT, fm.LIMIT, 1_000_000),
            rng.uniform(-4.0, 4.0, 500_000),
        ]
    ).astype(dtype)
    assert max_ulps(x) == (1, 1)  # 0 would mean the grid is too kind


@pytest.mark.slow
def test_float32_within_two_ulps_of_numpys_own_float32():
    x = np.random.default_rng(1).uniform(-fm.LIMIT, fm.LIMIT, 1_000_000).astype(np.float32)
    s, c = poly(jnp.asarray(x))
    assert max(ulps(s, np.sin(x)).max(), ulps(c, np.cos(x)).max()) <= 2


@pytest.mark.parametrize("dtype", DTYPES)
def test_within_one_ulp_next_to_multiples_of_pi_over_2(dtype):
    # Here sin or cos is ~|x - k pi/2|: any lost digit of the reduction shows as
    # many ulps (Cephes's three-part pi/4 leaves 1e5 ulps of cos at 45.55).
    x = near_multiples_of_pi_over_2(dtype)
    assert max(max_ulps(x)) <= 1
    # The closest ones (the hardest cases of the range) are in the set:
    worst = {np.float64: (45.553093477052, 2.0**-60), np.float32: (252.89820861816406, 2.0**-27)}
    point, size = worst[dtype]
    assert dtype(point) in x and abs(np.cos(np.float64(dtype(point)))) < size


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.slow
def test_tiny_arguments_and_signed_zero(dtype):
    tiny = np.finfo(dtype).smallest_normal
    x = np.array([tiny, 3 * tiny, 1e-30, 2.0**-30, 1e-5], dtype)
    x = np.concatenate([x, -x])
    s, c = poly(jnp.asarray(x))
    rs, rc = reference(x)
    assert ulps(s, rs).max() <= 1 and ulps(c, rc).max() == 0
    np.testing.assert_array_equal(np.asarray(s)[:4], x[:4])  # sin x = x below 2**-27
    s0, c0 = poly(jnp.asarray(np.array([-0.0, 0.0], dtype)))
    assert np.signbit(np.asarray(s0)).tolist() == [True, False]
    np.testing.assert_array_equal(c0, [1.0, 1.0])


@pytest.mark.parametrize("dtype, top", [(np.float64, 45), (np.float32, 16)])
@pytest.mark.slow
def test_error_below_an_ulp_of_x_beyond_the_limit(dtype, top):
    rng = np.random.default_rng(2)
    x = 2.0 ** rng.uniform(np.log2(fm.LIMIT), top + 1, 200_000)
    x = (x * rng.choice([-1.0, 1.0], x.size)).astype(dtype)
    s, c = poly(jnp.asarray(x))
    x64 = x.astype(np.float64)
    ulp_x = np.spacing(np.abs(x)).astype(np.float64)
    for ours, ref in [(s, np.sin(x64)), (c, np.cos(x64))]:
        assert (np.abs(np.asarray(ours, np.float64) - ref) / ulp_x).max() < 1.0


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.slow
def test_nan_beyond_the_domain_and_for_nan_and_inf(dtype):
    d = fm.DOMAIN[np.dtype(dtype).name]
    x = np.array(
        [d, -d, np.nextafter(dtype(d), dtype(np.inf)), 1e30, -1e30, np.inf, -np.inf, np.nan], dtype
    )
    s, c = map(np.asarray, poly(jnp.asarray(x)))
    assert np.isfinite(s[:2]).all() and np.isfinite(c[:2]).all()  # the domain is closed
    assert np.isnan(s[2:]).all() and np.isnan(c[2:]).all()
    # The XLA branch is NumPy's: finite values for finite x, nan for nan/inf.
    sx, cx = map(np.asarray, jax.jit(fm.sincos_xla)(jnp.asarray(x)))
    np.testing.assert_array_equal(np.isnan(sx), ~np.isfinite(x))
    np.testing.assert_allclose(sx[:5], np.sin(x[:5].astype(np.float64)), atol=1e-6)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.slow
def test_branches_on_cpu(dtype):
    x = jnp.asarray(np.random.default_rng(3).uniform(-100, 100, 10_001).astype(dtype))
    sx, cx = jax.jit(fm.sincos_xla)(x)
    np.testing.assert_array_equal(sx, jnp.sin(x))
    np.testing.assert_array_equal(cx, jnp.cos(x))
    s, c = jax.jit(fm.sincos)(x)  # CPU: the polynomial, bit for bit
    sp, cp = poly(x)
    np.testing.assert_array_equal(s, sp)
    np.testing.assert_array_equal(c, cp)
    np.testing.assert_array_equal(jax.jit(fm.sin)(x), sp)
    np.testing.assert_array_equal(jax.jit(fm.cos)(x), cp)
    assert max(ulps(s, sx).max(), ulps(c, cx).max()) == 1  # not secretly the same


@pytest.mark.slow
def test_dtypes_kept_and_promoted():
    sincos = jax.jit(fm.sincos)
    for dtype in (jnp.float16, jnp.bfloat16, jnp.float32, jnp.float64):
        s, c = sincos(jnp.asarray([0.5, 2.0], dtype))
        assert s.dtype == c.dtype == dtype
        np.testing.assert_allclose(np.asarray(s, np.float64), np.sin([0.5, 2.0]), rtol=1e-2)
        np.testing.assert_allclose(np.asarray(c, np.float64), np.cos([0.5, 2.0]), rtol=1e-2)
    assert fm.sin(3).dtype == jnp.float64  # integers promote as in jnp.sin
    assert float(fm.sin(3)) == pytest.approx(np.sin(3.0), rel=1e-15)
    with pytest.raises(TypeError, match="real-only"):
        fm.sincos(jnp.asarray([1j]))


@pytest.mark.parametrize("f", [fm.sincos, fm.sincos_poly, fm.sincos_xla])
@pytest.mark.slow
def test_jvp_is_the_analytic_derivative_and_matches_finite_differences(f):
    x = jnp.asarray(np.random.default_rng(4).uniform(-20, 20, 101))
    t = jnp.asarray(np.random.default_rng(5).normal(size=101))
    (s, c), (ds, dc) = jax.jvp(f, (x,), (t,))
    np.testing.assert_array_equal(ds, c * t)  # from the same evaluation
    np.testing.assert_array_equal(dc, -s * t)
    assert max(ulps(c, np.cos(x)).max(), ulps(s, np.sin(x)).max()) <= 1
    h = 1e-6
    (sp, cp), (sm, cm) = f(x + h * t), f(x - h * t)
    np.testing.assert_allclose(ds, (sp - sm) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(dc, (cp - cm) / (2 * h), atol=1e-8)


@pytest.mark.slow
def test_higher_derivatives_vmap_jacfwd_jacrev():
    x = jnp.linspace(-9.0, 9.0, 37)
    g = jax.grad

    @jax.jit  # one compile instead of hundreds of eager op dispatches
    def derivatives(x):
        orders = [g(fm.sin), g(g(fm.sin)), g(g(g(fm.sin))), g(g(g(g(fm.cos))))]
        hess = jax.hessian(lambda v: jnp.sum(fm.sin(v) * fm.cos(v)))(x[:5])  # sum sin(2v)/2
        grad32 = g(lambda v: jnp.sum(fm.cos(v)))(x.astype(jnp.float32))
        jacs = [jax.jacfwd(fm.sincos)(x), jax.jacrev(fm.sincos)(x)]
        return [jax.vmap(d)(x) for d in orders], hess, grad32, jacs

    (d1, d2, d3, d4), hess, grad32, jacs = derivatives(x)
    for got, want in [(d1, np.cos(x)), (d2, -np.sin(x)), (d3, -np.cos(x)), (d4, np.cos(x))]:
        np.testing.assert_allclose(got, want, rtol=0, atol=3e-16)
    for j in jacs:
        np.testing.assert_allclose(j[0], np.diag(np.cos(x)), rtol=0, atol=3e-16)
        np.testing.assert_allclose(j[1], np.diag(-np.sin(x)), rtol=0, atol=3e-16)
    np.testing.assert_allclose(hess, np.diag(-2 * np.sin(2 * x[:5])), atol=1e-15)
    assert grad32.dtype == jnp.float32
    np.testing.assert_allclose(grad32, -np.sin(x), atol=1e-6)


def hlo_ops(f, x) -> list[str]:
    """The ops of f's optimised CPU HLO (fusion bodies included)."""
    text = jax.jit(jax.vmap(f)).lower(x).compile().as_text()
    return re.findall(r"=\s*\S+\s+([a-z][\w\-]*)\(", text)


@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.slow
def test_compiled_cpu_code_has_no_scalar_sin_or_cos(dtype):
    x = jnp.ones(4096, dtype)
    for f in (fm.sincos, fm.sincos_poly):
        ops = hlo_ops(f, x)
        assert {"sine", "cosine", "custom-call", "call", "conditional"}.isdisjoint(ops)
        assert ops.count("multiply") >= 20  # it is the polynomial
    ops = hlo_ops(fm.sincos_xla, x)
    assert ops.count("sine") == 1 and ops.count("cosine") == 1


def test_other_platforms_lower_to_xla_sin_and_cos():
    # platform_dependent picks at lowering; no GPU is needed to lower for one.
    x = jnp.ones(8)

    def text(platforms):
        return jax.jit(fm.sincos).trace(x).lower(lowering_platforms=platforms).as_text()

    for platform in ("cuda", "rocm", "tpu"):
        t = text((platform,))
        assert "stablehlo.sine" in t and "stablehlo.cosine" in t
        assert t.count("stablehlo.multiply") == 0
    t = text(("cpu",))
    assert "stablehlo.sine" not in t and "stablehlo.cosine" not in t
    assert t.count("stablehlo.multiply") >= 20


@pytest.mark.slow
def test_a_fence_keeps_a_shared_value_out_of_its_consumers_loops():
    # Two carried values both consume one cheap polynomial: XLA copies it into
    # both loops unless it is fenced; fenced it is computed once, and unchanged.
    from jgsmc.hlo import loop_body_ops

    def run(fenced):
        def step(carry, _):
            a, b = carry
            s = b
            for c in (0.6, 0.5, 0.4, 0.3, 0.2, 0.1):
                s = s * a + c
            if fenced:
                (s,) = fm.fence((s,), fm.opaque_one(a))
            # Consumers that multiply: XLA rewrites (s / one) / y as s / (one y),
            # which would dissolve the fence (a limit that fastmath.fence states).
            return (s * (a + 2.0), s * (b + 3.0)), None

        f = jax.jit(lambda a, b: jax.lax.scan(step, (a, b), None, length=4)[0])
        x = (jnp.linspace(0.1, 1.0, 16), jnp.linspace(1.0, 2.0, 16))
        ops = loop_body_ops(f.lower(*x).compile().as_text())
        return f(*x), ops["multiply"]

    (plain, copies), (fenced, once) = run(False), run(True)
    # Unfenced the 6 multiplies are in both loops (6 + 1 each); fenced in one only
    # (6 + 1 for the opaque 1's 0 x, and 1 per consumer).
    assert copies >= 14 and once <= 9, (copies, once)
    for p, f in zip(plain, fenced, strict=True):
        np.testing.assert_array_equal(p, f)
    np.testing.assert_array_equal(fm.fence((jnp.array([0.5]),), fm.opaque_one(jnp.nan))[0], np.nan)


@pytest.mark.slow
def test_fence_tangents_leaves_values_and_derivatives_and_fences_only_the_tangents():
    # The values pass through with no division (nothing added to a forward pass);
    # the tangent, and so reverse mode's cotangent, is divided by the opaque 1
    # once; derivatives are unchanged; integer leaves pass through.
    def f(x, fenced):
        y = x * x + 1.0
        if fenced:
            y, k = fm.fence_tangents((y, jnp.arange(3)))
            assert k.dtype == jnp.arange(3).dtype
        return jnp.sum(y * x + y)

    x = jnp.linspace(-1.0, 2.0, 8)
    np.testing.assert_array_equal(f(x, True), f(x, False))
    g_plain, g_fenced = (jax.grad(f)(x, fen) for fen in (False, True))
    np.testing.assert_allclose(g_fenced, g_plain, rtol=1e-15)
    _, t_fenced = jax.jvp(lambda z: f(z, True), (x,), (jnp.ones_like(x),))
    _, t_plain = jax.jvp(lambda z: f(z, False), (x,), (jnp.ones_like(x),))
    np.testing.assert_allclose(t_fenced, t_plain, rtol=1e-15)

    def divides(fn):
        hlo = jax.jit(fn).lower(x).as_text()
        return len(re.findall(r"stablehlo\.divide", hlo))

    assert divides(lambda z: f(z, True)) == divides(lambda z: f(z, False)) == 0
    assert divides(jax.grad(lambda z: f(z, True))) == 1
    assert divides(jax.grad(lambda z: f(z, False))) == 0
    assert fm.fence_tangents(jnp.arange(3)).dtype == jnp.arange(3).dtype
