"""The worst arm in an uncertainty set: projected gradient ascent over a sampler's support.

A Monte-Carlo study asks how a controller does on typical arms; a robust design
is signed off on the worst arm of the set it claims to handle. The set here is
the support of a ``jgsmc.distributions.Sampler``: the box of every uniform and
truncated-normal field (and of ``q0``/``dq0`` when they are sampled). A normal
field has no box; it gets one only from a stated ``k_sigma`` (mean +- k std),
and is refused otherwise. 'fixed' fields are a box of width zero.

The search runs in unit coordinates u in [0, 1]^d (u = 0 the low end of every
entry, 1 the high end), so one learning rate suits every field: an optax step
on -objective, then a projection (a clip) back onto the box. Every start runs
at once (``vmap``); the starts are the box's corners when there are few of
them, plus points drawn from the sampler.

What the gradient is through a max over time: ``max_window`` is a running
``jnp.maximum`` over the steps, so its derivative is the derivative of |e_j| at
the one step (and joint) where the max is attained (a subgradient, Danskin's
theorem; ``jnp.maximum`` splits it in halves at an exact tie). Where that step
is unique the max is locally the value at that step, so the gradient is the
true one and matches finite differences; where two steps tie it is one
element of the subdifferential. The same holds for ``eq16_margin`` (a running
min) and for the max over joints taken here.

``WorstCase.value`` is re-evaluated at the found arm with the arm held fixed
(``stop_gradient``), so its derivative with respect to the gains is Danskin's
gradient of the max over the box: the gradient at the maximiser, the step a
min-max tuner takes. The search itself is pure and jits (``starts``, ``steps``
and the objective are static).
"""

from __future__ import annotations

import itertools
from functools import lru_cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from jgsmc.distributions import Sampler, centre, support
from jgsmc.errors import invalid
from jgsmc.metrics import Metrics
from jgsmc.montecarlo import HIGHER_IS_BETTER
from jgsmc.scan import rollout
from jgsmc.scenario import Scenario
from jgsmc.sim import SaveAt, Sim

PER_JOINT = ("rms", "rms_window", "max", "max_window", "final", "iae", "ise", "itae")
PER_JOINT += ("peak_tau", "chattering")


class Objective(NamedTuple):
    """What "worst" means, as a number of one rollout's ``Metrics``.

    metric: a ``Metrics`` field ('max_window', 'rms_window', 'effort',
        'eq16_margin', ...). Per-joint fields take ``joint``, or their worst joint.
    joint: a 0-based joint index, or None for the worst joint.
    threshold: None, or X of the specification "metric stays below X" (for
        'max_window': the max error after t >= t_window below X deg). Then the
        value is the robustness X - metric: negative is a violation, and the
        worst arm is the one with the lowest value.

    of: None, or a function ``Metrics -> value`` (hashable, the same object for
        every search that should share a compiled program) in place of the
        field: e.g. a tuning loss per arm (``tuning.minmax``); ``metric`` then
        only names it, and higher is worse.

    Without a threshold, the worst arm has the highest value, or the lowest for
    the metrics where higher is better (``jgsmc.montecarlo.HIGHER_IS_BETTER``,
    e.g. the Eq. 16 margin).
    """

    metric: str = "max_window"
    joint: int | None = None
    threshold: float | None = None
    of: object = None

    @property
    def lower_is_worse(self) -> bool:
        higher_better = self.of is None and self.metric in HIGHER_IS_BETTER
        return self.threshold is not None or higher_better


def check_objective(objective: Objective) -> None:
    """Raise ValueError (one line, the fix) for an unknown metric or a bad joint."""
    if objective.of is not None:
        return
    if objective.metric not in Metrics._fields or objective.metric == "diverged":
        names = ", ".join(f for f in Metrics._fields if f != "diverged")
        raise invalid("objective.metric", f"unknown metric {objective.metric!r}", f"use {names}")
    if objective.joint is not None and objective.metric not in PER_JOINT:
        raise invalid("objective.joint", f"{objective.metric} is not per joint", "leave joint out")


def objective_value(objective: Objective, metrics: Metrics) -> Array:
    """The objective's value (its own units) of one rollout's metrics."""
    if objective.of is not None:
        x = objective.of(metrics)
        return x if objective.threshold is None else objective.threshold - x
    x = getattr(metrics, objective.metric)
    if objective.metric in PER_JOINT:
        worst = jnp.min if objective.metric in HIGHER_IS_BETTER else jnp.max
        x = worst(x, axis=-1) if objective.joint is None else x[..., objective.joint]
    return x if objective.threshold is None else objective.threshold - x


def badness(objective: Objective, value: Array) -> Array:
    """The number the search maximises: the value, or minus it where lower is worse."""
    return -value if objective.lower_is_worse else value


# ---------------------------------------------------------------------------
# The box and its unit coordinates


class Box(NamedTuple):
    """The support as a box: per field its entries' low and high values (absolute,
    NumPy), flattened in field order into ``low``/``high`` (d,)."""

    fields: tuple[str, ...]
    shapes: tuple[tuple[int, ...], ...]
    low: np.ndarray
    high: np.ndarray

    @property
    def free(self) -> np.ndarray:
        """(d,) True for the entries whose range is not a single value."""
        return self.high > self.low


def box(sampler: Sampler, k_sigma: float | None = None) -> Box:
    """The sampler's support as a ``Box``.

    Args:
        sampler: a ``jgsmc.distributions.Sampler``.
        k_sigma: the bound given to normal fields, mean +- k_sigma std; None
            refuses a sampler with a normal field.

    Returns:
        The ``Box``; a ValueError names a normal field when k_sigma is None.
    """
    fields, shapes, lows, highs = [], [], [], []
    for d in sampler.dists:
        c = centre(sampler.base, d.field)
        if d.kind == "normal":
            if k_sigma is None:
                raise invalid(
                    f"distributions.{d.field}",
                    "is normal: its support is unbounded, so it has no worst arm",
                    "give the search a bound of k sigma (k_sigma = 3), or make it uniform "
                    "or truncnormal",
                )
            d = d._replace(
                kind="truncnormal", low=d.mean - k_sigma * d.std, high=d.mean + k_sigma * d.std
            )
        lo, hi = support(d, c)
        shape = (
            np.shape(c) if d.kind != "fixed" else np.broadcast_shapes(np.shape(c), d.value.shape)
        )
        fields.append(d.field)
        shapes.append(tuple(shape))
        lows.append(np.broadcast_to(lo, shape).ravel())
        highs.append(np.broadcast_to(hi, shape).ravel())
    cat = lambda xs: np.concatenate(xs).astype(np.float64) if xs else np.zeros(0)  # noqa: E731
    return Box(tuple(fields), tuple(shapes), cat(lows), cat(highs))


def arm(base: Scenario, b: Box, u: Array) -> Scenario:
    """The scenario at unit coordinates u (d,): each entry low + u (high - low)."""
    x = b.low + jnp.asarray(u) * (b.high - b.low)
    values, start = {}, 0
    for field, shape in zip(b.fields, b.shapes, strict=True):
        size = int(np.prod(shape, dtype=int))
        values[field] = x[start : start + size].reshape(shape)
        start += size
    unc = {k: v for k, v in values.items() if k in base.uncertainty._fields}
    return base._replace(
        uncertainty=base.uncertainty._replace(**unc),
        q0=values.get("q0", base.q0),
        dq0=values.get("dq0", base.dq0),
    )


def to_unit(b: Box, scenarios: Scenario) -> Array:
    """Unit coordinates (N, d) of a batch of scenarios inside the box (width-zero
    entries at 0.5)."""
    parts = []
    for field in b.fields:
        owner = scenarios if field in ("q0", "dq0") else scenarios.uncertainty
        v = jnp.asarray(getattr(owner, field))
        parts.append(v.reshape(v.shape[0], -1))
    x = jnp.concatenate(parts, axis=1)
    width = b.high - b.low
    u = (x - b.low) / np.where(width > 0, width, 1.0)
    return jnp.clip(jnp.where(width > 0, u, 0.5), 0.0, 1.0)


def corners(b: Box) -> np.ndarray:
    """Every vertex of the box, (2^k, d) in unit coordinates (k free entries)."""
    free = np.flatnonzero(b.free)
    out = np.full((2**free.size, b.low.size), 0.5)
    for i, bits in enumerate(itertools.product((0.0, 1.0), repeat=free.size)):
        out[i, free] = bits
    return out


def start_points(sampler: Sampler, b: Box, key, starts: int, max_corners: int) -> Array:
    """``starts`` points (starts, d): the corners when there are at most
    ``max_corners`` of them (and fewer than ``starts``), the rest drawn from the sampler."""
    k = int(b.free.sum())
    vertices = corners(b) if 2**k <= min(max_corners, starts - 1) else np.zeros((0, b.low.size))
    drawn = to_unit(b, sampler.sample(key, starts - len(vertices)))
    return jnp.concatenate([jnp.asarray(vertices, drawn.dtype), drawn])


# ---------------------------------------------------------------------------
# The search


class WorstCase(NamedTuple):
    """What a search found.

    scenario: the worst arm, one ``Scenario``.
    value: its objective value (Danskin-differentiable in the gains, see above).
    u: its unit coordinates (d,).
    trace: (steps + 1, starts) the objective at every start's iterate, one row
        per step; row k was reached after ``rollouts[k]`` rollouts.
    rollouts: (steps + 1,) rollouts spent by the end of each row (each start's
        value-and-gradient counts one; the last row is a forward pass).
    diverged: (starts,) the start met an arm whose rollout diverged (it stays at
        its last finite point: a diverged arm is a failure to report, not a value).
    points: (starts, d) every start's last iterate, in unit coordinates (its value
        is ``trace[-1]``): the local worst arms a min-max tuner keeps
        (``tuning.minmax``) and warm-starts the next search from.
    """

    scenario: Scenario
    value: Array
    u: Array
    trace: Array
    rollouts: Array
    diverged: Array
    points: Array


class _Static(NamedTuple):
    plant: object
    law: object
    sim: Sim
    objective: Objective
    fields: tuple
    shapes: tuple
    steps: int


def evaluator(plant, law, sim: Sim, objective: Objective, b: Box):
    """``f(gains, base, u) -> (badness, (value, diverged))`` of one arm in unit coordinates."""
    sim = sim._replace(save=SaveAt(None))

    def f(gains, base, u):
        res = rollout(plant, law, gains, arm(base, b, u), sim)
        v = objective_value(objective, res.metrics)
        bad = res.diverged | ~jnp.isfinite(v)
        return badness(objective, v), (v, bad)

    return f


def search(
    plant,
    law,
    gains,
    sampler: Sampler,
    sim: Sim,
    objective: Objective,
    key,
    starts: int = 64,
    steps: int = 100,
    *,
    learning_rate: float = 0.05,
    optimizer: optax.GradientTransformation | None = None,
    k_sigma: float | None = None,
    max_corners: int = 16,
    init=None,
) -> WorstCase:
    """Projected gradient ascent of ``objective`` over the sampler's box, from many starts.

    Args:
        plant, law, gains: as ``jgsmc.rollout``.
        sampler: the uncertainty set (``box(sampler, k_sigma)``) and the start draws.
        sim: the ``Sim`` of every rollout (its ``Checkpoint`` plans the reverse pass).
        objective: an ``Objective``.
        key: a PRNG key for the starts drawn from the sampler.
        starts: points searched at once (vmapped).
        steps: gradient steps per start.
        learning_rate: Adam's step in unit coordinates (ignored with ``optimizer``).
        optimizer: an optax transformation (default ``optax.adam(learning_rate)``).
        k_sigma: the bound of normal fields (``box``).
        max_corners: the box's corners are starts when there are at most this many.
        init: None, or (m, d) unit coordinates (m <= starts) taken as the first
            m starts in place of as many of the usual ones (a warm start from a
            previous search's ``points``); clipped onto the box. The number of
            starts, and so the compiled program, stays the same.

    Returns:
        A ``WorstCase``.
    """
    check_objective(objective)
    b = box(sampler, k_sigma)
    key = key if jnp.issubdtype(key.dtype, jax.dtypes.prng_key) else jax.random.wrap_key_data(key)
    u0 = start_points(sampler, b, key, starts, max_corners)
    if init is not None:
        init = jnp.clip(jnp.asarray(init, u0.dtype).reshape(-1, u0.shape[1]), 0.0, 1.0)
        if init.shape[0] > starts:
            raise invalid("init", f"has {init.shape[0]} points", f"give at most {starts}")
        u0 = u0.at[: init.shape[0]].set(init)
    opt = _adam(float(learning_rate)) if optimizer is None else optimizer
    static = _Static(plant, law, sim, objective, b.fields, b.shapes, steps)
    return _search(static, opt, gains, sampler.base, b.low, b.high, u0)


@lru_cache(maxsize=16)
def _adam(learning_rate: float) -> optax.GradientTransformation:
    """One Adam per step size: the optimiser is a static argument of ``_search``, and a
    new ``optax.adam`` is a new key, so each call would trace and compile again (the
    controllers of one ``jgsmc worst`` run share a law and its program)."""
    return optax.adam(learning_rate)


@partial(jax.jit, static_argnums=(0, 1))
def _search(static: _Static, opt, gains, base, low, high, u0) -> WorstCase:
    b = Box(static.fields, static.shapes, low, high)
    f = evaluator(static.plant, static.law, static.sim, static.objective, b)
    fg = jax.vmap(jax.value_and_grad(f, argnums=2, has_aux=True), in_axes=(None, None, 0))
    free = b.free

    def step(carry, _):
        u, state, met = carry
        (_, (v, bad)), g = fg(gains, base, u)
        bad = bad | ~jnp.all(jnp.isfinite(g), axis=1)
        g = jnp.where(bad[:, None] | ~free, 0.0, g)
        updates, state = opt.update(-g, state, u)  # ascent: descend -objective
        u_new = jnp.clip(optax.apply_updates(u, updates), 0.0, 1.0)
        # A start that met a diverged arm stays where it was, its last finite point.
        u_new = jnp.where(bad[:, None], u, u_new)
        return (u_new, state, met | bad), (v, u)

    n = u0.shape[0]
    carry0 = (u0, opt.init(u0), jnp.zeros(n, bool))
    (u_last, _, met), (vs, us) = jax.lax.scan(step, carry0, None, length=static.steps)
    _, (v_last, bad_last) = jax.vmap(f, in_axes=(None, None, 0))(gains, base, u_last)
    trace = jnp.concatenate([vs, v_last[None]])
    points = jnp.concatenate([us, u_last[None]])
    ok = jnp.isfinite(trace) & ~jnp.concatenate([jnp.zeros_like(vs, bool), bad_last[None]])
    score = jnp.where(ok, badness(static.objective, trace), -jnp.inf)
    k, i = jnp.unravel_index(jnp.argmax(score), score.shape)
    u_best = jax.lax.stop_gradient(points[k, i])
    value = f(gains, base, u_best)[1][0]
    rollouts = n * jnp.arange(1, static.steps + 2)
    diverged = met | bad_last
    return WorstCase(arm(base, b, u_best), value, u_best, trace, rollouts, diverged, u_last)


def best_so_far(objective: Objective, trace: np.ndarray) -> np.ndarray:
    """(rows,) the worst value found by the end of each row over every start
    (non-finite values skipped)."""
    t = np.asarray(trace, np.float64)
    s = np.where(np.isfinite(t), badness(objective, t), -np.inf)
    best = np.maximum.accumulate(s.max(axis=tuple(range(1, t.ndim))))
    return badness(objective, best)


def arm_values(b, u) -> dict:
    """{field: value (list or float)} of the arm at unit coordinates u, with the
    entries at a bound of the box marked in 'at_bound' as 'low'/'high'/''."""
    u = np.asarray(u)
    x = b.low + u * (b.high - b.low)
    out, start = {}, 0
    for field, shape in zip(b.fields, b.shapes, strict=True):
        size = int(np.prod(shape, dtype=int))
        part, uu, free = (
            x[start : start + size],
            u[start : start + size],
            b.free[start : start + size],
        )
        bound = np.where(~free, "", np.where(uu <= 0, "low", np.where(uu >= 1, "high", "")))
        out[field] = {
            "value": part.reshape(shape).tolist(),
            "at_bound": bound.reshape(shape).tolist(),
        }
        start += size
    return out


__all__ = [
    "Box",
    "Objective",
    "WorstCase",
    "arm",
    "arm_values",
    "badness",
    "best_so_far",
    "box",
    "check_objective",
    "corners",
    "evaluator",
    "objective_value",
    "search",
    "start_points",
    "to_unit",
]
