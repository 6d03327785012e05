"""A rollout in segments: ``jgsmc.segments`` builds the optax-shaped
(init, update, finish) of one rollout, for progress reports and interruption
between segments, and for horizons past 2**31 steps.

The same closed loop and step function as ``jgsmc.rollout`` (``jgsmc.scan``).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.jointvec import stack_last
from jgsmc.plants.base import Plant
from jgsmc.scan import Result, make_loop, scan_block, split_sim
from jgsmc.scenario import Scenario
from jgsmc.sim import Sim, check_sim


class RolloutState(NamedTuple):
    """A rollout part-way (``Segments.init``/``Segments.update``): the scan carry
    (per-scalar ``SimState`` and ``StepStats``) after ``k`` steps."""

    carry: Any
    k: Array


class Segments(NamedTuple):
    """A rollout run in segments, for progress reports and interruption between
    them, and for horizons past 2**31 steps. Built once by ``segments`` with
    what it simulates, then used as optax's (init, update) pair is::

        seg = segments(plant, controller, gains, scenario, sim)
        state, saved = seg.init(), []
        while int(state.k) < sim.steps:
            state, part = seg.update(state, 1000)
            saved.append(part)
        result = seg.finish(state, saved)  # the Result that rollout gives

    The same step function as ``rollout``; forward only (``Sim.checkpoint`` is
    ignored). The step index is int64 where x64 is enabled, else int32.

    Attributes:
        init: ``() -> RolloutState``, the state at t = 0 (``k = 0``).
        update: ``(state, steps) -> (state, saved)``: ``steps`` more steps (a
            multiple of ``sim.save.every``, at most those left; one compiled
            program per distinct count), and the segment's saved step-start
            values (None with ``SaveAt(every=None)``).
        finish: ``(state, saved) -> Result`` once all ``sim.steps`` are done,
            ``saved`` being every ``update``'s, in order.
    """

    init: Callable[[], RolloutState]
    update: Callable[[RolloutState, int], tuple[RolloutState, Any]]
    finish: Callable[[RolloutState, list], Result]


def segments(plant: Plant, controller, gains, scenario: Scenario, sim: Sim) -> Segments:
    """The rollout of ``rollout``'s arguments as ``Segments`` (init, update, finish).

    Args:
        plant, controller, gains, scenario, sim: as for ``rollout``.

    Returns:
        A ``Segments`` holding them.
    """
    check_sim(sim)
    index = jax.dtypes.canonicalize_dtype(jnp.int64)
    if sim.steps > jnp.iinfo(index).max:
        raise ValueError(
            f"Sim.steps: {sim.steps} is past the {index} step index; enable x64 "
            "(jax.config.update('jax_enable_x64', True)) for int64 step indices"
        )
    static, traced = split_sim(sim)
    args = (plant, controller, static)

    def init() -> RolloutState:
        return _init(*args, gains, scenario, *traced)

    def update(state: RolloutState, steps: int):
        every, done = sim.save.every, int(state.k)
        if not isinstance(steps, int) or steps < 1 or (every and steps % every):
            raise ValueError(f"steps: {steps!r} must be an integer >= 1 and a multiple of {every}")
        if done + steps > sim.steps:
            raise ValueError(f"steps: {steps} would pass Sim.steps={sim.steps} ({done} done)")
        return _update(*args, steps, gains, scenario, *traced, state)

    def finish(state: RolloutState, saved) -> Result:
        if int(state.k) != sim.steps:
            raise ValueError(f"state: {int(state.k)} of Sim.steps={sim.steps} steps done")
        if sim.save.every is None:
            saved = None
        else:
            saved = jax.tree.map(lambda *parts: jnp.concatenate(parts), *saved)
        return _finish(*args, gains, scenario, *traced, state.carry, saved)

    return Segments(init, update, finish)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _init(plant, controller, static, gains, scenario, dt, t_window, blowup) -> RolloutState:
    loop = make_loop(plant, controller, static, gains, scenario, dt, t_window, blowup)
    index = jax.dtypes.canonicalize_dtype(jnp.int64)
    return RolloutState(loop.init(index), jnp.zeros((), index))


@partial(jax.jit, static_argnums=(0, 1, 2, 3))
def _update(plant, controller, static, steps, gains, scenario, dt, t_window, blowup, state):
    loop = make_loop(plant, controller, static, gains, scenario, dt, t_window, blowup)
    ks = state.k + jnp.arange(steps, dtype=state.k.dtype)
    every, unroll = static.save.every, static.solver.unroll
    carry, traj = scan_block(loop.step, state.carry, ks, every, unroll)
    return RolloutState(carry, state.k + steps), None if traj is None else stack_last(traj)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _finish(plant, controller, static, gains, scenario, dt, t_window, blowup, carry, saved):
    loop = make_loop(plant, controller, static, gains, scenario, dt, t_window, blowup)
    return loop.finish(*carry, saved)


__all__ = ["RolloutState", "Segments", "segments"]
