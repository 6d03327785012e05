"""Reference trajectories with exact derivatives.

Each reference is a pytree of its parameters with ``__call__(t) -> RefPoint``,
so a scenario can hold any of them and ``vmap`` can batch their parameters.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import Array

from jgsmc.fastmath import sincos
from jgsmc.jointvec import JV, apply

# Parameters and results are (n,) arrays, or JVs inside the rollout (jgsmc.jointvec).


class RefPoint(NamedTuple):
    """Desired position, velocity and acceleration at one time, each (n,)."""

    q: Array
    dq: Array
    ddq: Array


class Sinusoid(NamedTuple):
    """q_d = offset + amplitude sin(frequency t + phase), per joint.

    The paper's Section 4.1 reference, Theta_d = [pi/18 sin t, pi/18 cos t],
    is amplitude = pi/18, frequency = 1, phase = [0, pi/2] (``paper_reference``).
    """

    amplitude: Array
    frequency: Array
    phase: Array
    offset: Array

    def __call__(self, t: Array) -> RefPoint:
        arg = self.frequency * t + self.phase
        s, c = _sincos(arg)
        w = self.frequency
        return RefPoint(
            q=self.offset + self.amplitude * s,
            dq=self.amplitude * w * c,
            ddq=-self.amplitude * w**2 * s,
        )


class Quintic(NamedTuple):
    """Rest-to-rest point-to-point move from ``start`` to ``goal`` over
    [t_start, t_start + duration], held at the ends (minimum-jerk quintic)."""

    start: Array
    goal: Array
    t_start: Array
    duration: Array

    def __call__(self, t: Array) -> RefPoint:
        s = apply(jnp.clip, (t - self.t_start) / self.duration, 0.0, 1.0)
        inside = apply(jnp.logical_and, t > self.t_start, t < self.t_start + self.duration)
        # s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5 and its first two derivatives.
        pos = s**3 * (10 - 15 * s + 6 * s**2)
        vel = apply(jnp.where, inside, 30 * s**2 * (1 - s) ** 2, 0.0) / self.duration
        acc = apply(jnp.where, inside, 60 * s * (1 - s) * (1 - 2 * s), 0.0) / self.duration**2
        delta = self.goal - self.start
        return RefPoint(q=self.start + delta * pos, dq=delta * vel, ddq=delta * acc)


def _sincos(arg):
    if isinstance(arg, JV):
        pairs = [sincos(a) for a in arg]
        return JV(s for s, _ in pairs), JV(c for _, c in pairs)
    return sincos(arg)


def paper_reference() -> Sinusoid:
    """Theta_d = [pi/18 sin t, pi/18 cos t] (Section 4.1)."""
    return Sinusoid(
        amplitude=jnp.full(2, jnp.pi / 18, dtype=float),
        frequency=jnp.ones(2),
        phase=jnp.array([0.0, jnp.pi / 2]),
        offset=jnp.zeros(2),
    )
