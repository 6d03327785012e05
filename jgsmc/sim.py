"""How to simulate: the rollout's options in groups, in the style of diffrax's
``SaveAt`` and ``adjoint`` objects.

``Sim`` is the one simulation spec that the command line, Monte-Carlo studies
and tuning hand to ``jgsmc.rollout``: the step and the step count, the
post-transient window, and four groups (what to save, how reverse mode
checkpoints, which solver, how the control is applied). Every field is a plain
Python value, so a ``Sim`` is hashable; ``rollout`` traces ``dt``,
``t_window`` and ``blowup`` (a change of them does not recompile) and treats
the rest as static structure.
"""

from __future__ import annotations

from typing import NamedTuple

METHODS = ("rk4", "rk4-loop", "euler")
CONTROL_MODES = ("continuous", "held")


class SaveAt(NamedTuple):
    """What the rollout keeps besides the metrics and the final state.

    Attributes:
        every: keep the step-start values of every k-th step in ``Result.traj``
            (k must divide the steps); None keeps no trajectory, for long
            horizons and large batches.
    """

    every: int | None = 1


class Checkpoint(NamedTuple):
    """Reverse mode's memory plan (``jax.checkpoint`` over the step loop): the one
    object a tuning spec hands down to the rollout (``tuning.loss.make_loss``).

    Attributes:
        segment: steps per checkpointed segment. 0: none, every stage's
            intermediates are kept; 1: each step is recomputed once; K > 1 (a
            divisor of the steps, and a multiple of ``SaveAt.every``): an outer
            scan over segments of K steps stores one carry per segment and
            recomputes one segment at a time.
        stages: with ``Solver(method='rk4-loop')``, each RK4 stage under
            ``jax.checkpoint`` as well: reverse mode keeps a stage's inputs
            instead of its intermediates and recomputes the stage when it
            transposes it (``jgsmc.integrators.rk4_loop_step``). Faster where
            the field is large, whose stage-stacked intermediates cost more to
            store and copy than a stage costs to recompute
            (docs/performance.md#checkpointed-stages-the-4-link-gradient).
    """

    segment: int = 0
    stages: bool = False


class Solver(NamedTuple):
    """The fixed-step integrator.

    Attributes:
        method: 'rk4' (classical 4th order), 'rk4-loop' (the same method with
            its four stages as a loop over one copy of the vector field: about
            a quarter of the compile time, for arms of many links) or 'euler'
            (1st order, for the convergence-order contrast).
        unroll: steps per loop iteration given to ``lax.scan`` (compile time
            for run time).
    """

    method: str = "rk4"
    unroll: int = 1


class Control(NamedTuple):
    """How the controller acts on the arm.

    Attributes:
        mode: 'continuous' evaluates the law at every RK4 stage; 'held'
            evaluates it once per step and holds it (a digital controller
            sampled at dt).
        measurement_noise: add the scenario's ``noise_q``/``noise_dq`` to what
            the controller measures.
        period: with 'held', steps per control sample: the law is evaluated at
            t = j period dt and held in between (a control period T_c that is
            a multiple of dt).
        delay: with 'held', samples between computing a torque and applying
            it (the torque of sample j reaches the arm at sample j + delay;
            the first ``delay`` samples apply the torque computed at t = 0).
    """

    mode: str = "continuous"
    measurement_noise: bool = False
    period: int = 1
    delay: int = 0

    @property
    def held(self) -> bool:
        return self.mode == "held"


class Sim(NamedTuple):
    """One simulation: ``steps`` fixed steps of ``dt`` seconds.

    Attributes:
        dt: step [s] (traced by ``rollout``).
        steps: number of steps (static).
        t_window: start [s] of the post-transient window of the ``*_window``
            metrics (traced).
        save: ``SaveAt``.
        checkpoint: ``Checkpoint`` (reverse mode only).
        solver: ``Solver``.
        control: ``Control``.
        blowup: a state with |q| or |dq| past this bound counts as diverged
            (traced).
    """

    dt: float
    steps: int
    t_window: float = 0.0
    save: SaveAt = SaveAt()
    checkpoint: Checkpoint = Checkpoint()
    solver: Solver = Solver()
    control: Control = Control()
    blowup: float = 1e6

    @property
    def horizon(self) -> float:
        return self.dt * self.steps


def check_sim(sim: Sim) -> None:
    """Raise ``ValueError`` naming the field if ``sim``'s structure is inconsistent."""
    steps, every = sim.steps, sim.save.every
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"Sim.steps: {steps!r} must be an integer >= 1")
    if every is not None and (every < 1 or steps % every):
        raise ValueError(f"SaveAt.every: {every} must be >= 1 and divide steps={steps}")
    if sim.solver.method not in METHODS:
        raise ValueError(f"Solver.method: unknown {sim.solver.method!r}; use one of {METHODS}")
    if sim.control.mode not in CONTROL_MODES:
        raise ValueError(f"Control.mode: unknown {sim.control.mode!r}; use one of {CONTROL_MODES}")
    _check_control(sim.control)
    _check_checkpoint(sim.checkpoint, steps, every)
    if sim.checkpoint.stages and sim.solver.method != "rk4-loop":
        raise ValueError(
            "Checkpoint.stages: the stages are a loop only with Solver.method='rk4-loop', "
            f"not {sim.solver.method!r}; set stages=False or use 'rk4-loop'"
        )


def _check_control(c: Control) -> None:
    if not isinstance(c.period, int) or c.period < 1:
        raise ValueError(f"Control.period: {c.period!r} must be an integer >= 1 (steps)")
    if not isinstance(c.delay, int) or c.delay < 0:
        raise ValueError(f"Control.delay: {c.delay!r} must be an integer >= 0 (samples)")
    if (c.period > 1 or c.delay) and not c.held:
        raise ValueError(f"Control.mode: a period or delay needs mode='held', not {c.mode!r}")


def _check_checkpoint(c: Checkpoint, steps: int, every: int | None) -> None:
    segment = int(c.segment)
    if segment < 0 or (segment > 1 and steps % segment):
        raise ValueError(f"Checkpoint.segment: {segment} must be 0, 1 or a divisor of {steps}")
    if segment > 1 and every is not None and segment % every:
        raise ValueError(
            f"Checkpoint.segment: {segment} must be a multiple of SaveAt.every={every}"
        )


__all__ = [
    "CONTROL_MODES",
    "METHODS",
    "Checkpoint",
    "Control",
    "SaveAt",
    "Sim",
    "Solver",
    "check_sim",
]
