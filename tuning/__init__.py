"""Gradient-based gain tuning through the jitted rollout (``jgsmc tune``).

The tuning maths, pure JAX like the simulator kernel: ``params`` (gains <->
unconstrained vector), ``loss`` (the objective and risk measures),
``guard`` (the step guard and the step limit, optax wrappers), ``optimize``
(the optimiser and the resumable loop), ``baselines`` (CMA-ES and
random search at an equal budget), ``pareto`` (sweeps over the effort
weight), ``problem`` (the tuning problem: its assembly, data, objective and
``solve``), ``compare`` (the gradient against CMA-ES and random search) and
``budgets`` (a comparison read at a budget).
Reading the ``[tuning]`` config section, run folders, reports and the
``jgsmc tune | compare | pareto`` commands are the application's
(``jgsmc.app``). Importing it flips no JAX flag.
"""

from tuning.loss import LossSpec, Task, make_loss
from tuning.optimize import LoopSpec, OptimSpec, make_gradient, make_optimizer, tune
from tuning.params import GainMap, constrain, gain_map, unconstrain

__all__ = [
    "GainMap",
    "LoopSpec",
    "LossSpec",
    "OptimSpec",
    "Task",
    "constrain",
    "gain_map",
    "make_gradient",
    "make_loss",
    "make_optimizer",
    "tune",
    "unconstrain",
]
