"""The tuning objective: one number per rollout, then a risk measure over the batch.

Per sample (all from the rollout's running integrals, so no trajectory is kept
unless the sigma penalty asks for one):

    tracking     'rms': sqrt(mean_j rms_window_j^2) [deg], or
                 'ise': sum_j int_{t_w}^T e_j^2 dt [deg^2 s]   (t_w: transient window)
  + lambda *     int ||tau||^2 dt ('effort') or int tau^T D^-1 tau dt ('uk',
                 the Udwadia-Kalaba cost the ideal law minimises pointwise)
  + w_chat *     sum_j chattering_j (total variation of tau per second)
  + w_tau *      sum_j relu(peak |tau_j| - limit)^2
  + w_sigma *    mean over saved points of relu(||sigma|| - zeta)^2 (GSMC only)
  + w_margin *   sum_k relu(a_k dt / (margin x 2.785) - 1)^2 over the law's loop
                 rates a_k at the sample's start (GSMC only): keeps every loop
                 a margin inside RK4's stability limit, where the loss and its
                 gradient are the arm's and not the integrator's (docs/tuning.md)

A diverged rollout (non-finite state, or past the blow-up bound) makes its
sample's loss NaN, so the optimiser sees a non-finite loss and rejects the step
instead of descending a finite but meaningless number.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.integrators import REAL_AXIS_LIMIT
from jgsmc.rollout import rollout
from jgsmc.scenario import static_true_params
from tuning.params import GainMap, constrain

TRACKING = ("rms", "ise")
EFFORT = ("effort", "uk")
RISKS = ("mean", "cvar", "smoothmax")


class LossSpec(NamedTuple):
    """What the loss weighs. effort_weight is lambda; alpha: CVaR's level (the mean
    of the worst 1 - alpha of the batch); temperature: smooth max's (-> max as it -> 0)."""

    tracking: str = "rms"
    t_window: float = 0.0
    effort: str = "effort"
    effort_weight: float = 0.0
    chattering_weight: float = 0.0
    torque_limit: float = math.inf
    torque_weight: float = 0.0
    sigma_weight: float = 0.0
    sigma_every: int = 10
    margin_weight: float = 0.0
    margin: float = 0.5
    risk: str = "mean"
    alpha: float = 0.9
    temperature: float = 1.0


class SimSpec(NamedTuple):
    """The rollout's static setup: plant and controller (static), step and count."""

    plant: object
    controller: object
    dt: float
    steps: int
    hold: bool = False
    measurement_noise: bool = False


class LossAux(NamedTuple):
    """Per-sample values (B,): loss, tracking term, effort term; diverged count ()."""

    per_sample: Array
    tracking: Array
    effort: Array
    diverged: Array


def cvar(x: Array, alpha) -> Array:
    """Mean of the worst (1 - alpha) fraction of x, with the boundary sample weighted
    fractionally so the value is continuous in alpha (Rockafellar-Uryasev)."""
    n = x.shape[0]
    tail = jnp.maximum((1.0 - alpha) * n, 1e-12)
    w = jnp.clip(tail - jnp.arange(n), 0.0, 1.0) / tail
    return jnp.sum(w * jnp.sort(x)[::-1])


def smooth_max(x: Array, temperature) -> Array:
    """T log mean exp(x / T): between the mean (T -> inf) and the max (T -> 0)."""
    n = x.shape[0]
    return temperature * (jax.nn.logsumexp(x / temperature) - jnp.log(n))


def aggregate(per_sample: Array, spec: LossSpec) -> Array:
    """The risk measure of ``spec.risk`` over the batch axis."""
    if spec.risk == "cvar":
        return cvar(per_sample, spec.alpha)
    if spec.risk == "smoothmax":
        return smooth_max(per_sample, spec.temperature)
    return jnp.mean(per_sample)


def tracking_term(metrics, spec: LossSpec, horizon) -> Array:
    ms = metrics.rms_window**2  # (..., n) mean square after t_window [deg^2]
    if spec.tracking == "ise":
        return jnp.sum(ms, axis=-1) * (horizon - spec.t_window)
    return jnp.sqrt(jnp.mean(ms, axis=-1))


def effort_term(metrics, spec: LossSpec) -> Array:
    return metrics.uk_cost if spec.effort == "uk" else metrics.effort


def sigma_penalty(result, gains) -> Array:
    """Mean of relu(||sigma|| - zeta)^2 over the saved points (GSMC's boundary layer)."""
    s = result.traj.surface
    norm = jnp.sqrt(jnp.sum(s**2, axis=-1) + 1e-30)  # the epsilon keeps d/ds finite at 0
    return jnp.mean(jax.nn.relu(norm - gains.zeta) ** 2, axis=-1)


def margin_penalty(rates: Array, dt, margin) -> Array:
    """sum_k relu(rate_k dt / (margin x RK4's real-axis limit) - 1)^2 over the last axis."""
    excess = rates * dt / (margin * REAL_AXIS_LIMIT["rk4"]) - 1.0
    return jnp.sum(jax.nn.relu(excess) ** 2, axis=-1)


def start_rates(sim: SimSpec, gains, scenarios) -> Array:
    """The law's loop rates (``loop_rates``) with each sample's true mass matrix at q0, (B, k)."""

    def one(scn):
        d_true = sim.plant.mass_matrix(static_true_params(scn), scn.q0)
        return sim.controller.loop_rates(gains, d_true)

    return jax.vmap(one)(scenarios)


def per_sample_loss(result, gains, spec: LossSpec, horizon, lam) -> tuple[Array, Array, Array]:
    """(loss, tracking, effort) of each sample of a batched rollout ``Result``."""
    m = result.metrics
    track, effort = tracking_term(m, spec, horizon), effort_term(m, spec)
    loss = track + lam * effort
    if spec.chattering_weight:
        loss = loss + spec.chattering_weight * jnp.sum(m.chattering, axis=-1)
    if spec.torque_weight:
        over = jax.nn.relu(m.peak_tau - spec.torque_limit)
        loss = loss + spec.torque_weight * jnp.sum(over**2, axis=-1)
    if spec.sigma_weight:
        loss = loss + spec.sigma_weight * sigma_penalty(result, gains)
    return jnp.where(result.diverged, jnp.nan, loss), track, effort


def remat_segment(remat: bool | int, steps: int, multiple: int = 1) -> int:
    """The rollout's ``remat`` (steps per checkpointed segment) for a tuning
    setting: false -> 0 (none), true -> the divisor of steps nearest
    sqrt(steps) that is a multiple of ``multiple`` (the rollout's save_every),
    so that the stored carries and one segment's intermediates both grow as
    sqrt(steps), the fastest checkpointing measured (docs/performance.md);
    an int K -> K."""
    if isinstance(remat, bool):
        if not remat:
            return 0
        fits = [k for k in range(multiple, steps + 1, multiple) if steps % k == 0]
        # Distance to sqrt(steps) as the exact ratio max/min of k^2 and steps; ties -> smaller k.
        return min(fits, key=lambda k: (Fraction(max(k * k, steps), min(k * k, steps)), k))
    return int(remat)


def make_loss(gm: GainMap, sim: SimSpec, spec: LossSpec, *, remat: bool | int = False, memory=None):
    """``loss(theta, scenarios, lam) -> (value, LossAux)``: the batch's risk measure.

    scenarios: a batched ``Scenario`` (leading axis B); lam: the effort weight
    (an argument, so a Pareto sweep can vmap over it). Pure; jit it yourself.
    remat: reverse-mode checkpointing, as ``remat_segment`` reads it (false:
    none; true: segments of about sqrt(steps) steps; K: segments of K steps).
    memory: with remat, the bytes reverse mode may spend on stored
    intermediates: the last steps that fit in it (``kept_steps``, worked out
    when the loss is traced, from the batch it is traced with) are not
    checkpointed and not recomputed. None: every step checkpointed.
    """
    save_every = spec.sigma_every if spec.sigma_weight else None
    if save_every is not None and sim.steps % save_every:
        raise ValueError(f"sigma_every={save_every} must divide steps={sim.steps}")
    segment = remat_segment(remat, sim.steps, save_every or 1)
    if memory is None or not segment:
        return _batch_loss(gm, sim, spec, segment, 0)

    def loss(theta, scenarios, lam):
        keep = planned_keep(gm, sim, spec, remat, memory, theta, scenarios, lam)
        return _batch_loss(gm, sim, spec, segment, keep)(theta, scenarios, lam)

    return loss


def planned_keep(gm, sim: SimSpec, spec: LossSpec, remat, memory, theta, scenarios, lam) -> int:
    """The rollout's keep_last that ``make_loss(..., remat=remat, memory=memory)``
    uses for this batch (0 without a budget or without checkpointing)."""
    save_every = spec.sigma_every if spec.sigma_weight else 1
    segment = remat_segment(remat, sim.steps, save_every)
    if memory is None or not segment:
        return 0
    per_step = residual_bytes(gm, sim, spec, theta, scenarios, lam)
    return kept_steps(memory, per_step, sim.steps, segment, save_every)


def _batch_loss(gm: GainMap, sim: SimSpec, spec: LossSpec, segment: int, keep: int):
    """make_loss's loss with the rollout's remat = segment and keep_last = keep."""
    horizon = sim.dt * sim.steps
    save_every = spec.sigma_every if spec.sigma_weight else None

    def loss(theta, scenarios, lam):
        gains = constrain(gm, theta)

        def one(scn):
            return rollout(
                sim.plant,
                sim.controller,
                gains,
                scn,
                dt=sim.dt,
                steps=sim.steps,
                save_every=save_every,
                hold=sim.hold,
                t_window=spec.t_window,
                measurement_noise=sim.measurement_noise,
                remat=segment,
                keep_last=keep,
            )

        result = jax.vmap(one)(scenarios)
        per, track, effort = per_sample_loss(result, gains, spec, horizon, lam)
        if spec.margin_weight:
            rates = start_rates(sim, gains, scenarios)
            per = per + spec.margin_weight * margin_penalty(rates, sim.dt, spec.margin)
        return aggregate(per, spec), LossAux(per, track, effort, jnp.sum(result.diverged))

    return loss


def residual_bytes(gm: GainMap, sim: SimSpec, spec: LossSpec, theta, scenarios, lam) -> float:
    """Bytes that reverse mode stores per step of the whole batch when nothing is
    checkpointed: the residuals of ``jax.vjp`` over a short horizon, read from
    their shapes (``jax.eval_shape``: traced, nothing computed), divided by its
    steps. The few residuals outside the step loop count too, so this is a
    slight over-estimate."""
    n = 64 * (spec.sigma_every if spec.sigma_weight else 1)
    short = _batch_loss(gm, sim._replace(steps=n), spec, 0, 0)

    def residuals(th, scn, lam_):
        return jax.vjp(lambda t: short(t, scn, lam_)[0], th)[1]

    shapes = jax.tree.map(lambda a: jax.ShapeDtypeStruct(jnp.shape(a), jnp.result_type(a)),
                          (theta, scenarios, lam))  # fmt: skip
    vjp = jax.eval_shape(residuals, *shapes)
    return sum(leaf.size * leaf.dtype.itemsize for leaf in jax.tree.leaves(vjp)) / n


def kept_steps(memory: float, per_step: float, steps: int, segment: int, multiple: int = 1) -> int:
    """The most final steps whose intermediates (``per_step`` bytes each) fit in
    ``memory`` bytes: a multiple of the checkpoint segment and of ``multiple``
    (the rollout's save_every), at most ``steps``."""
    unit = math.lcm(max(segment, 1), multiple)
    fit = int(memory // per_step) if per_step > 0 else steps
    return min(steps, fit // unit * unit)


__all__ = [
    "EFFORT",
    "RISKS",
    "TRACKING",
    "LossAux",
    "LossSpec",
    "SimSpec",
    "aggregate",
    "cvar",
    "effort_term",
    "kept_steps",
    "make_loss",
    "margin_penalty",
    "planned_keep",
    "remat_segment",
    "residual_bytes",
    "per_sample_loss",
    "smooth_max",
    "start_rates",
    "tracking_term",
]
