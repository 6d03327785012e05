"""Running metric integrals and per-step statistics, and the summary built from them.

Integrals (IAE, ISE, ITAE, effort, Udwadia-Kalaba cost) are part of the RK4
state, so they are integrated to the same order as the arm and need no saved
trajectory. Extremes, total variation and counts are updated once per step
from the step-start values. Angles are reported in degrees.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jgsmc.jointvec import apply, stack_tree, total
from jgsmc.linalg import safe_sqrt

DEG = 180.0 / jnp.pi


class Integrals(NamedTuple):
    """Running integrals (radians inside): per joint (n,) unless noted."""

    iae: Array  # int |e| dt
    ise: Array  # int e^2 dt
    itae: Array  # int t |e| dt
    ise_window: Array  # int_{t >= t_window} e^2 dt
    effort: Array  # () int ||tau||^2 dt
    uk_cost: Array  # () int tau^T D^-1 tau dt (true D), Udwadia-Kalaba's cost


def integrands(t, e, tau, d_inv_tau, t_window) -> Integrals:
    """d/dt of the integrals; e, tau, d_inv_tau: (n,) arrays or JVs."""
    abs_e, e2 = abs(e), e * e
    late = t >= t_window
    return Integrals(
        iae=abs_e,
        ise=e2,
        itae=t * abs_e,
        ise_window=apply(lambda x: jnp.where(late, x, 0.0), e2),
        effort=total(tau * tau),
        uk_cost=total(tau * d_inv_tau),
    )


def zero_integrals(n: int, dtype) -> Integrals:
    z, s = jnp.zeros(n, dtype), jnp.zeros((), dtype)
    return Integrals(iae=z, ise=z, itae=z, ise_window=z, effort=s, uk_cost=s)


class StepStats(NamedTuple):
    """Per-step running statistics (the scan carry besides the state)."""

    max_e: Array  # (n,) max |e|
    max_e_window: Array  # (n,) max |e| for t >= t_window
    peak_tau: Array  # (n,) max |tau|
    tv_tau: Array  # (n,) sum |tau_k - tau_{k-1}|
    prev_tau: Array  # (n,)
    in_region: Array  # () steps with ||sigma|| <= zeta (GSMC)
    eq16_ok: Array  # () steps where Eq. 16's bound held (GSMC)
    eq16_min: Array  # () smallest Eq. 16 margin seen (GSMC)
    bad_step: Array  # () first step with a non-finite or blown-up state, -1 if none


def init_stats(n: int, dtype) -> StepStats:
    z = jnp.zeros(n, dtype)
    return StepStats(
        max_e=z,
        max_e_window=z,
        peak_tau=z,
        tv_tau=z,
        prev_tau=z,
        in_region=jnp.zeros((), dtype),
        eq16_ok=jnp.zeros((), dtype),
        eq16_min=jnp.asarray(jnp.inf, dtype),
        bad_step=jnp.asarray(-1, jnp.int32),
    )


def update_stats(s: StepStats, k, t, t_window, e, tau, inside, margin, bad) -> StepStats:
    """One step's statistics; per-joint fields are (n,) arrays or JVs, like e and tau."""
    abs_e, late = abs(e), t >= t_window
    return StepStats(
        max_e=apply(jnp.maximum, s.max_e, abs_e),
        max_e_window=apply(
            lambda m, a: jnp.where(late, jnp.maximum(m, a), m), s.max_e_window, abs_e
        ),
        peak_tau=apply(jnp.maximum, s.peak_tau, abs(tau)),
        tv_tau=s.tv_tau + apply(lambda d: jnp.where(k > 0, d, 0.0), abs(tau - s.prev_tau)),
        prev_tau=tau,
        in_region=s.in_region + inside,
        eq16_ok=s.eq16_ok + (margin >= 0),
        eq16_min=jnp.minimum(s.eq16_min, margin),
        bad_step=jnp.where((s.bad_step < 0) & bad, k, s.bad_step).astype(s.bad_step.dtype),
    )


class Metrics(NamedTuple):
    """Summary of one rollout. Tracking errors in degrees, per joint (n,).

    rms, max, final: over the whole run; rms_window, max_window: t >= t_window.
    iae [deg s], ise [deg^2 s], itae [deg s^2]; effort = int ||tau||^2 dt
    [N^2 m^2 s]; uk_cost = int tau^T D^-1 tau dt; peak_tau [N m] (n,);
    chattering = total variation of tau per second [N m / s] (n,);
    sigma_in_zeta: fraction of steps with ||sigma|| <= zeta; eq16_held:
    fraction of steps where Eq. 16's bound on rho held; eq16_margin: its
    smallest margin (NaN for laws without a sliding surface of that kind);
    diverged: the state went non-finite or past the blow-up bound.
    """

    rms: Array
    rms_window: Array
    max: Array
    max_window: Array
    final: Array
    iae: Array
    ise: Array
    itae: Array
    effort: Array
    uk_cost: Array
    peak_tau: Array
    chattering: Array
    sigma_in_zeta: Array
    eq16_held: Array
    eq16_margin: Array
    diverged: Array


def summarize(
    ints: Integrals, stats: StepStats, e_final, horizon, t_window, steps, has_surface: bool
) -> Metrics:
    """Turn the accumulated integrals and statistics into ``Metrics`` (arrays)."""
    ints, stats, e_final = stack_tree((ints, stats, e_final))
    nan = jnp.full((), jnp.nan, ints.effort.dtype)
    frac = (lambda c: c / steps) if has_surface else (lambda c: nan)
    return Metrics(
        rms=DEG * safe_sqrt(ints.ise / horizon),
        rms_window=DEG * safe_sqrt(ints.ise_window / (horizon - t_window)),
        max=DEG * stats.max_e,
        max_window=DEG * stats.max_e_window,
        final=DEG * jnp.abs(e_final),
        iae=DEG * ints.iae,
        ise=DEG**2 * ints.ise,
        itae=DEG * ints.itae,
        effort=ints.effort,
        uk_cost=ints.uk_cost,
        peak_tau=stats.peak_tau,
        chattering=stats.tv_tau / horizon,
        sigma_in_zeta=frac(stats.in_region),
        eq16_held=frac(stats.eq16_ok),
        eq16_margin=stats.eq16_min if has_surface else nan,
        diverged=stats.bad_step >= 0,
    )
