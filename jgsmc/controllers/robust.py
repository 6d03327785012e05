"""The robust controller of Eq. 34 (Huang et al., 2021), in two forms (note 15).

tau = D~ (q''_d - Gamma de) +/- V~ (dq_d - Gamma e) + G~ - Kp e - Kd de
      - sigma (de + Gamma e) v^2
'textbook' takes '+', the Slotine-Li reference-velocity form (V~ times the
reference velocity dq_r = dq_d - Gamma e); 'printed' takes Eq. 34's '-'.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from jax import Array

from jgsmc.controllers.base import ControlOutput, Stateless, check_choice
from jgsmc.controllers.smc import FORMS
from jgsmc.linalg import matvec
from jgsmc.plants import TWO_LINK, Plant


class RobustGains(NamedTuple):
    """Gamma, Kp, Kd: (n,); sigma, v: () robust-term gains (Eq. 34)."""

    Gamma: Array
    Kp: Array
    Kd: Array
    sigma: Array
    v: Array


@dataclass(frozen=True)
class Robust(Stateless):
    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)
    plant: Plant = TWO_LINK
    form: str = "textbook"

    def __post_init__(self):
        check_choice("form", self.form, FORMS)

    def output(self, gains: RobustGains, state, t, q, dq, ref, nominal) -> ControlOutput:
        e, de = q - ref.q, dq - ref.dq
        s = de + gains.Gamma * e
        d = self.plant.mass_matrix(nominal, q)
        v_mat = self.plant.coriolis(nominal, q, dq)
        sign = -1.0 if self.form == "printed" else 1.0
        tau = (
            matvec(d, ref.ddq - gains.Gamma * de)
            + sign * matvec(v_mat, ref.dq - gains.Gamma * e)
            + self.plant.gravity(nominal, q)
            - gains.Kp * e
            - gains.Kd * de
            - gains.sigma * s * gains.v**2
        )
        return ControlOutput(tau=tau, dstate=(), surface=s)
