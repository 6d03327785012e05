"""jgsmc: a JAX-differentiable simulator for tuning manipulator controllers.

The kernels are pure functions of pytrees: import them and ``jit``, ``vmap``
and ``grad`` them in your own code. Importing jgsmc flips no global JAX flag;
enable float64 yourself (``jax.config.update("jax_enable_x64", True)``).
"""

from jgsmc import controllers, dynamics, plants, reference, scenario
from jgsmc.controllers import (
    GSMC,
    SMC,
    ComputedTorquePD,
    GSMCGains,
    Ideal,
    IdealGains,
    PDGains,
    Robust,
    RobustGains,
    SMCGains,
    default_pd_gains,
    paper_gsmc_gains,
    paper_ideal_gains,
    paper_robust_gains,
    paper_smc_gains,
)
from jgsmc.metrics import Metrics
from jgsmc.plants import PLANAR, TWO_LINK, ArmParams, Plant, add_payload, paper_arm
from jgsmc.reference import Quintic, RefPoint, Sinusoid, paper_reference
from jgsmc.rollout import Result, SimState, Trajectory, rollout
from jgsmc.scenario import Scenario, Uncertainty, no_uncertainty, paper_scenario, paper_uncertainty
from jgsmc.sim import Checkpoint, Control, SaveAt, Sim, Solver

__version__ = "0.1.0"

__all__ = [
    "GSMC",
    "PLANAR",
    "SMC",
    "TWO_LINK",
    "ArmParams",
    "Checkpoint",
    "ComputedTorquePD",
    "Control",
    "GSMCGains",
    "Ideal",
    "IdealGains",
    "Metrics",
    "PDGains",
    "Plant",
    "Quintic",
    "RefPoint",
    "Result",
    "Robust",
    "RobustGains",
    "SMCGains",
    "SaveAt",
    "Scenario",
    "Sim",
    "SimState",
    "Sinusoid",
    "Solver",
    "Trajectory",
    "Uncertainty",
    "add_payload",
    "controllers",
    "default_pd_gains",
    "dynamics",
    "no_uncertainty",
    "paper_arm",
    "paper_gsmc_gains",
    "paper_ideal_gains",
    "paper_reference",
    "paper_robust_gains",
    "paper_scenario",
    "paper_smc_gains",
    "paper_uncertainty",
    "plants",
    "reference",
    "rollout",
    "scenario",
]
