"""Zero torque: the arm moves freely (energy checks, free-response studies)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

from jgsmc.controllers.base import ControlOutput, Stateless
from jgsmc.jointvec import zeros_like


class NoGains(NamedTuple):
    """A law without gains."""


@dataclass(frozen=True)
class Passive(Stateless):
    per_scalar = True  # takes the rollout's per-scalar joint vectors (jgsmc.boundary)

    def output(self, gains, state, t, q, dq, ref, nominal) -> ControlOutput:
        return ControlOutput(tau=zeros_like(q), dstate=(), surface=zeros_like(q))
