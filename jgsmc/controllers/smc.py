"""Conventional sliding mode control, Eq. 33, in two forms (reading notes 14, 16).

'printed':  tau = D~ C dq - D~ K S - eta sat(S / phi), exactly Eq. 33: it feeds
            back the joint velocity, not the error, and has no gravity term.
'textbook': tau = D~ (q''_d - C de - K S) + V~ dq + G~ - eta sat(S / phi), the
            standard law for the surface S = C e + de.
sat has no printed width; phi = 1 is the unit-width reading.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from jax import Array

from jgsmc.controllers.base import ControlOutput, Stateless, check_choice
from jgsmc.controllers.smoothing import sat
from jgsmc.linalg import matvec
from jgsmc.plants import TWO_LINK, Plant


class SMCGains(NamedTuple):
    """C, K: (n,) surface and reaching gains; eta: () switching gain; phi: () sat width."""

    C: Array
    K: Array
    eta: Array
    phi: Array


FORMS = ("textbook", "printed")


@dataclass(frozen=True)
class SMC(Stateless):
    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)
    plant: Plant = TWO_LINK
    form: str = "textbook"

    def __post_init__(self):
        check_choice("form", self.form, FORMS)

    def output(self, gains: SMCGains, state, t, q, dq, ref, nominal) -> ControlOutput:
        e, de = q - ref.q, dq - ref.dq
        s = gains.C * e + de
        d = self.plant.mass_matrix(nominal, q)
        switch = gains.eta * sat(s, gains.phi)
        if self.form == "printed":
            tau = matvec(d, gains.C * dq - gains.K * s) - switch
        else:
            acc = ref.ddq - gains.C * de - gains.K * s
            tau = matvec(d, acc) + self.plant.bias(nominal, q, dq) - switch
        return ControlOutput(tau=tau, dstate=(), surface=s)
