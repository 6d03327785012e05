"""The controller interface shared by every law.

A controller is a frozen dataclass (hashable, so ``jit`` takes it as a static
argument) holding its *structure*: the nominal plant model and discrete
choices such as the smoothing function. Everything continuous travels as
data: the gains (a NamedTuple pytree, so ``jax.grad`` returns the same
structure) and the nominal parameters. Like optax's (init, update) pair:

    state = ctrl.init(gains, nominal, t0, q0, dq0)
    out = ctrl.output(gains, state, t, q, dq, ref, nominal)   # ControlOutput

``out.dstate`` is the time derivative of the controller's own state, which the
rollout integrates with the same RK4 step as the arm (GSMC's auxiliary error,
reading note 8). Stateless laws use ``()``.
"""

from __future__ import annotations

from typing import Any, NamedTuple

from jax import Array


class ControlOutput(NamedTuple):
    """tau: commanded joint torque (n,); dstate: d/dt of the controller state;
    surface: the law's own sliding or constraint variable (n,) for logging
    (sigma for GSMC, S for SMC, s for the robust law, de + gamma e otherwise)."""

    tau: Array
    dstate: Any
    surface: Array


def check_choice(field: str, value: str, choices) -> None:
    """Refuse an unknown discrete option at construction, naming the field."""
    if value not in choices:
        raise ValueError(f"{field}: unknown {value!r}; use one of {sorted(choices)}")


class Stateless:
    """Mixin for laws without a state of their own."""

    def init(self, gains, nominal, t0, q0, dq0):
        return ()
