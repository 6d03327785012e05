"""Joint vectors as tuples of scalars: the per-scalar form of the hot path.

Inside ``rollout`` every per-joint quantity (q, dq, tau, the gains, the link
parameters) is a ``JV``: a tuple of n scalar arrays, one per joint, with
elementwise arithmetic. Under ``vmap`` each entry is then a ``[B]`` array and
every intermediate of an RK4 step has that one shape, so XLA fuses the whole
step into a handful of loops. Stacked ``(n,)``/``(n, n)`` arrays mixed with
``[B]`` scalars cannot be fused that way: each stack and slice between them
becomes its own kernel (docs/performance.md counts them).

The public functions of the plants, laws and references accept either form and
return the form they were given: ``like`` below stacks a result when its
inputs were arrays, so ``mass_matrix(p, q)`` still returns an (n, n) array to a
user. ``JV`` is a pytree (a node whose children are the scalars), so
``jax.tree.map``, the RK4 step and ``lax.scan`` carry it as they are.
"""

from __future__ import annotations

import operator

import jax
import jax.numpy as jnp
from jax import Array


class JV(tuple):
    """A joint vector: a tuple of scalars with elementwise arithmetic.

    An operand that is not a ``JV`` (a scalar array or a number) is broadcast
    to every joint.
    """

    __slots__ = ()

    def _zip(self, other, op):
        if isinstance(other, JV):
            return JV(op(a, b) for a, b in zip(self, other, strict=True))
        _check_scalar(other)
        return JV(op(a, other) for a in self)

    def _rzip(self, other, op):
        _check_scalar(other)
        return JV(op(other, a) for a in self)

    def __add__(self, o):
        return self._zip(o, operator.add)

    def __radd__(self, o):
        return self._rzip(o, operator.add)

    def __sub__(self, o):
        return self._zip(o, operator.sub)

    def __rsub__(self, o):
        return self._rzip(o, operator.sub)

    def __mul__(self, o):
        return self._zip(o, operator.mul)

    def __rmul__(self, o):
        return self._rzip(o, operator.mul)

    def __truediv__(self, o):
        return self._zip(o, operator.truediv)

    def __rtruediv__(self, o):
        return self._rzip(o, operator.truediv)

    def __pow__(self, o):
        return self._zip(o, operator.pow)

    def __neg__(self):
        return JV(-a for a in self)

    def __abs__(self):
        return JV(jnp.abs(a) for a in self)

    def __getitem__(self, i):
        out = tuple.__getitem__(self, i)
        return JV(out) if isinstance(i, slice) else out

    def __repr__(self):
        return f"JV{tuple.__repr__(self)}"


def _check_scalar(x) -> None:
    # An (n,) array broadcast to every joint would be a silent shape error.
    if jnp.ndim(x) > 0:
        raise TypeError(f"a JV combined with an array of shape {jnp.shape(x)}; split it first")


jax.tree_util.register_pytree_node(JV, lambda v: (tuple(v), None), lambda _, c: JV(c))


def split(a: Array) -> JV:
    """An (n,) array (or a JV) as a JV of its n entries."""
    if isinstance(a, JV):
        return a
    return JV(a[i] for i in range(a.shape[-1]))


def split_leaves(tree, n: int):
    """Every (n,) leaf of ``tree`` as a JV; other leaves unchanged."""
    return jax.tree.map(lambda a: split(a) if jnp.shape(a) == (n,) else a, tree)


def stack(v) -> Array:
    """A JV (or nested JVs: a matrix) as an array; an array passes through."""
    if isinstance(v, tuple):
        return jnp.stack([stack(x) for x in v])
    return v


def stack_tree(tree):
    """Every JV in ``tree`` stacked into an array; other leaves unchanged."""
    return jax.tree.map(stack, tree, is_leaf=lambda x: isinstance(x, JV))


def stack_last(tree):
    """Every JV in ``tree`` stacked along a new last axis (after a leading
    time axis that ``lax.scan`` gave each entry); other leaves unchanged."""
    return jax.tree.map(
        lambda v: jnp.stack(list(v), axis=-1) if isinstance(v, JV) else v,
        tree,
        is_leaf=lambda x: isinstance(x, JV),
    )


def like(value, ref):
    """``value`` (a JV, or nested tuples of scalars) in the form of ``ref``:
    kept as scalars when ``ref`` is a JV, stacked into an array otherwise."""
    if isinstance(ref, JV):
        return JV(JV(r) if isinstance(r, tuple) else r for r in value)
    return stack(value)


def apply(f, v, *rest):
    """``f`` entry by entry: on a JV (with JV or broadcast operands) or an array."""
    if isinstance(v, JV):
        return JV(f(a, *(r[i] if isinstance(r, JV) else r for r in rest)) for i, a in enumerate(v))
    return f(v, *rest)


def total(v) -> Array:
    """Sum of the entries."""
    if isinstance(v, JV):
        out = v[0]
        for a in v[1:]:
            out = out + a
        return out
    return jnp.sum(v, axis=-1)


def largest(v) -> Array:
    """Largest entry."""
    if isinstance(v, JV):
        out = v[0]
        for a in v[1:]:
            out = jnp.maximum(out, a)
        return out
    return jnp.max(v, axis=-1)


def smallest(v) -> Array:
    """Smallest entry."""
    if isinstance(v, JV):
        out = v[0]
        for a in v[1:]:
            out = jnp.minimum(out, a)
        return out
    return jnp.min(v, axis=-1)


def dot(a, b) -> Array:
    """sum_i a_i b_i."""
    return total(a * b)


def zeros_like(v):
    """Zeros of v's form."""
    return apply(jnp.zeros_like, v)


__all__ = [
    "JV",
    "apply",
    "dot",
    "largest",
    "like",
    "smallest",
    "split",
    "split_leaves",
    "stack",
    "stack_last",
    "stack_tree",
    "total",
    "zeros_like",
]
