"""Vectorisable sine and cosine for the CPU hot path.

XLA:CPU lowers ``sin`` and ``cos`` to one scalar libm call per element (the
LLVM vector intrinsic is scalarised), and the fused loop around the call
cannot use SIMD either. Written as multiplies, adds, ``floor`` and ``where``
only, the same functions fuse with their neighbours and run at vector width
(docs/performance.md#sin-and-cos-on-the-cpu, ``benchmarks/fastmath.py``).

The method is the classical one: Cody and Waite's reduction, then Cephes's
minimax polynomials written the way fdlibm evaluates them.

1. ``j = nearest integer to x 2/pi`` and ``y = x - j pi/2``, with pi/2 split
   into parts whose products with ``j`` are exact, so that ``y`` keeps its
   relative accuracy when ``x`` is the float nearest a multiple of pi/2
   (``|y|`` goes down to 2**-60.5 in float64 and 2**-27.8 in float32 for
   ``|x| <= LIMIT``, which sets how many parts are needed). The rounding
   errors of the later subtractions are kept in a tail ``lo``.
2. ``sin`` and ``cos`` of ``y + lo`` on [-pi/4, pi/4] by polynomials in y**2.
3. The quadrant ``j mod 4`` swaps and negates them.

Accuracy on CPU for ``|x| <= LIMIT``: at most 1 ulp from NumPy in float64,
and from the correctly rounded value in float32 (tests/test_fastmath.py).
For ``LIMIT < |x| <= DOMAIN`` the reduction is no longer exact and the error
grows with ``|x|``, but its absolute value stays below one ulp of ``x`` (the
uncertainty that rounding x to a float already puts on sin x). Beyond
``DOMAIN`` and for nan/inf the
result is nan. Subnormal inputs and results are flushed to zero, as all
XLA:CPU arithmetic is. For NumPy's values at any ``|x|`` use ``sincos_xla``.

There is deliberately no ``where(in_range, poly, jnp.sin(x))`` fallback:
``where`` evaluates both operands for every element, so that costs the full
scalar ``sin`` and ``cos`` on top of the polynomial, slower than ``jnp.sin`` +
``jnp.cos`` alone (docs/performance.md#design-notes).

``sincos`` is the polynomial on CPU and XLA's own functions elsewhere (GPUs
and TPUs have fast native ones), chosen at lowering by
``jax.lax.platform_dependent``; ``sincos_poly`` and ``sincos_xla`` are the
two branches, on any platform. All have the analytic JVP (d sin = cos dx,
d cos = -sin dx, from the same evaluation), itself differentiable, so
``jvp``, ``grad``, ``jacfwd`` and ``jacrev`` work to any order.

Cost under jit: the polynomial path ends in a fusion fence (``fence``):
XLA:CPU computes sin x and cos x once each, in one loop per output that is
used (each loop evaluates the reduction and both polynomials), and its
consumers read them. Unfenced, XLA deems the multiplies and adds cheap and
copies the whole evaluation into every loop that consumes it, several copies
per angle and most of a batched GSMC step's work (docs/performance.md#design-notes,
the op census of ``benchmarks/kernels.py``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array

LIMIT = 1e4
"""``|x|`` up to which the polynomial path is accurate to 1 ulp (both dtypes)."""

DOMAIN = {"float64": 2.0**46, "float32": 2.0**17}
"""``|x|`` beyond which the polynomial path returns nan, per computing dtype."""


class _Consts(NamedTuple):
    """Reduction and polynomial constants of one floating-point format."""

    two_over_pi: float
    pio2: tuple[float, ...]  # pi/2 = sum(pio2) to 2**-141 (float64), 2**-78 (float32)
    exact: int  # how many leading subtractions cannot round for |x| <= LIMIT
    sin: tuple[float, ...]  # sin y = y + y z P(z), z = y**2, highest power first
    cos: tuple[float, ...]  # cos y = 1 - z/2 + z**2 Q(z)
    domain: float


# float64: |j| <= 1e4 * 2/pi < 6367 < 2**13, so the first two parts carry
# 53 - 13 = 40 bits and each j * part is exact; the last is the double nearest
# the rest. The error of y + lo is ~2**-122 against |y| >= 2**-60.5.
# Polynomials: Cephes sin.c (relative error ~2**-53 on [-pi/4, pi/4]).
_F64 = _Consts(
    two_over_pi=0.6366197723675814,
    pio2=(
        float.fromhex("0x1.921fb54442000p+0"),
        float.fromhex("0x1.a308d3131a000p-41"),
        float.fromhex("-0x1.d747f23e32ed7p-83"),
    ),
    exact=1,
    sin=(
        1.58962301576546568060e-10,
        -2.50507477628578072866e-8,
        2.75573136213857245213e-6,
        -1.98412698295895385996e-4,
        8.33333333332211858878e-3,
        -1.66666666666666307295e-1,
    ),
    cos=(
        -1.13585365213876817300e-11,
        2.08757008419747316778e-9,
        -2.75573141792967388112e-7,
        2.48015872888517045348e-5,
        -1.38888888888730564116e-3,
        4.16666666666665929218e-2,
    ),
    domain=DOMAIN["float64"],
)

# float32: 24 - 13 = 11-bit parts, so five (four exact, the last the float
# nearest the rest) for an error of ~2**-64 against |y| >= 2**-27.8.
# Polynomials: Cephes sinf.c / cosf.c, three terms each (~2**-24 relative).
_F32 = _Consts(
    two_over_pi=0.6366197466850281,
    pio2=(
        float.fromhex("0x1.92p+0"),
        float.fromhex("0x1.fb4p-12"),
        float.fromhex("0x1.444p-24"),
        float.fromhex("0x1.68cp-39"),
        float.fromhex("0x1.1a6264p-54"),
    ),
    exact=2,
    sin=(-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1),
    cos=(2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2),
    domain=DOMAIN["float32"],
)


def _horner(z: Array, coefs: tuple[float, ...]) -> Array:
    """The polynomial with these coefficients (highest power first) at z."""
    acc = jnp.full_like(z, coefs[0])
    for c in coefs[1:]:
        acc = acc * z + c
    return acc


def _reduce(x: Array, k: _Consts) -> tuple[Array, Array, Array]:
    """(j, y, lo) with x = j pi/2 + y + lo, j integral, |y| <= ~pi/4, |lo| << |y|.

    Each subtraction is exact while the running remainder is small, which is
    what matters near multiples of pi/2; past the first ``k.exact`` ones it
    rounds otherwise, and Fast2Sum moves that error into ``lo`` instead of
    losing up to half an ulp of y per step. ``floor(. + 0.5)`` gives +0.0 for
    x = -0.0 (``round`` gives -0.0, and -0.0 - -0.0 would make sin(-0.0) +0.0).
    """
    j = jnp.floor(x * k.two_over_pi + 0.5)
    y = x
    for part in k.pio2[: k.exact]:
        y = y - j * part
    lo = jnp.zeros_like(y)
    for part in k.pio2[k.exact : -1]:
        p = j * part
        h = y - p
        lo = lo + ((y - h) - p)  # exact: h is exact or |y| >= |p|
        y = h
    return j, y, lo - j * k.pio2[-1]  # the last product is below half an ulp of y


def _kernels(y: Array, lo: Array, k: _Consts) -> tuple[Array, Array]:
    """sin and cos of y + lo on [-pi/4, pi/4], as fdlibm's __kernel_sin/cos:
    lo enters to first order, and cos's 1 - z/2 carries its own rounding error
    (without that, 26% of cosines on [0, pi/4] are 1 ulp off instead of 4%)."""
    z = y * y
    v = z * y
    s = y - ((z * (0.5 * lo - v * _horner(z, k.sin[:-1])) - lo) - v * k.sin[-1])
    hz = 0.5 * z
    w = 1.0 - hz
    c = w + (((1.0 - w) - hz) + (z * z * _horner(z, k.cos) - y * lo))
    return s, c


def opaque_one(x: Array) -> Array:
    """An exact 1 of x's shape that XLA cannot constant-fold: ``0 x + 1`` (XLA
    does not simplify ``0 x`` for floats, which is nan for non-finite x, unless
    fast-math is switched on). NaN where x is not finite."""
    return 0.0 * x + 1.0


@jax.custom_jvp
def fence(xs, one: Array):
    """The arrays ``xs`` (a tuple), each materialised once by XLA:CPU.

    XLA fuses every op it deems cheap (add, multiply, select, ...) into each of
    its consumers, copying it, and never copies a division: ``x / one`` with an
    exact 1 it cannot see through (``opaque_one``) is computed in one loop that
    its consumers read. The value is x itself (a division by 1 is exact); where
    ``one`` is nan (``opaque_one`` of a non-finite value) it is nan. Costs one
    division per element and a memory round trip; pays wherever a value feeds
    several loops (a divide, a square root, a carried state) that would each
    recompute it. A consumer that divides the fenced value dissolves the fence
    (XLA rewrites (x / one) / y as x / (one y)); one that multiplies keeps it.
    """
    return tuple(x / one for x in xs)


@fence.defjvp
def _fence_jvp(primals, tangents):
    # The tangents fenced alike (forward mode keeps the same loops); ``one`` is 1.
    (xs, one), (dxs, _) = primals, tangents
    return fence(xs, one), fence(dxs, one)


def fence_tangents(tree):
    """``tree`` unchanged, with the tangents of its inexact leaves fenced (``fence``).

    The values cost nothing extra: no division, no loop. Their tangents, and so
    in reverse mode their cotangents (the transpose of a fence is a fence), are
    each computed in one loop that its consumers read. A value with several
    consumers has for cotangent a sum over all of them, which XLA:CPU would
    otherwise copy into every loop that reads it; through a chain of such
    values (RK4's stages, where each stage's state feeds the field and the
    next stage) the copies multiply.

    Args:
        tree: a pytree of arrays (tracers included); integer and boolean leaves
            pass through.

    Returns:
        ``tree``, the same values.
    """
    leaves, treedef = jax.tree.flatten(tree)
    idx = [i for i, a in enumerate(leaves) if jnp.issubdtype(jnp.result_type(a), jnp.inexact)]
    if not idx:
        return tree
    fenced = _fence_tangents(tuple(leaves[i] for i in idx), opaque_one(leaves[idx[0]]))
    for i, a in zip(idx, fenced, strict=True):
        leaves[i] = a
    return treedef.unflatten(leaves)


@jax.custom_jvp
def _fence_tangents(xs, one: Array):
    return tuple(xs)


@_fence_tangents.defjvp
def _fence_tangents_jvp(primals, tangents):
    (xs, one), (dxs, _) = primals, tangents
    return _fence_tangents(xs, one), fence(tuple(dxs), one)


def _poly_impl(x: Array) -> tuple[Array, Array]:
    """sin x and cos x by the reduction and polynomials, nan beyond the domain."""
    dtype = np.dtype(np.float64 if x.dtype == np.float64 else np.float32)
    k = _F64 if dtype == np.float64 else _F32
    xc = x.astype(dtype)  # float16 and bfloat16 are computed in float32
    j, y, lo = _reduce(xc, k)
    s, c = _kernels(y, lo, k)
    # Quadrant j mod 4: sin x = s, c, -s, -c and cos x = c, -s, -c, s. Its bits
    # from floats (j is integral; halving and floor are exact): no conversion to
    # an integer vector, which would add its own loops to a batched GSMC step
    # (docs/performance.md#design-notes).
    half = jnp.floor(0.5 * j)
    swap = j != 2.0 * half  # bit 0 of j
    neg_sin = half != 2.0 * jnp.floor(0.5 * half)  # bit 1
    neg_cos = neg_sin != swap  # bit 1 of j + 1
    sin_x = jnp.where(swap, c, s)
    cos_x = jnp.where(swap, s, c)
    sin_x = jnp.where(neg_sin, -sin_x, sin_x)
    cos_x = jnp.where(neg_cos, -cos_x, cos_x)
    # One mask for |x| > domain (no digit left) and nan/inf (|nan| <= d is false).
    ok = jnp.abs(xc) <= k.domain
    # The nan comes from x (one * nan), not a broadcast constant: under reverse
    # mode JAX hoists a constant out of the step loop once per use, and XLA then
    # sees every sincos of the same angle reading a different loop input and
    # evaluates each apart in the gradient's forward loop
    # (docs/performance.md#design-notes, benchmarks/kernels.py --gradient).
    one = opaque_one(xc)
    nan = one * np.nan
    sin_x = jnp.where(ok, sin_x, nan)
    cos_x = jnp.where(ok, cos_x, nan)
    # Computed once, not copied into every consumer (module docstring); opaque_one
    # is nan only where x is not finite, where the result is nan already. (Fencing
    # the two polynomials apart as well, so that each loop holds one, trades fewer
    # ops for more loops per RK4 step and is no faster: docs/performance.md#design-notes.)
    sin_x, cos_x = fence((sin_x, cos_x), one)
    return sin_x.astype(x.dtype), cos_x.astype(x.dtype)


def _xla_impl(x: Array) -> tuple[Array, Array]:
    """sin x and cos x by XLA's own ``sin`` and ``cos`` ops."""
    return jnp.sin(x), jnp.cos(x)


def _dispatch_impl(x: Array) -> tuple[Array, Array]:
    """The polynomial when lowered for CPU, XLA's ops for any other platform."""
    return jax.lax.platform_dependent(x, cpu=_poly_impl, default=_xla_impl)


def _with_jvp(impl: Callable[[Array], tuple[Array, Array]]):
    """``impl`` with the analytic JVP of (sin, cos).

    The rule gets its primal from the wrapped function itself, so the tangent
    is differentiable in turn (any order), and it reuses that one evaluation
    instead of differentiating through the polynomial."""

    @jax.custom_jvp
    def f(x: Array) -> tuple[Array, Array]:
        return impl(x)

    @f.defjvp
    def _jvp(primals, tangents):
        (x,), (dx,) = primals, tangents
        s, c = f(x)
        return (s, c), (c * dx, -s * dx)

    return f


_sincos, _sincos_poly, _sincos_xla = map(_with_jvp, (_dispatch_impl, _poly_impl, _xla_impl))


def _as_float(x) -> Array:
    """x as a real floating array; integers and bools promote as in ``jnp.sin``."""
    x = jnp.asarray(x)
    if jnp.issubdtype(x.dtype, jnp.complexfloating):
        raise TypeError("jgsmc.fastmath is real-only; use jnp.sin/jnp.cos for complex input")
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.result_type(float))
    return x


def sincos(x) -> tuple[Array, Array]:
    """Sine and cosine of x: the polynomial on CPU, XLA's ops elsewhere.

    On CPU this is ``sincos_poly`` (see its accuracy); on other platforms
    ``sincos_xla``. The choice is made when the computation is lowered for a
    platform, not when it is traced, so exported or AOT-compiled code is right
    for the platform it is compiled for.

    Args:
        x: Angles in radians, an array or scalar of any shape. float64 and
            float32 are computed in their own precision, float16 and bfloat16
            in float32; integers and bools promote to the default float.

    Returns:
        ``(sin x, cos x)``, two arrays of x's shape and (promoted) dtype.
    """
    return _sincos(_as_float(x))


def sincos_poly(x) -> tuple[Array, Array]:
    """Sine and cosine of x by the vectorisable polynomial, on any platform.

    Within 1 ulp for ``|x| <= LIMIT``; an error below one ulp of x up to
    ``DOMAIN[dtype]``; nan beyond and for nan/inf (module docstring).

    Args:
        x: Angles in radians; as for ``sincos``.

    Returns:
        ``(sin x, cos x)``, two arrays of x's shape and (promoted) dtype.
    """
    return _sincos_poly(_as_float(x))


def sincos_xla(x) -> tuple[Array, Array]:
    """Sine and cosine of x by XLA's ``sin`` and ``cos`` ops, on any platform.

    Exactly ``jnp.sin(x), jnp.cos(x)`` (NumPy's values for every x on CPU),
    with the same custom JVP as the polynomial.

    Args:
        x: Angles in radians; as for ``sincos``.

    Returns:
        ``(sin x, cos x)``, two arrays of x's shape and (promoted) dtype.
    """
    return _sincos_xla(_as_float(x))


def sin(x) -> Array:
    """Sine of x, ``sincos(x)[0]``: under jit, half the work of both outputs.

    Args:
        x: Angles in radians; as for ``sincos``.

    Returns:
        sin x, of x's shape and (promoted) dtype.
    """
    return sincos(x)[0]


def cos(x) -> Array:
    """Cosine of x, ``sincos(x)[1]``: under jit, half the work of both outputs.

    Args:
        x: Angles in radians; as for ``sincos``.

    Returns:
        cos x, of x's shape and (promoted) dtype.
    """
    return sincos(x)[1]
