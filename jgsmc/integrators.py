"""Fixed-step explicit integrators over pytree states (the solver, apart from the problem).

A vector field is ``f(t, x) -> (dx, aux)``: ``dx`` has the structure of ``x``;
``aux`` is whatever the caller wants logged at the step's start.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def _axpy(a, x, y):
    # y + a x, leaf by leaf.
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def tied(carry, *inputs):
    """``carry``, unchanged in value, made to depend on every inexact leaf of ``inputs``.

    Why: ``lax.scan``'s rules for ``vmap``, ``jvp`` and partial evaluation each
    iterate to a fixpoint of which carries are batched, have a tangent or are
    unknown, and trace the whole loop body once per pass. A carry that starts as
    a constant (zero sums, stats, an index) and is batched or differentiable after
    one step costs a second pass, and nested scans (segments, looped RK4 stages)
    multiply the passes. Tied to the inputs by adding ``0 * x`` (x made finite),
    a zero with their batch axis and tangent, each rule needs one pass. The
    values are unchanged (c + 0 = c; -0.0 becomes +0.0).

    Args:
      carry: a pytree of arrays (floats, integers or booleans).
      *inputs: pytrees whose batch axes and tangents the carry should take.
    """
    heads = [
        jnp.ravel(leaf)[0]
        for leaf in jax.tree.leaves(inputs)
        if jnp.issubdtype(jnp.result_type(leaf), jnp.inexact) and jnp.size(leaf) > 0
    ]
    if not heads:
        return carry
    dtype = jnp.result_type(*heads)
    v = jnp.stack([h.astype(dtype) for h in heads])
    zero = 0.0 * jnp.sum(jnp.where(jnp.isfinite(v), v, 0.0))

    def tie(c):
        if jnp.issubdtype(c.dtype, jnp.inexact):
            return c + zero.astype(c.dtype)
        if jnp.issubdtype(c.dtype, jnp.bool_):
            return c | (zero != 0.0)
        return c + (zero != 0.0).astype(c.dtype)

    return jax.tree.map(tie, carry)


def rk4_step(f, t, x, dt):
    """Classical 4th-order Runge-Kutta; returns (x(t + dt), aux at (t, x))."""
    k1, aux = f(t, x)
    k2, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k1, x))
    k3, _ = f(t + 0.5 * dt, _axpy(0.5 * dt, k2, x))
    k4, _ = f(t + dt, _axpy(dt, k3, x))
    incr = jax.tree.map(lambda a, b, c, d: (a + 2 * b + 2 * c + d) / 6, k1, k2, k3, k4)
    return _axpy(dt, incr, x), aux


_RK4_NODES = (0.0, 0.5, 0.5, 1.0)
_RK4_WEIGHTS = (1.0 / 6, 2.0 / 6, 2.0 / 6, 1.0 / 6)


def rk4_loop_step(f, t, x, dt, checkpoint_stages=False):
    """``rk4_step`` with its four stages as a ``lax.scan`` over one field evaluation.

    The same method; the sum is accumulated stage by stage, so results differ
    from ``rk4_step`` by rounding only. One copy of the vector field in the
    compiled program instead of four: for big arms, whose per-scalar field is
    large, compile time falls by about the factor the stages had multiplied it.

    ``checkpoint_stages``: each stage under ``jax.checkpoint`` (reverse mode
    only; no effect on the values or on a forward pass). Reverse mode then
    keeps a stage's inputs, not its intermediates, and recomputes the stage
    when it transposes it. Without it, the stage loop's transpose reads every
    intermediate that the field's derivative needs from stacked buffers, each
    written by its own kernel and copied once per step, which for a large field
    costs more than the recomputation
    (docs/performance.md#checkpointed-stages-the-4-link-gradient counts them).
    """
    aux0 = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(f, t, x)[1])
    zero = jax.tree.map(jnp.zeros_like, x)

    def stage(carry, node):
        i, k_prev, acc, aux = carry
        c, w = jnp.asarray(_RK4_NODES)[i], jnp.asarray(_RK4_WEIGHTS)[i]
        k, aux_i = f(t + c * dt, _axpy(c * dt, k_prev, x))
        aux = jax.tree.map(lambda a, b: jnp.where(i == 0, a, b), aux_i, aux)
        return (i + 1, k, _axpy(w, k, acc), aux), None

    if checkpoint_stages:  # inside a scan: no CSE across iterations to prevent
        stage = jax.checkpoint(stage, prevent_cse=False)
    # The sums and aux start as constants; tied to x (its first leaf: in a rollout
    # every leaf of x is batched and differentiable alike) they are what the first
    # stage makes of them, so scan's rules trace the field once (``tied``).
    zero, aux0 = tied((zero, aux0), jax.tree.leaves(x)[:1])
    (_, _, incr, aux), _ = jax.lax.scan(stage, (0, zero, zero, aux0), None, length=4)
    return _axpy(dt, incr, x), aux


def euler_step(f, t, x, dt):
    """Forward Euler; 1st order, for the convergence-order test's contrast."""
    k1, aux = f(t, x)
    return _axpy(dt, k1, x), aux


STEPPERS = {"rk4": rk4_step, "rk4-loop": rk4_loop_step, "euler": euler_step}

# Where each method's stability region meets the negative real axis: |R(-x)| = 1
# for R(z) = 1 + z + z^2/2 + z^3/6 + z^4/24 (RK4) and 1 + z (Euler). A linear mode
# of rate a (dx/dt = -a x) is integrated stably only for a dt below this.
REAL_AXIS_LIMIT = {"rk4": 2.785293563405282, "rk4-loop": 2.785293563405282, "euler": 2.0}
