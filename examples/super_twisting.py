"""A super-twisting sliding-mode law with a state of its own, written as a user
would: plain jax.numpy on (n,) arrays. A config names it as

    [[controller]]
    law = "super_twisting:SuperTwisting"
    gains = { lam = [...], k1 = [...], k2 = [...], phi = ... }

With e = q - q_d and the surface s = de + lam e (the paper's sigma of Eq. 12
built on the tracking error instead of the auxiliary one), the nominal model
D~, V~ dq + G~ (the paper's tilde quantities, Eq. 4) turns the arm into
s' = w + (what the nominal model gets wrong), and the super-twisting input is

    w = -k1 |s|^(1/2) sgn(s) + v,    v' = -k2 sgn(s),

the torque tau = D~ (q''_d - lam de + w) + V~ dq + G~. The integral v is the
law's state: ``init`` starts it at 0 and ``output`` returns v' as ``dstate``;
the rollout integrates it with the arm. sgn is smoothed to tanh(s / phi), and
|s|^(1/2) to (s^2 + phi^2)^(1/4), so the law is differentiable everywhere (a
gradient through sqrt(|s|) would be infinite at s = 0).
"""

from dataclasses import dataclass
from typing import Any, NamedTuple

import jax.numpy as jnp

from jgsmc import TWO_LINK
from jgsmc.controllers import ControlOutput


class SuperTwistingGains(NamedTuple):
    """lam: surface slope (n,) [1/s]; k1: proportional gain (n,); k2: integral
    gain (n,); phi: the smoothing width of sgn, () [rad/s]."""

    lam: Any
    k1: Any
    k2: Any
    phi: Any


@dataclass(frozen=True)
class SuperTwisting:
    """plant: the nominal model (a config puts its [plant] here)."""

    plant: Any = TWO_LINK
    Gains = SuperTwistingGains  # what a config's gains table is mapped onto

    def init(self, gains, nominal, t0, q0, dq0):
        return jnp.zeros_like(q0)  # v(0) = 0

    def output(self, gains, v, t, q, dq, ref, nominal):
        e, de = q - ref.q, dq - ref.dq
        s = de + gains.lam * e
        sgn = jnp.tanh(s / gains.phi)
        root = (s**2 + gains.phi**2) ** 0.25
        w = -gains.k1 * root * sgn + v
        d = self.plant.mass_matrix(nominal, q)
        tau = d @ (ref.ddq - gains.lam * de + w) + self.plant.bias(nominal, q, dq)
        return ControlOutput(tau=tau, dstate=-gains.k2 * sgn, surface=s)
