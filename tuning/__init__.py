"""Gradient-based gain tuning through the jitted rollout (``jgsmc tune``).

Rooms: ``params`` (gains <-> unconstrained vector), ``loss`` (the objective and
risk measures), ``optimize`` (the guarded, checkpointed optax loop),
``baselines`` (CMA-ES and random search at an equal budget), ``pareto``
(sweeps over the effort weight), ``problem`` (the ``[tuning]`` config section),
``report`` and ``cli`` (the run folder). Importing it flips no JAX flag.
"""

from tuning.loss import LossSpec, SimSpec, make_loss
from tuning.optimize import OptimSpec, make_gradient, tune
from tuning.params import GainMap, constrain, gain_map, unconstrain

__all__ = [
    "GainMap",
    "LossSpec",
    "OptimSpec",
    "SimSpec",
    "constrain",
    "gain_map",
    "make_gradient",
    "make_loss",
    "tune",
    "unconstrain",
]
