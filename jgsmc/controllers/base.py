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

from typing import Any, NamedTuple, Protocol, runtime_checkable

from jax import Array


class ControlOutput(NamedTuple):
    """tau: commanded joint torque (n,); dstate: d/dt of the controller state;
    surface: the law's own sliding or constraint variable (n,) for logging
    (sigma for GSMC, S for SMC, s for the robust law, de + gamma e otherwise)."""

    tau: Array
    dstate: Any
    surface: Array


@runtime_checkable
class Controller(Protocol):
    """What ``rollout`` needs of a law. Implement it as a frozen dataclass (hashable:
    ``jit`` takes the controller as a static argument) holding structure only."""

    def init(self, gains, nominal, t0, q0, dq0) -> Any:
        """The law's own state at t0 (``()`` for a stateless law)."""

    def output(self, gains, state, t, q, dq, ref, nominal) -> ControlOutput:
        """The torque, the state's time derivative and the logged surface.

        q, dq, ref's fields and the gains' per-joint leaves are (n,) arrays,
        ``state`` is what ``init`` returned (its derivative ``dstate`` has the
        same structure and shapes), ``nominal`` the scenario's nominal
        parameters; write the law in plain ``jax.numpy``. ``tau`` and
        ``surface`` are (n,) arrays. (The built-in laws set ``per_scalar =
        True``: they also take the rollout's internal per-scalar form,
        ``jgsmc.boundary``; leave it unset.)
        """


@runtime_checkable
class HasDiagnostics(Protocol):
    """A law with a sliding surface of GSMC's kind: feeds the ``sigma_in_zeta``
    and Eq. 16 metrics (otherwise they are NaN)."""

    def diagnostics(self, gains, state, out, dq, ddq_true, d_true) -> tuple[Array, Array]:
        """(inside the boundary layer, Eq. 16's margin) at one instant."""


@runtime_checkable
class HasLoopRates(Protocol):
    """A law that can say its closed loop's rates (the tuning loss's stability margin)."""

    def loop_rates(self, gains, d_true) -> Array:
        """The loop rates [1/s] for the true mass matrix ``d_true``, (k,)."""


def check_choice(field: str, value: str, choices) -> None:
    """Refuse an unknown discrete option at construction, naming the field."""
    if value not in choices:
        raise ValueError(f"{field}: unknown {value!r}; use one of {sorted(choices)}")


class Stateless:
    """Mixin for laws without a state of their own."""

    def init(self, gains, nominal, t0, q0, dq0):
        return ()
