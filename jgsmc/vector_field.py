"""The closed loop as an ODE right-hand side, for other integrators (diffrax, scipy).

``closed_loop(plant, law, gains, scenario)`` is the vector field that
``rollout`` integrates with its fixed-step RK4, Eq. 1 for the true arm with the
law's torque (clipped, through the actuator lag if the scenario has one) and
the law's own state, as ``f(t, y, args)``: diffrax's ``ODETerm`` signature.
Everything is plain arrays; the metric integrals are left out.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import Array

from jgsmc.scan import SimState, _clip_torque, _vector_field
from jgsmc.scenario import Scenario, static_true_params


class LoopState(NamedTuple):
    """y of the closed loop: the arm's q, dq (n,), the law's state (its pytree),
    and the torque at the joints with ``Scenario.torque_lag`` (else None)."""

    q: Array
    dq: Array
    ctrl: Any
    act: Any = None


def closed_loop(plant, law, gains, scenario: Scenario):
    """The closed loop's vector field ``f(t, y, args) -> dy/dt``.

    Args:
        plant: the true arm's model (a ``Plant`` or any ``PlantModel``).
        law: the controller (it carries its nominal model).
        gains: the law's gains pytree.
        scenario: a ``Scenario``; measurement noise is not applied.

    Returns:
        ``f`` with ``y`` and ``dy/dt`` ``LoopState``s; ``args`` is ignored
        (diffrax passes it). ``initial_loop_state`` gives ``y`` at t = 0.
    """
    p_static = static_true_params(scenario)

    def f(t, y: LoopState, args=None) -> LoopState:
        x = SimState(y.q, y.dq, y.ctrl, None, y.act)
        t = jnp.asarray(t, jnp.result_type(y.q))
        dx, _ = _vector_field(plant, law, gains, scenario, p_static, 0.0, None, None, t, x)
        return LoopState(dx.q, dx.dq, dx.ctrl, dx.act)

    return f


def initial_loop_state(plant, law, gains, scenario: Scenario) -> LoopState:
    """``y`` at t = 0, as ``rollout`` starts: the scenario's q0, dq0, the law's
    ``init`` and, with a torque lag, the law's clipped torque at t = 0."""
    q0, dq0 = scenario.q0, scenario.dq0
    y0 = LoopState(q0, dq0, law.init(gains, scenario.nominal, 0.0, q0, dq0))
    if scenario.torque_lag is None:
        return y0
    t0 = jnp.zeros((), jnp.result_type(q0))
    out = law.output(gains, y0.ctrl, t0, q0, dq0, scenario.reference(t0), scenario.nominal)
    return y0._replace(act=_clip_torque(scenario, out.tau))


__all__ = ["LoopState", "closed_loop", "initial_loop_state"]
