"""The generalized sliding mode controller, Eqs. 10-18.

u = u~ + u^ (Eq. 17): the ideal controller on the nominal model plus a
continuous sliding-mode term on the generalized surface sigma = de + l e
(Eq. 12) of the auxiliary error e = Theta - Theta_a (Eq. 10, with the sign of
Eq. 22: real minus ideal, reading note 9).

The auxiliary ideal arm is evaluated at the real state (Eqs. 14, 22, reading
note 8): eps'' = q''_real - q''_nominal(q, dq, u~). The controller integrates
it as its own state (q_a, dq_a) with dq_a' = q''_nominal(q, dq, u~), from
q_a(0) = q(0), dq_a(0) = dq(0) so that eps(0) = deps(0) = 0; it needs no
acceleration measurement.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jgsmc.controllers.base import ControlOutput, check_choice
from jgsmc.controllers.ideal import IdealGains, tracking_torque
from jgsmc.controllers.smoothing import SMOOTHING, safe_norm
from jgsmc.fastmath import fence_tangents
from jgsmc.jointvec import largest, smallest
from jgsmc.linalg import materialise, max_eigenvalue_sym, spd_solve
from jgsmc.plants import TWO_LINK, Plant


class GSMCGains(NamedTuple):
    """gamma, kappa: the ideal controller's (n,) gains (Eq. 6, reading note 6);
    l: sliding-surface gain (n,) (Eq. 12); rho: per-joint switching gain (n,)
    (Eq. 18, a matrix diag{...} in the paper, note 11); zeta: boundary width ()."""

    gamma: Array
    kappa: Array
    l: Array  # noqa: E741 - the paper's symbol
    rho: Array
    zeta: Array


class GSMCState(NamedTuple):
    """Position and velocity of the auxiliary ideal arm, (n,) each."""

    q_a: Array
    dq_a: Array


@dataclass(frozen=True)
class GSMC:
    """smoothing: 'linear' (Eq. 18 as printed), 'sat' (boundary layer on
    ||sigma||) or 'tanh'. Inside ||sigma|| <= zeta, 'linear' and 'sat' agree."""

    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)

    plant: Plant = TWO_LINK
    smoothing: str = "sat"

    def __post_init__(self):
        check_choice("smoothing", self.smoothing, SMOOTHING)

    def init(self, gains, nominal, t0, q0, dq0) -> GSMCState:
        return GSMCState(q_a=q0, dq_a=dq0)

    def switching(self, gains: GSMCGains, sigma: Array) -> Array:
        """u^ = -rho smooth(sigma / zeta), Eq. 18."""
        return -gains.rho * SMOOTHING[self.smoothing](sigma, gains.zeta)

    def output(self, gains: GSMCGains, state: GSMCState, t, q, dq, ref, nominal):
        ideal = IdealGains(gamma=gains.gamma, kappa=gains.kappa)
        u_ideal, ddq_nominal, _ = tracking_torque(self.plant, ideal, nominal, q, dq, ref)
        eps, deps = q - state.q_a, dq - state.dq_a
        # sigma feeds the switching term (Eq. 18) through its norm and each
        # component: its cotangent is computed once (fence_tangents), not in every
        # kernel of the backward sweep that reads it (docs/performance.md#gradient).
        sigma = fence_tangents(deps + gains.l * eps)
        tau = u_ideal + self.switching(gains, sigma)
        # tau feeds several loops of the RK4 step (the solve, the integrands, the
        # next stage): computed once (linalg.materialise); q''_nominal already is.
        tau = materialise(tau, q[0])
        return ControlOutput(tau=tau, dstate=GSMCState(state.dq_a, ddq_nominal), surface=sigma)

    def loop_rates(self, gains: GSMCGains, d_true: Array) -> Array:
        """The closed loop's rates [1/s] for a mass matrix d_true, (3n + 1,).

        gamma and kappa: the poles of the ideal controller's error dynamics
        (Eq. 6 with Baumgarte's kappa, e'' + (gamma + kappa) e' + gamma kappa e
        = 0); l: the auxiliary error's decay on the surface (Eq. 12); and the
        boundary layer: inside ||sigma|| <= zeta, Eq. 18 gives sigma' = -D^-1
        diag(rho) sigma / zeta + ..., whose fastest rate is the largest
        eigenvalue of diag(rho)^1/2 D^-1 diag(rho)^1/2 over zeta.
        """
        r = jnp.sqrt(gains.rho)
        layer = max_eigenvalue_sym(r[:, None] * spd_solve(d_true, jnp.diag(r))) / gains.zeta
        return jnp.concatenate([gains.gamma, gains.kappa, gains.l, layer[None]])

    def diagnostics(self, gains, state, out, dq, ddq_true, d_true):
        """(||sigma|| <= zeta, Eq. 16's margin) at one instant.

        Delta q'' (Eq. 14) = eps'' - D^-1 u^ (Eq. 22). The margin is
        lambda_min(D^-1) min(rho) - (||Delta q''|| + max(l) ||deps||): Eq. 16
        holds while it is >= 0 (rho and l diagonal, so the scalar bound uses
        their extreme entries).
        """
        sigma = out.surface
        inside = safe_norm(sigma) <= gains.zeta
        u_hat = self.switching(gains, sigma)
        delta_ddq = ddq_true - out.dstate.dq_a - spd_solve(d_true, u_hat)
        lam_min = 1.0 / max_eigenvalue_sym(d_true)
        deps = dq - state.dq_a
        need = safe_norm(delta_ddq) + largest(gains.l) * safe_norm(deps)
        return inside, lam_min * smallest(gains.rho) - need
