"""Computed-torque PD: tau = D~ (q''_d - Kd de - Kp e) + V~ dq + G~.

The textbook model-based baseline: exact linearisation on the nominal model,
so every difference from GSMC is what the sliding term buys under uncertainty.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from jax import Array

from jgsmc.controllers.base import ControlOutput, Stateless
from jgsmc.linalg import matvec
from jgsmc.plants import TWO_LINK, Plant


class PDGains(NamedTuple):
    """kp, kd: (n,) proportional and derivative gains on e = q - q_d."""

    kp: Array
    kd: Array


@dataclass(frozen=True)
class ComputedTorquePD(Stateless):
    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)
    plant: Plant = TWO_LINK

    def output(self, gains: PDGains, state, t, q, dq, ref, nominal) -> ControlOutput:
        e, de = q - ref.q, dq - ref.dq
        acc = ref.ddq - gains.kd * de - gains.kp * e
        tau = matvec(self.plant.mass_matrix(nominal, q), acc) + self.plant.bias(nominal, q, dq)
        return ControlOutput(tau=tau, dstate=(), surface=de + (gains.kp / gains.kd) * e)
