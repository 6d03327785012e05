"""The config's field tables: every section's keys, per joint or scalar, default
(None: required) and allowed range, and the check that fills a table in from them.

Pure Python: ``jgsmc.config.load`` reads a TOML document against these tables;
``jgsmc.config.distributions`` checks a distribution's support against the
uncertainty fields' ranges. The format is described in docs/config.md and shown,
commented, in configs/paper.toml.
"""

from __future__ import annotations

import dataclasses
import math

from jgsmc.config import usercode
from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import Field, check_keys, join, number, vector
from jgsmc.controllers import LAWS
from jgsmc.controllers.smc import FORMS
from jgsmc.controllers.smoothing import SMOOTHING
from jgsmc.plants import PLANTS

PRECISIONS = ("float64", "float32")
SECTIONS = ("precision", "simulation", "plant", "scenario", "controller")
PASS_THROUGH = ("montecarlo", "tuning", "worst")  # owned by their commands, not validated here


PLANT_FIELDS = {
    "mass": Field(True, None, "> 0"),
    "length": Field(True, None, "> 0"),
    "com": Field(True, None, ">= 0"),  # default: half the length (filled in by _plant)
    "inertia": Field(True, None, "> 0"),
    "gravity": Field(False, 9.81, ">= 0"),
}

# 3-D serial chains (jgsmc.plants.chain): shipped models, a URDF, or a DH table.
LIBRARY_MODELS = ("puma560", "panda", "ur5")
CHAIN_MODELS = LIBRARY_MODELS + ("urdf", "dh")
MODELS = tuple(PLANTS) + CHAIN_MODELS
# Actuators and gravity of every chain model (per joint unless noted).
CHAIN_PLANT_FIELDS = {
    "gravity": Field(False, None, size=3),  # default: the model's, (0, 0, -9.81)
    "armature": Field(True, None, ">= 0"),  # default: the model's (Puma 560: G^2 J_m)
    "gear": Field(True, 1.0),
    "rotor_inertia": Field(True, 0.0, ">= 0"),
    "motor_torque_max": Field(True, math.inf, "> 0", finite=False),
}
URDF_KEYS = ("path", "tip", "root", "lock")
DH_KEYS = ("convention", "links")
# One [[plant.links]] row of a DH table: the DH parameters and the link's inertia, in
# its DH frame (as Corke's tables list them).
DH_LINK_FIELDS = {
    "a": Field(False, 0.0),
    "alpha": Field(False, 0.0),
    "d": Field(False, 0.0),
    "theta": Field(False, 0.0),
    "mass": Field(False, None, "> 0"),
    "com": Field(False, (0.0, 0.0, 0.0), size=3),
    "inertia": Field(False, None, size=6),
}
PLANT_KEYS = (
    ("model",)
    + tuple(PLANT_FIELDS)
    + URDF_KEYS
    + DH_KEYS
    + tuple(k for k in CHAIN_PLANT_FIELDS if k not in PLANT_FIELDS)
)

REFERENCES = {
    # Theta_d = offset + amplitude sin(frequency t + phase) (jgsmc.reference.Sinusoid)
    "sinusoid": {
        "amplitude": Field(True),
        "frequency": Field(True, 1.0),
        "phase": Field(True, 0.0),
        "offset": Field(True, 0.0),
    },
    # rest-to-rest minimum-jerk move (jgsmc.reference.Quintic)
    "quintic": {
        "start": Field(True),
        "goal": Field(True),
        "t_start": Field(False, 0.0, ">= 0"),
        "duration": Field(False, None, "> 0"),
    },
}

# What both kinds of arm share: the paper's time-varying masses and disturbance
# (Section 4.1), and measurement noise.
MODULATION = {
    "mod_amp": Field(True, 0.0, "in (-1, 1)"),
    "mod_freq": Field(True, 0.0),
    "mod_phase": Field(True, 0.0),
    "dist_amp": Field(True, 0.0),
    "dist_freq": Field(True, 0.0),
    "dist_phase": Field(True, 0.0),
}
NOISE = {"noise_q": Field(True, 0.0, ">= 0"), "noise_dq": Field(True, 0.0, ">= 0")}

# Every field of jgsmc.scenario.Uncertainty; the defaults are no_uncertainty(n).
UNCERTAINTY_FIELDS = {
    "mass_offset": Field(True, 0.0, "> -1"),
    "length_offset": Field(True, 0.0, "> -1"),
    "com_offset": Field(True, 0.0, "> -1"),
    "inertia_offset": Field(True, 0.0, "> -1"),
    "payload": Field(False, 0.0, ">= 0"),
    **MODULATION,
    "viscous": Field(True, 0.0, ">= 0"),
    "coulomb": Field(True, 0.0, ">= 0"),
    "coulomb_vel": Field(False, 0.01, "> 0"),
    **NOISE,
}

# Every field of jgsmc.scenario.ChainUncertainty a config sets (the payload's mount is
# the model's flange); the defaults are no_chain_uncertainty(model).
CHAIN_UNCERTAINTY_FIELDS = {
    "mass_offset": Field(True, 0.0, "> -1"),
    "com_offset": Field(True, 0.0),
    "inertia_offset": Field(True, 0.0, "> -1"),
    "armature_offset": Field(True, 0.0, "> -1"),
    "payload_mass": Field(False, 0.0, ">= 0"),
    "payload_com": Field(False, (0.0, 0.0, 0.0), size=3),
    "payload_inertia": Field(False, (0.0,) * 6, size=6),
    **MODULATION,
    "viscous": Field(True, 0.0, ">= 0"),
    "coulomb": Field(True, 0.0, ">= 0"),
    "coulomb_asym": Field(True, 0.0, "in (-1, 1)"),
    "coulomb_vel": Field(False, 0.01, "> 0"),
    "stribeck": Field(True, 0.0, ">= 0"),
    "stribeck_vel": Field(True, 0.1, "> 0"),
    **NOISE,
}

SCENARIO_FIELDS = {
    "q0": Field(True),
    "dq0": Field(True, 0.0),
    "tau_max": Field(True, math.inf, "> 0", finite=False),
    # First-order actuator lag T [s] per joint (Scenario.torque_lag); 0: none.
    "torque_lag": Field(True, 0.0, ">= 0"),
}

_VEC = Field(True, None, "> 0")
_SCALAR = Field(False, None, "> 0")
# Shapes of each law's gains (the NamedTuples in jgsmc.controllers). All > 0,
# except kappa: 0 is the paper's Eq. 7 exactly (reading note 6).
GAIN_FIELDS = {
    "gsmc": {
        "gamma": _VEC,
        "kappa": Field(True, None, ">= 0"),
        "l": _VEC,
        "rho": _VEC,
        "zeta": _SCALAR,
    },
    "ideal": {"gamma": _VEC, "kappa": Field(True, None, ">= 0")},
    "smc": {"C": _VEC, "K": _VEC, "eta": _SCALAR, "phi": _SCALAR},
    "robust": {"Gamma": _VEC, "Kp": _VEC, "Kd": _VEC, "sigma": _SCALAR, "v": _SCALAR},
    "ctc_pd": {"kp": _VEC, "kd": _VEC},
}
# Discrete choices a controller class may take (its dataclass fields of these names).
OPTIONS = {"smoothing": (tuple(SMOOTHING), "sat"), "form": (FORMS, "textbook")}


def law_options(law: str) -> list[str]:
    """The discrete options (``OPTIONS``) a shipped law's class takes; none for user code."""
    if usercode.is_spec(law):
        return []
    cls = LAWS[law][0]
    return [f.name for f in dataclasses.fields(cls) if f.name in OPTIONS]


def gain_fields(law: str, n: int) -> dict[str, Field]:
    """The gains a law takes. A law added to LAWS without an entry in GAIN_FIELDS
    takes positive per-joint gains (tests/test_app_config.py flags the missing entry)."""
    if law in GAIN_FIELDS:
        return GAIN_FIELDS[law]
    return {name: _VEC for name in LAWS[law][1]._fields}


def resolve_fields(t: dict, fields: dict[str, Field], where: str, n: int, what: str = "") -> dict:
    """Check a table against its schema; returns every field, defaults filled in."""
    check_keys(t, tuple(fields), where)
    out = {}
    for key, f in fields.items():
        path = join(where, key)
        if key not in t and f.default is None:
            example = f"[{', '.join(['...'] * n)}]" if f.per_joint else "..."
            raise ConfigError(
                path, f"required {what or 'value'} is missing", f"add {key} = {example}"
            )
        value = t.get(key, f.default)
        if f.size:
            out[key] = vector(list(value) if isinstance(value, tuple) else value, path, n, f)
        else:
            out[key] = vector(value, path, n, f) if f.per_joint else number(value, path, f)
    return out
