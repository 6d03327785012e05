"""The closed-loop vector field and the jitted fixed-step RK4 rollout (``lax.scan``).

``jgsmc.segmented`` runs the same loop in segments (``jgsmc.segments``).

``rollout`` is pure: plant and controller are static (hashable) structure;
gains and scenario are pytrees of arrays. So ``jax.vmap`` over a batched
scenario is a Monte-Carlo study and ``jax.grad`` with respect to gains is
tuning, through the same function.
"""

from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
from jax import Array

from jgsmc.boundary import per_scalar_law, per_scalar_plant
from jgsmc.controllers.base import ControlOutput, HasDiagnostics
from jgsmc.fastmath import fence_tangents
from jgsmc.integrators import STEPPERS, tied
from jgsmc.jointvec import apply, largest, split, split_leaves, stack_last, stack_tree
from jgsmc.linalg import spd_solve
from jgsmc.metrics import (
    Integrals,
    Metrics,
    StepStats,
    init_stats,
    integrands,
    summarize,
    update_stats,
    zero_integrals,
)
from jgsmc.plants.base import Plant
from jgsmc.scenario import Scenario, external_torque, modulate_masses, static_true_params
from jgsmc.sim import Sim, check_sim

INT32_MAX = 2**31 - 1


class SimState(NamedTuple):
    """What RK4 integrates: the arm, the controller's own state, the metric
    integrals, and with ``Scenario.torque_lag`` the torque at the joints."""

    q: Array
    dq: Array
    ctrl: Any
    cost: Integrals
    act: Any = None


class StepAux(NamedTuple):
    """Values at a step's start, for statistics and the saved trajectory."""

    q_ref: Array
    e: Array
    tau: Array
    surface: Array
    inside: Array
    margin: Array


class Trajectory(NamedTuple):
    """Decimated trajectory, leading axis = saved time points (t from 0 to T)."""

    t: Array
    q: Array
    dq: Array
    q_ref: Array
    e: Array
    tau: Array
    surface: Array


class Result(NamedTuple):
    """traj: ``Trajectory`` or None (save_every=None); metrics: ``Metrics``;
    final: the ``SimState`` at T; diverged: bool (); diverged_time: first time
    the state was non-finite or beyond the blow-up bound (NaN if never)."""

    traj: Trajectory | None
    metrics: Metrics
    final: SimState
    diverged: Array
    diverged_time: Array


def _vector_field(plant, controller, gains, scn, p_static, t_window, noise, held, t, x):
    """d/dt of ``SimState`` (Eq. 1 for the true arm, the controller's own state,
    the metric integrands). ``held`` replaces the control for a sampled-and-held
    (digital) controller; ``noise`` is added to what the controller measures.
    Per-joint quantities are JVs inside ``rollout`` and (n,) arrays when called
    on arrays (the scipy cross-check)."""
    x = _fence_cotangents(x)
    ref = scn.reference(t)
    if held is None:
        # Without noise the controller sees x.q itself, so XLA can share the
        # trigonometry of q between the nominal model and the true arm.
        q_m, dq_m = (x.q, x.dq) if noise is None else (x.q + noise[0], x.dq + noise[1])
        out = controller.output(gains, x.ctrl, t, q_m, dq_m, ref, scn.nominal)
    else:
        out = held
    tau, d_act = _actuator(scn, out.tau, x.act)
    p = modulate_masses(p_static, scn.uncertainty, t)
    d = plant.mass_matrix(p, x.q)
    rhs = tau - plant.bias(p, x.q, x.dq) - external_torque(scn, t, x.dq)
    ddq, d_inv_tau = spd_solve(d, (rhs, tau))  # one factor, two right-hand sides
    e = x.q - ref.q
    dx = SimState(x.dq, ddq, out.dstate, integrands(t, e, tau, d_inv_tau, t_window), d_act)
    return dx, FieldAux(out, ref.q, e, tau, ddq, d)


def _fence_cotangents(x: SimState) -> SimState:
    """``x`` unchanged, with the cotangents of what the field reads (the state of
    the arm, the law and the actuator) computed once each in reverse mode.

    Each RK4 stage's state feeds the field and the next stage's state, so its
    cotangent is a sum that XLA:CPU copies into every loop that reads it, and
    the copies multiply through the four stages. Fenced
    (``fastmath.fence_tangents``), each cotangent is computed once and the
    backward sweep runs fewer ops per step (docs/performance.md#gradient counts
    them). The forward pass is unchanged.
    """
    q, dq, ctrl, act = fence_tangents((x.q, x.dq, x.ctrl, x.act))
    return x._replace(q=q, dq=dq, ctrl=ctrl, act=act)


def _actuator(scn, tau_law, act):
    """(the torque at the joints, d/dt of the lag state): the law's torque clipped
    to the limits, then, with ``Scenario.torque_lag``, through the first-order
    lag T dtau/dt = tau_c - tau (the metrics and the saved trajectory see the
    torque the joints get)."""
    tau_c = _clip_torque(scn, tau_law)
    if scn.torque_lag is None:
        return tau_c, None
    return act, (tau_c - act) / scn.torque_lag


def _clip_torque(scn, tau):
    return apply(jnp.clip, tau, -scn.tau_max, scn.tau_max)


class FieldAux(NamedTuple):
    """What one field evaluation passes on for the step's statistics."""

    out: ControlOutput
    q_ref: Any
    e: Any
    tau: Any
    ddq: Any
    d_true: Any


def _step_aux(controller, gains, x: SimState, a: FieldAux) -> StepAux:
    """The step-start values; the law's diagnostics (GSMC's Eq. 16 margin) are
    evaluated here once per step, not at every RK4 stage."""
    if isinstance(controller, HasDiagnostics):
        inside, margin = controller.diagnostics(gains, x.ctrl, a.out, x.dq, a.ddq, a.d_true)
    else:
        dtype = jnp.result_type(x.q[0])
        inside, margin = jnp.zeros((), bool), jnp.full((), jnp.nan, dtype)
    return StepAux(a.q_ref, a.e, a.tau, a.out.surface, inside, margin)


class Sampled(NamedTuple):
    """A sampled-and-held law's carry (``Control(period > 1)`` or ``delay > 0``):
    the output the arm gets until the next sample, and the torques computed at
    the last ``delay`` samples, newest first, not yet applied."""

    out: ControlOutput
    queue: tuple


def _sample_and_hold(control, law, k, sampled):
    """The law's output over step k, and the new carry: evaluated at every
    ``period``-th step and held in between (a digital controller at T_c =
    period dt); its torque reaches the arm ``delay`` samples later (the
    controller's own state is not delayed)."""
    if sampled is None:  # a sample every step, applied at once
        return law(), None

    def sample(old: Sampled) -> Sampled:
        out = law()
        if not control.delay:
            return Sampled(out, ())
        applied = out._replace(tau=old.queue[-1])
        return Sampled(applied, (out.tau,) + old.queue[:-1])

    sampled = jax.lax.cond(k % control.period == 0, sample, lambda old: old, sampled)
    return sampled.out, sampled


def _is_bad(x: SimState, blowup) -> Array:
    big = jnp.maximum(largest(abs(x.q)), largest(abs(x.dq)))
    return ~(big <= blowup)  # also True for NaN


def _measurement_noise(scn: Scenario, k, n, dtype):
    key = jax.random.fold_in(jax.random.wrap_key_data(scn.key), k)
    z = jax.random.normal(key, (2, n), dtype)
    return split(z[0]) * scn.uncertainty.noise_q, split(z[1]) * scn.uncertainty.noise_dq


def _per_scalar(scenario: Scenario, gains, n: int):
    """The scenario (minus its PRNG key) and the gains with every (n,) leaf a JV."""
    scn = scenario._replace(
        nominal=split_leaves(scenario.nominal, n),
        uncertainty=split_leaves(scenario.uncertainty, n),
        reference=split_leaves(scenario.reference, n),
        q0=split(scenario.q0),
        dq0=split(scenario.dq0),
        tau_max=split(scenario.tau_max),
        torque_lag=None if scenario.torque_lag is None else split(scenario.torque_lag),
    )
    return scn, split_leaves(gains, n)


def rollout(plant: Plant, controller, gains, scenario: Scenario, sim: Sim) -> Result:
    """Simulate the closed loop for ``sim.steps`` fixed steps of ``sim.dt``.

    Jitted: ``plant``, ``controller`` and ``sim``'s structure are static;
    ``sim.dt``, ``sim.t_window`` and ``sim.blowup`` are traced, so changing
    them does not recompile. Time is ``k dt`` from the step index, never
    accumulated.

    Args:
        plant: the true arm's model (a ``Plant``).
        controller: a law from ``jgsmc.controllers`` (it carries its own
            nominal model).
        gains: that law's gains pytree.
        scenario: a ``Scenario`` pytree (nominal arm, uncertainty, reference,
            initial state).
        sim: a ``Sim``: step, steps, window and the option groups.

    Returns:
        A ``Result``: the decimated ``Trajectory`` (None with
        ``SaveAt(every=None)``), ``Metrics``, the final ``SimState``, and the
        divergence flag and time.
    """
    check_sim(sim)
    if sim.steps > INT32_MAX:
        raise ValueError(
            f"Sim.steps: {sim.steps} is past rollout's int32 step index; run it in "
            "segments (jgsmc.segments) with x64 enabled"
        )
    static, traced = split_sim(sim)
    return _rollout(plant, controller, static, gains, scenario, *traced)


def split_sim(sim: Sim):
    """(the static structure of ``sim``, its traced fields)."""
    return sim._replace(dt=None, t_window=None, blowup=None), (sim.dt, sim.t_window, sim.blowup)


@partial(jax.jit, static_argnums=(0, 1, 2))
def _rollout(plant, controller, static: Sim, gains, scenario, dt, t_window, blowup) -> Result:
    loop = make_loop(plant, controller, static, gains, scenario, dt, t_window, blowup)
    ck = static.checkpoint
    carry, traj = _scan_steps(
        loop.step,
        loop.init(jnp.int32),
        static.steps,
        static.save.every,
        static.solver.unroll,
        int(ck.segment),
    )
    return loop.finish(*carry, None if traj is None else stack_last(traj))


class Loop(NamedTuple):
    """The closed loop of one rollout, traced: ``step(carry, k)`` is one scan step;
    ``init(index dtype)`` the carry ``(SimState, StepStats, Sampled or None)``
    at t = 0; ``finish(*carry, saved)`` the ``Result`` from the last carry and
    the saved step-start values (stacked)."""

    step: Any
    init: Any
    finish: Any


def make_loop(plant, controller, static: Sim, gains, scenario, dt, t_window, blowup) -> Loop:
    noisy, hold = static.control.measurement_noise, static.control.held
    dtype = jnp.result_type(scenario.q0)
    n = scenario.q0.shape[-1]
    dt = jnp.asarray(dt, dtype)
    # A law or arm written on plain arrays gets arrays (jgsmc.boundary).
    plant, controller = per_scalar_plant(plant), per_scalar_law(controller)
    # Per scalar from here on (jgsmc.jointvec): each joint quantity is its own
    # scalar, so under vmap every intermediate of a step is one [B] array.
    p_static = split_leaves(static_true_params(scenario), n)
    scenario, gains = _per_scalar(scenario, gains, n)
    stepper = STEPPERS[static.solver.method]
    if static.checkpoint.stages:  # check_sim: only with 'rk4-loop'
        stepper = partial(stepper, checkpoint_stages=True)
    field = partial(_vector_field, plant, controller, gains, scenario, p_static, t_window)

    def step(carry, k):
        x, stats, sampled = carry
        t = k * dt
        noise = _measurement_noise(scenario, k, n, dtype) if noisy else None
        held = None
        if hold:

            def law():
                return field(noise, None, t, x)[1].out

            held, sampled = _sample_and_hold(static.control, law, k, sampled)
        x_new, field_aux = stepper(partial(field, noise, held), t, x, dt)
        aux = _step_aux(controller, gains, x, field_aux)
        bad = _is_bad(x_new, blowup)
        stats = update_stats(stats, k, t, t_window, aux.e, aux.tau, aux.inside, aux.margin, bad)
        return (x_new, stats, sampled), (t, x.q, x.dq, aux)

    def init(index_dtype):
        ctrl0 = controller.init(gains, scenario.nominal, 0.0, scenario.q0, scenario.dq0)
        cost0 = split_leaves(zero_integrals(n, dtype), n)
        lagged = scenario.torque_lag is not None
        # The lag state's slot gets q0 as a placeholder: the law's output does not read it.
        x0 = SimState(scenario.q0, scenario.dq0, ctrl0, cost0, scenario.q0 if lagged else None)
        stats0 = split_leaves(init_stats(n, dtype), n)
        sampled_law = hold and (static.control.period > 1 or static.control.delay)
        sampled = None
        if lagged or sampled_law:
            out0 = field(None, None, jnp.zeros((), dtype), x0)[1].out  # the law at t = 0
        if lagged:
            # The lag starts at the law's (clipped) torque at t = 0: the arm is not
            # dropped while the actuator winds up.
            x0 = x0._replace(act=_clip_torque(scenario, out0.tau))
        if sampled_law:
            sampled = Sampled(out0, (out0.tau,) * static.control.delay)
        carry0 = x0, stats0._replace(bad_step=jnp.asarray(-1, index_dtype)), sampled
        return tied(carry0, gains, scenario)

    def finish(x_final, stats, sampled, saved):
        # The end point: one more field evaluation, for the trajectory and the stats.
        steps = static.steps
        t_end = steps * dt
        aux_end = _step_aux(controller, gains, x_final, field(None, None, t_end, x_final)[1])
        stats = stats._replace(
            max_e=apply(jnp.maximum, stats.max_e, abs(aux_end.e)),
            max_e_window=apply(jnp.maximum, stats.max_e_window, abs(aux_end.e)),
        )
        has_surface = isinstance(controller, HasDiagnostics)
        metrics = summarize(x_final.cost, stats, aux_end.e, t_end, t_window, steps, has_surface)
        x_final, aux_end = stack_tree((x_final, aux_end))
        traj = None if saved is None else _to_trajectory(saved, t_end, x_final, aux_end)
        diverged_time = jnp.where(stats.bad_step >= 0, (stats.bad_step + 1) * dt, jnp.nan)
        return Result(traj, metrics, x_final, metrics.diverged, diverged_time)

    return Loop(step, init, finish)


def _scan_steps(step, carry0, steps, save_every, unroll, remat):
    """Run ``steps`` steps checkpointed as ``remat`` says (0: not at all; 1: each
    step); keep the step-start values of every ``save_every``-th.

    remat > 1: an outer scan over checkpointed segments of ``remat`` steps. Its
    reverse pass recomputes one segment at a time, keeping that segment's
    intermediates, so memory is (steps / remat) carries + remat steps' worth of
    intermediates."""
    ks = jnp.arange(steps, dtype=jnp.int32)  # rollout refuses steps past int32
    if remat <= 1:
        return scan_block(jax.checkpoint(step) if remat else step, carry0, ks, save_every, unroll)

    def segment(carry, ks_segment):
        return scan_block(step, carry, ks_segment, save_every, unroll)

    carry, traj = jax.lax.scan(jax.checkpoint(segment), carry0, ks.reshape(-1, remat))
    if traj is not None:
        traj = jax.tree.map(lambda a: a.reshape(-1, *a.shape[2:]), traj)
    return carry, traj


def scan_block(step, carry0, ks, save_every, unroll):
    """Steps ``ks`` in one scan; the saved values of every ``save_every``-th step."""
    if save_every is None:
        carry, _ = jax.lax.scan(lambda c, k: (step(c, k)[0], None), carry0, ks, unroll=unroll)
        return carry, None
    if save_every == 1:
        return jax.lax.scan(step, carry0, ks, unroll=unroll)

    def block(carry, ks_block):
        def inner(c, k):
            new_carry, saved = step(c[0], k)
            first = k == ks_block[0]
            kept = jax.tree.map(lambda a, b: jnp.where(first, a, b), saved, c[1])
            return (new_carry, kept), None

        shapes = jax.eval_shape(lambda: step(carry, ks_block[0])[1])
        template = jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), shapes)
        (carry, kept), _ = jax.lax.scan(inner, (carry, template), ks_block, unroll=unroll)
        return carry, kept

    return jax.lax.scan(block, carry0, ks.reshape(-1, save_every))


def _to_trajectory(traj, t_end, x_final: SimState, aux_end: StepAux) -> Trajectory:
    t, q, dq, aux = traj

    def cat(a, b):
        return jnp.concatenate([a, b[None]], axis=0)

    return Trajectory(
        t=cat(t, t_end),
        q=cat(q, x_final.q),
        dq=cat(dq, x_final.dq),
        q_ref=cat(aux.q_ref, aux_end.q_ref),
        e=cat(aux.e, aux_end.e),
        tau=cat(aux.tau, aux_end.tau),
        surface=cat(aux.surface, aux_end.surface),
    )


__all__ = [
    "ControlOutput",
    "Loop",
    "Metrics",
    "Result",
    "SimState",
    "StepStats",
    "Trajectory",
    "make_loop",
    "rollout",
    "scan_block",
    "split_sim",
]
