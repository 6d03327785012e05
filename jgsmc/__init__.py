"""jgsmc: a JAX-differentiable simulator for tuning manipulator controllers.

The kernels are pure functions of pytrees: import them and ``jit``, ``vmap``
and ``grad`` them in your own code. Importing jgsmc flips no global JAX flag;
enable float64 yourself (``jax.config.update("jax_enable_x64", True)``).

The names below load on first use (PEP 562), so ``import jgsmc`` and the
command line's ``--help`` and bad-input answers do not wait for JAX to load.
"""

import importlib

__version__ = "0.1.0"
_MODULES = ("controllers", "dynamics", "plants", "reference", "scenario")

# public name -> the module that defines it
_HOMES = {
    "controllers": "jgsmc.controllers",
    "dynamics": "jgsmc.dynamics",
    "plants": "jgsmc.plants",
    "reference": "jgsmc.reference",
    "scenario": "jgsmc.scenario",
    **dict.fromkeys(
        ("GSMC", "SMC", "ComputedTorquePD", "GSMCGains", "Ideal", "IdealGains", "PDGains",
         "Robust", "RobustGains", "SMCGains", "default_pd_gains", "paper_gsmc_gains",
         "paper_ideal_gains", "paper_robust_gains", "paper_smc_gains"),
        "jgsmc.controllers",
    ),
    "Metrics": "jgsmc.metrics",
    **dict.fromkeys(
        ("PLANAR", "TWO_LINK", "ArmParams", "ChainModel", "ChainParams", "ChainPlant", "Plant",
         "add_payload", "paper_arm"),
        "jgsmc.plants",
    ),
    **dict.fromkeys(("Quintic", "RefPoint", "Sinusoid", "paper_reference"), "jgsmc.reference"),
    **dict.fromkeys(("Result", "SimState", "Trajectory", "rollout"), "jgsmc.scan"),
    **dict.fromkeys(("RolloutState", "Segments", "segments"), "jgsmc.segmented"),
    **dict.fromkeys(
        ("Scenario", "chain_scenario", "paper_scenario", "paper_uncertainty"), "jgsmc.scenario"
    ),
    **dict.fromkeys(
        ("ChainUncertainty", "Uncertainty", "no_chain_uncertainty", "no_uncertainty"),
        "jgsmc.uncertainty",
    ),
    **dict.fromkeys(("Checkpoint", "Control", "SaveAt", "Sim", "Solver"), "jgsmc.sim"),
    **dict.fromkeys(("LoopState", "closed_loop", "initial_loop_state"), "jgsmc.vector_field"),
}  # fmt: skip

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'jgsmc' has no attribute {name!r}")
    module = importlib.import_module(home)
    value = module if name in _MODULES else getattr(module, name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOMES))
