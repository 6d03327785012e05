"""The tuning objective: one number per rollout, then a risk measure over the batch.

Per sample (all from the rollout's running integrals, so no trajectory is kept
unless the sigma penalty asks for one):

    tracking     'rms': sqrt(mean_j rms_window_j^2) [deg], or
                 'ise': sum_j int_{t_w}^T e_j^2 dt [deg^2 s]   (t_w: transient window)
  + lambda *     int ||tau||^2 dt ('effort') or int tau^T D^-1 tau dt ('uk',
                 the Udwadia-Kalaba cost the ideal law minimises pointwise)
  + w_chat *     sum_j chattering_j (total variation of tau per second)
  + w_tau *      sum_j relu(peak |tau_j| - limit)^2
  + w_sigma *    mean over saved points of relu(||sigma|| / (sigma_margin zeta) - 1)^2
                 (GSMC only): keeps the surface inside a fraction of the boundary
                 layer, where Eq. 18's switching term is linear and not saturated at
                 rho; an arm pushed past it by more than rho can reject loses the
                 sliding mode (docs/tuning.md)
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
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.integrators import REAL_AXIS_LIMIT
from jgsmc.linalg import safe_sqrt
from jgsmc.montecarlo import vmap_samples
from jgsmc.scan import rollout
from jgsmc.scenario import static_true_params
from jgsmc.sim import Checkpoint, SaveAt, Sim
from tuning.params import GainMap, constrain

TRACKING = ("rms", "ise")
# Reverse mode's plans by name: none (every intermediate kept), and a checkpoint
# on each step, tuning's default and the faster at its batches
# (docs/performance.md#gradient).
NO_CHECKPOINT = Checkpoint()
EACH_STEP = Checkpoint(1)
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
    sigma_margin: float = 1.0
    margin_weight: float = 0.0
    margin: float = 0.5
    risk: str = "mean"
    alpha: float = 0.9
    temperature: float = 1.0


class Task(NamedTuple):
    """What is tuned: the true arm's model, the law (static) and how to simulate it.

    ``sim`` is the ``jgsmc.Sim`` of every rollout in the loss; the loss sets its
    ``t_window`` (``LossSpec.t_window``), its ``SaveAt`` (a trajectory only for
    the sigma penalty) and its ``Checkpoint``.
    """

    plant: object
    controller: object
    sim: Sim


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
    return safe_sqrt(jnp.mean(ms, axis=-1))  # finite derivative at a zero error


def effort_term(metrics, spec: LossSpec) -> Array:
    return metrics.uk_cost if spec.effort == "uk" else metrics.effort


def sigma_penalty(result, gains, margin=1.0) -> Array:
    """Mean of relu(||sigma|| / (margin zeta) - 1)^2 over the saved points: how far
    the surface leaves ``margin`` of GSMC's boundary layer (Eq. 18), in units of margin zeta."""
    s = result.traj.surface
    norm = jnp.sqrt(jnp.sum(s**2, axis=-1) + 1e-30)  # the epsilon keeps d/ds finite at 0
    excess = norm / (margin * gains.zeta) - 1.0
    return jnp.mean(jax.nn.relu(excess) ** 2, axis=-1)


def margin_penalty(rates: Array, dt, margin) -> Array:
    """sum_k relu(rate_k dt / (margin x RK4's real-axis limit) - 1)^2 over the last axis."""
    excess = rates * dt / (margin * REAL_AXIS_LIMIT["rk4"]) - 1.0
    return jnp.sum(jax.nn.relu(excess) ** 2, axis=-1)


def start_rates(task: Task, gains, scenarios, varying=None) -> Array:
    """The law's loop rates (``loop_rates``) with each sample's true mass matrix at q0, (B, k)."""

    def one(scn):
        d_true = task.plant.mass_matrix(static_true_params(scn), scn.q0)
        return task.controller.loop_rates(gains, d_true)

    return vmap_samples(one, scenarios, varying)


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
        loss = loss + spec.sigma_weight * sigma_penalty(result, gains, spec.sigma_margin)
    return jnp.where(result.diverged, jnp.nan, loss), track, effort


def loss_sim(task: Task, spec: LossSpec, checkpoint: Checkpoint = NO_CHECKPOINT) -> Sim:
    """The ``Sim`` of the loss's rollouts: the task's, with the loss's window, a
    trajectory only for the sigma penalty, and ``checkpoint`` (reverse mode's)."""
    every = spec.sigma_every if spec.sigma_weight else None
    if every is not None and task.sim.steps % every:
        raise ValueError(f"sigma_every: {every} must divide steps={task.sim.steps}")
    return task.sim._replace(t_window=spec.t_window, save=SaveAt(every), checkpoint=checkpoint)


def make_loss(
    task: Task, gm: GainMap, spec: LossSpec, *, checkpoint: Checkpoint = NO_CHECKPOINT, varying=None
):
    """``loss(theta, scenarios, lam) -> (value, LossAux)``: the batch's risk measure.

    Pure; jit it yourself.

    Args:
        task: the ``Task`` (plant, law, simulation).
        gm: the ``GainMap`` from theta to the law's gains.
        spec: the ``LossSpec``.
        checkpoint: reverse mode's ``jgsmc.Checkpoint`` for every rollout
            (segment 0: none; 1: each step; K: segments of K steps, a divisor
            of the steps and a multiple of ``sigma_every`` with the sigma
            penalty; ``stages``: each RK4 stage of 'rk4-loop' too).
        varying: a ``Scenario`` of booleans (``jgsmc.distributions.varying``
            of the sampler the batches come from): the leaves marked False are
            the same in every sample and are passed once (``vmap_samples``),
            so the reference and the unsampled constants are computed once per
            step, not per arm. None: every leaf batched.

    Returns:
        The loss; ``scenarios`` is a batched ``Scenario`` (leading axis B) and
        ``lam`` the effort weight (an argument, so a Pareto sweep can vmap it).
    """
    return _batch_loss(task, gm, spec, loss_sim(task, spec, checkpoint), varying)


def _batch_loss(task: Task, gm: GainMap, spec: LossSpec, sim: Sim, varying=None):
    """make_loss's loss with every rollout run as ``sim`` says."""

    def loss(theta, scenarios, lam):
        gains = constrain(gm, theta)

        def one(scn):
            return rollout(task.plant, task.controller, gains, scn, sim)

        result = vmap_samples(one, scenarios, varying)
        per, track, effort = per_sample_loss(result, gains, spec, sim.horizon, lam)
        if spec.margin_weight:
            rates = start_rates(task, gains, scenarios, varying)
            per = per + spec.margin_weight * margin_penalty(rates, sim.dt, spec.margin)
        return aggregate(per, spec), LossAux(per, track, effort, jnp.sum(result.diverged))

    return loss


__all__ = [
    "EACH_STEP",
    "EFFORT",
    "NO_CHECKPOINT",
    "RISKS",
    "TRACKING",
    "LossAux",
    "LossSpec",
    "Task",
    "aggregate",
    "cvar",
    "effort_term",
    "loss_sim",
    "make_loss",
    "margin_penalty",
    "per_sample_loss",
    "sigma_penalty",
    "smooth_max",
    "start_rates",
    "tracking_term",
]
