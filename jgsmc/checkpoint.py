"""Reverse mode's memory plan for a rollout: segment length and kept steps.

A gradient through ``rollout`` stores, per step, the intermediates of four
vector-field evaluations. ``Checkpoint(segment=K)`` stores one carry every K
steps instead and recomputes a segment at a time; ``keep_last`` then spends a
memory budget on the final steps, which are stored and never recomputed.
``plan`` turns a budget in bytes into that ``Checkpoint``, measuring what one
step stores from the shapes of a traced ``jax.vjp`` (nothing is computed).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from fractions import Fraction

import jax
import jax.numpy as jnp

from jgsmc.sim import Checkpoint, Sim


def segment_near_sqrt(steps: int, multiple: int = 1) -> int:
    """The divisor of ``steps`` nearest sqrt(steps) that is a multiple of ``multiple``.

    Stored carries (steps / K) and one segment's intermediates (K) then both grow
    as sqrt(steps): the least memory that recomputes each step only once. It buys
    memory, not speed: a checkpoint on each step is the faster gradient at
    tuning's batch sizes (docs/performance.md#gradient).
    Ties go to the smaller segment.
    """
    fits = [k for k in range(multiple, steps + 1, multiple) if steps % k == 0]
    if not fits:
        raise ValueError(f"multiple: {multiple} divides no segment of steps={steps}")
    # Distance to sqrt(steps) as the exact ratio max/min of k^2 and steps.
    return min(fits, key=lambda k: (Fraction(max(k * k, steps), min(k * k, steps)), k))


def residual_bytes(loss_of_sim: Callable[[Sim], Callable], sim: Sim, *args, probe: int = 64):
    """Bytes reverse mode stores per step when nothing is checkpointed.

    Args:
        loss_of_sim: ``sim -> f`` where ``f(*args)`` is a scalar differentiated
            with respect to its first argument.
        sim: the simulation being planned (its ``SaveAt`` sets the probe's
            length: a multiple of ``every``).
        *args: example arguments (arrays or ``jax.ShapeDtypeStruct``); only
            their shapes and dtypes are used.
        probe: steps of the short horizon that is traced.

    Returns:
        The residuals' bytes over ``probe`` steps divided by ``probe`` (the few
        residuals outside the step loop count too: a slight over-estimate).
    """
    n = probe * (sim.save.every or 1)
    f = loss_of_sim(sim._replace(steps=n, checkpoint=Checkpoint(stages=sim.checkpoint.stages)))

    def residuals(*a):
        return jax.vjp(lambda first: f(first, *a[1:]), a[0])[1]

    shapes = jax.tree.map(lambda a: jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a)), args)
    vjp = jax.eval_shape(residuals, *shapes)
    return sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(vjp)) / n


def kept_steps(memory: float, per_step: float, steps: int, segment: int, multiple: int = 1) -> int:
    """The most final steps whose intermediates (``per_step`` bytes each) fit in
    ``memory`` bytes: a multiple of the segment and of ``multiple``, at most ``steps``."""
    unit = math.lcm(max(segment, 1), multiple)
    fit = int(memory // per_step) if per_step > 0 else steps
    return min(steps, fit // unit * unit)


def plan(loss_of_sim: Callable[[Sim], Callable], sim: Sim, memory: float | None, *args):
    """The ``Checkpoint`` for ``sim.checkpoint.segment`` with a memory budget.

    Args:
        loss_of_sim, *args: as ``residual_bytes``.
        sim: its ``checkpoint.segment`` is kept; 0 plans nothing.
        memory: bytes the stored intermediates may take (None: keep none).

    Returns:
        ``sim.checkpoint`` with ``keep_last`` the most final steps that fit.
    """
    segment = sim.checkpoint.segment
    if memory is None or not segment:
        return sim.checkpoint._replace(keep_last=0)
    per_step = residual_bytes(loss_of_sim, sim, *args)
    every = sim.save.every or 1
    return sim.checkpoint._replace(
        keep_last=kept_steps(memory, per_step, sim.steps, segment, every)
    )


__all__ = ["kept_steps", "plan", "residual_bytes", "segment_near_sqrt"]
