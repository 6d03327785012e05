"""The step guard and the step limit: optax wrappers around any optimiser.

``guard(inner, backoff, spike, regrow)`` evaluates nothing itself: it is told
the loss (``value=``, optax's extra argument for it) and the gradient at the
point just evaluated, and decides. A finite, calm gradient is accepted: the
point becomes the anchor and ``inner`` proposes the next step. A non-finite
loss or gradient (a rollout diverged, or a sample was absurd), or a norm more
than ``spike`` times the running (log-mean) norm of the accepted ones, is
rejected: ``inner``'s state is untouched and the update takes the point back
to the anchor plus the same step at ``backoff`` times the size. Nothing
computed from a rejected gradient is ever applied. ``optax.apply_if_finite``
skips such updates but cannot take back the step that led to a bad point,
which is why this wrapper keeps the anchor.

The spike rule is for the loss near the integrator's stability limit (a loop
gain close to what RK4 at this dt can hold): the loss stays finite and small
while its gradient grows by orders of magnitude, and one such gradient
accepted would leave Adam's second moment at inf and freeze every later step
(docs/tuning.md).

``limit_step(inner, max_step)`` scales ``inner``'s update down so that no
entry moves by more than ``max_step``: a trust region in the max norm.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax
from jax import Array


class GuardState(NamedTuple):
    """anchor: the last accepted point; update: ``inner``'s step from there;
    scale: the step-size factor; log_norm: running mean of log |gradient| over
    accepted steps (NaN before the first); accepted: whether the last gradient
    was; inner: ``inner``'s state."""

    anchor: Any
    update: Any
    scale: Array
    log_norm: Array
    accepted: Array
    inner: Any


def log_norm(tree) -> Array:
    """log ||tree||_2 of a tree of arrays, finite wherever every entry is.

    The plain norm sums squares, which overflow to inf once an entry passes
    sqrt(max float): a finite gradient of huge entries (past RK4's stability
    limit, docs/tuning.md#rejected-steps) then read as non-finite instead of
    exploding. Only there the entries are divided by the largest one first;
    elsewhere it is the plain norm, plus the smallest normal float so that 0
    has a finite log.
    """
    x = jnp.concatenate([jnp.ravel(v) for v in jax.tree.leaves(tree)])
    plain = optax.tree.norm(tree)
    big = jnp.max(jnp.abs(x))
    safe_big = jnp.where(jnp.isfinite(big) & (big > 0), big, 1.0)
    rescaled = jnp.log(safe_big) + 0.5 * jnp.log(jnp.sum((x / safe_big) ** 2))
    overflowed = jnp.isinf(plain) & jnp.isfinite(big)
    return jnp.where(overflowed, rescaled, jnp.log(plain + jnp.finfo(x.dtype).tiny))


def _noise_floor(loss, norm) -> Array:
    """log of the gradient norm below which no spike is an explosion: sqrt(eps) |loss|.

    Once the loss has converged its gradient is rounding noise, which jumps by
    orders of magnitude from one step to the next; such a gradient moves no
    moment of Adam's towards inf (what the spike guard is for), so rejecting it
    would only halve the step at every jump. Below sqrt(eps) |loss| a unit move
    of theta changes the loss by less than sqrt(eps) of itself."""
    eps = jnp.finfo(jnp.result_type(norm)).eps
    return jnp.log(jnp.sqrt(eps) * jnp.abs(loss))


def guard(
    inner: optax.GradientTransformation, backoff: float = 0.5, spike=1e3, regrow: float = 1.1
) -> optax.GradientTransformationExtraArgs:
    """``inner`` with each step accepted or taken back, as the module says.

    Args:
        inner: the optimiser (any optax transformation).
        backoff: the step-size factor per rejection, in (0, 1).
        spike: a gradient norm this many times the running norm is rejected
            as exploding (inf: never); a norm below sqrt(eps) |loss| never is.
        regrow: the step-size factor per accepted step, back up to 1 (so one
            cliff does not slow the rest of the run).

    Returns:
        A transformation whose ``update(grads, state, params, value=loss)``
        needs the loss at ``params``; ``accepted(state)`` says what it decided.
    """
    inner = optax.with_extra_args_support(inner)

    def init(params) -> GuardState:
        one = jnp.ones((), _dtype(params))
        nan = jnp.full((), jnp.nan, _dtype(params))
        zeros = jax.tree.map(jnp.zeros_like, params)
        return GuardState(params, zeros, one, nan, jnp.ones((), bool), inner.init(params))

    def update(grads, state: GuardState, params=None, *, value, **extra):
        norm = log_norm(grads)
        ref = state.log_norm
        calm = jnp.isnan(ref) | (norm <= ref + jnp.log(spike)) | (norm <= _noise_floor(value, norm))
        ok = jnp.isfinite(value) & jnp.isfinite(norm) & calm
        zeroed = jax.tree.map(lambda g: jnp.where(ok, g, 0.0), grads)
        step, inner_new = inner.update(zeroed, state.inner, params, **extra)
        ref = jnp.where(ok, jnp.where(jnp.isnan(ref), norm, 0.8 * ref + 0.2 * norm), ref)

        def pick(a, b):
            return jax.tree.map(lambda x, y: jnp.where(ok, x, y), a, b)

        anchor, step = pick(params, state.anchor), pick(step, state.update)
        scale = jnp.where(ok, jnp.minimum(state.scale * regrow, 1.0), state.scale * backoff)
        # Accepted: params is the anchor, and params + scale * step is the next
        # point. Rejected: back to the anchor, the same step shorter.
        updates = jax.tree.map(
            lambda p, a, u: jnp.where(ok, scale * u, (a + scale * u) - p), params, anchor, step
        )
        new = GuardState(anchor, step, scale, ref, ok, pick(inner_new, state.inner))
        return updates, new

    return optax.GradientTransformationExtraArgs(init, update)


def limit_step(inner: optax.GradientTransformation, max_step=jnp.inf):
    """``inner`` with each update scaled down so that no entry moves by more than
    ``max_step`` (inf: no limit): a quasi-Newton step from ill-conditioned
    curvature pairs can otherwise jump e^500 in a log-gain, into rollouts that
    all diverge. The state is ``inner``'s."""
    inner = optax.with_extra_args_support(inner)

    def update(grads, state, params=None, **extra):
        updates, state = inner.update(grads, state, params, **extra)
        largest = jnp.max(jnp.array([jnp.max(jnp.abs(u)) for u in jax.tree.leaves(updates)]))
        factor = jnp.where(largest > max_step, max_step / largest, 1.0)
        return jax.tree.map(lambda u: u * factor, updates), state

    return optax.GradientTransformationExtraArgs(inner.init, update)


def accepted(state) -> Array:
    """Whether the last update of a ``guard``-wrapped optimiser accepted its
    gradient (True for a state of any other transformation)."""
    return state.accepted if isinstance(state, GuardState) else jnp.ones((), bool)


def guard_state(state) -> GuardState | None:
    """The ``GuardState`` of an optimiser's state (``guard`` outermost), else None."""
    return state if isinstance(state, GuardState) else None


def _dtype(params):
    return jnp.result_type(*jax.tree.leaves(params))


__all__ = ["GuardState", "accepted", "guard", "guard_state", "limit_step", "log_norm"]
