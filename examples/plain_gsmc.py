"""The paper's GSMC (Eqs. 10-18, the built-in's 'sat' boundary layer) written as a
user would: plain jax.numpy on (n,) arrays. It gives the built-in
``jgsmc.GSMC()``'s trajectories (tests/test_plain_arrays.py), and
benchmarks/plain_arrays.py times the two.
"""

from dataclasses import dataclass
from typing import Any

import jax.numpy as jnp

from jgsmc import TWO_LINK, GSMCGains
from jgsmc.controllers import ControlOutput
from jgsmc.controllers.gsmc import GSMCState


@dataclass(frozen=True)
class PlainGSMC:
    """plant: the nominal model."""

    plant: Any = TWO_LINK
    Gains = GSMCGains

    def init(self, gains, nominal, t0, q0, dq0):
        return GSMCState(q_a=q0, dq_a=dq0)  # the auxiliary ideal arm starts at the real one

    def output(self, gains, state, t, q, dq, ref, nominal):
        # The ideal controller (Eqs. 6-9 with A = I): u~ = D~ b + V~ dq + G~.
        e, de = q - ref.q, dq - ref.dq
        b = ref.ddq - gains.gamma * de - gains.kappa * (de + gains.gamma * e)
        u_ideal = self.plant.mass_matrix(nominal, q) @ b + self.plant.bias(nominal, q, dq)
        # The surface on the auxiliary error (Eq. 12) and the switching term (Eq. 18).
        sigma = (dq - state.dq_a) + gains.l * (q - state.q_a)
        sq = jnp.sum(sigma**2)  # ||sigma||, with gradient 0 (not NaN) at sigma = 0
        norm = jnp.where(sq > 0, jnp.sqrt(jnp.where(sq > 0, sq, 1.0)), 0.0)
        tau = u_ideal - gains.rho * sigma / jnp.maximum(norm, gains.zeta)
        return ControlOutput(tau=tau, dstate=GSMCState(state.dq_a, b), surface=sigma)
