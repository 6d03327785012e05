"""Control laws sharing one interface (see ``base``), and the paper's gains."""

import jax.numpy as jnp

from jgsmc.controllers.base import Controller, ControlOutput, HasDiagnostics, HasLoopRates
from jgsmc.controllers.ctc import ComputedTorquePD, PDGains
from jgsmc.controllers.gsmc import GSMC, GSMCGains, GSMCState
from jgsmc.controllers.ideal import Ideal, IdealGains, udwadia_kalaba_force
from jgsmc.controllers.passive import NoGains, Passive
from jgsmc.controllers.robust import Robust, RobustGains
from jgsmc.controllers.smc import SMC, SMCGains

# gamma and kappa are not given in Section 4.1 (reading notes 6-7); 5 each is
# our choice (docs/paper-notes.md): gamma = 5 matches the scale of l, and
# kappa = 5 makes the constraint violation decay as e^{-5t}.
PAPER_GAMMA = 5.0
DEFAULT_KAPPA = 5.0


def paper_gsmc_gains(kappa: float = DEFAULT_KAPPA, gamma: float = PAPER_GAMMA) -> GSMCGains:
    """l = diag{5, 10}, rho = diag{100, 10}, zeta = 0.5 (Section 4.1)."""
    return GSMCGains(
        gamma=jnp.full(2, gamma, dtype=float),
        kappa=jnp.full(2, kappa, dtype=float),
        l=jnp.array([5.0, 10.0]),
        rho=jnp.array([100.0, 10.0]),
        zeta=jnp.array(0.5, dtype=float),
    )


def paper_ideal_gains(kappa: float = DEFAULT_KAPPA, gamma: float = PAPER_GAMMA) -> IdealGains:
    return IdealGains(gamma=jnp.full(2, gamma, dtype=float), kappa=jnp.full(2, kappa, dtype=float))


def paper_smc_gains() -> SMCGains:
    """C = diag{10, 10}, K = diag{15, 5}, eta = 50 (Eq. 33), unit sat width (note 16)."""
    return SMCGains(
        C=jnp.array([10.0, 10.0]),
        K=jnp.array([15.0, 5.0]),
        eta=jnp.array(50.0, dtype=float),
        phi=jnp.array(1.0, dtype=float),
    )


def paper_robust_gains() -> RobustGains:
    """Gamma = I, Kp = diag{50, 20}, Kd = diag{12, 0.5}, sigma = 0.1, v = 2 (Eq. 34)."""
    return RobustGains(
        Gamma=jnp.ones(2),
        Kp=jnp.array([50.0, 20.0]),
        Kd=jnp.array([12.0, 0.5]),
        sigma=jnp.array(0.1, dtype=float),
        v=jnp.array(2.0, dtype=float),
    )


def default_pd_gains() -> PDGains:
    """Critically damped error dynamics at 10 rad/s. (The ideal law with
    gamma = kappa = 5 is exactly this law with kp = 25, kd = 10.)"""
    return PDGains(kp=jnp.full(2, 100.0, dtype=float), kd=jnp.full(2, 20.0, dtype=float))


# name -> (controller class, gains class): how configs name a law.
LAWS = {
    "gsmc": (GSMC, GSMCGains),
    "ideal": (Ideal, IdealGains),
    "smc": (SMC, SMCGains),
    "robust": (Robust, RobustGains),
    "ctc_pd": (ComputedTorquePD, PDGains),
    "passive": (Passive, NoGains),
}

__all__ = [
    "GSMC",
    "LAWS",
    "SMC",
    "ComputedTorquePD",
    "ControlOutput",
    "Controller",
    "HasDiagnostics",
    "HasLoopRates",
    "GSMCGains",
    "GSMCState",
    "Ideal",
    "IdealGains",
    "NoGains",
    "PDGains",
    "Passive",
    "Robust",
    "RobustGains",
    "SMCGains",
    "default_pd_gains",
    "paper_gsmc_gains",
    "paper_ideal_gains",
    "paper_robust_gains",
    "paper_smc_gains",
    "udwadia_kalaba_force",
]
