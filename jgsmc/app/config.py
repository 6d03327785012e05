# Longer than 500 lines: schemas, loading, building and the TOML writer; its split by job is
# issue 35's item 1, the step after the parallel branches merge (they all edit this file).
"""TOML run configurations: read, validate, fill in defaults, build the kernels' inputs.

``load_config`` is pure Python (no JAX array is built, no JAX flag flipped) and
raises ``ConfigError`` naming the dotted field for every bad input. The
``build_*`` functions turn a validated ``Config`` into the pytrees the rollout
takes. ``Config.raw`` is the resolved document (defaults filled in); written
back with ``to_toml`` it loads to the same ``Config``. The format is described
in README.md (config reference) and shown, commented, in configs/paper.toml.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Iterable
from pathlib import Path
from typing import Any, NamedTuple

from jgsmc.app import usercode
from jgsmc.app.bounds import check_delay, check_joints, check_seed
from jgsmc.app.errors import ConfigError
from jgsmc.app.fields import (
    Field,
    as_list,
    check_keys,
    choice,
    integer,
    join,
    number,
    table,
    type_name,
    vector,
)
from jgsmc.controllers import LAWS
from jgsmc.controllers.smc import FORMS
from jgsmc.controllers.smoothing import SMOOTHING
from jgsmc.plants import PLANTS
from jgsmc.sim import CONTROL_MODES, METHODS, Control, SaveAt, Sim, Solver

PRECISIONS = ("float64", "float32")
SECTIONS = ("precision", "simulation", "plant", "scenario", "controller")
PASS_THROUGH = ("montecarlo", "tuning", "worst")  # owned by their commands, not validated here
_HERE = Path(__file__).resolve().parents[1]  # the jgsmc package folder


# ---------------------------------------------------------------------------
# Result types


@dataclasses.dataclass(frozen=True)
class Config:
    """A validated run configuration. ``raw`` holds every value, defaults filled in."""

    path: Path | None
    raw: dict
    precision: str
    simulation: Sim  # with the scenario's measurement noise switched on if it has any
    sections: dict

    @property
    def n_joints(self) -> int:
        plant = self.raw["plant"]
        return len(plant["mass"]) if "mass" in plant else len(plant["gear"])

    @property
    def is_chain(self) -> bool:
        """A 3-D serial chain (``jgsmc.plants.chain``), not a planar arm."""
        return _is_chain(self.raw["plant"])


class ControllerSpec(NamedTuple):
    """One ``[[controller]]`` built: its label, law key, controller object and gains pytree."""

    label: str
    law: str
    controller: Any
    gains: Any


# ---------------------------------------------------------------------------
# Field schemas: per joint or scalar, default (None: required), allowed range


_PLANT = {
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
_CHAIN_PLANT = {
    "gravity": Field(False, None, size=3),  # default: the model's, (0, 0, -9.81)
    "armature": Field(True, None, ">= 0"),  # default: the model's (Puma 560: G^2 J_m)
    "gear": Field(True, 1.0),
    "rotor_inertia": Field(True, 0.0, ">= 0"),
    "motor_torque_max": Field(True, math.inf, "> 0", finite=False),
}
_URDF_KEYS = ("path", "tip", "root", "lock")
_DH_KEYS = ("convention", "links")
# One [[plant.links]] row of a DH table: the DH parameters and the link's inertia, in
# its DH frame (as Corke's tables list them).
_DH_LINK = {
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
    + tuple(_PLANT)
    + _URDF_KEYS
    + _DH_KEYS
    + tuple(k for k in _CHAIN_PLANT if k not in _PLANT)
)

_REFERENCES = {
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
_MODULATION = {
    "mod_amp": Field(True, 0.0, "in (-1, 1)"),
    "mod_freq": Field(True, 0.0),
    "mod_phase": Field(True, 0.0),
    "dist_amp": Field(True, 0.0),
    "dist_freq": Field(True, 0.0),
    "dist_phase": Field(True, 0.0),
}
_NOISE = {"noise_q": Field(True, 0.0, ">= 0"), "noise_dq": Field(True, 0.0, ">= 0")}

# Every field of jgsmc.scenario.Uncertainty; the defaults are no_uncertainty(n).
UNCERTAINTY_FIELDS = {
    "mass_offset": Field(True, 0.0, "> -1"),
    "length_offset": Field(True, 0.0, "> -1"),
    "com_offset": Field(True, 0.0, "> -1"),
    "inertia_offset": Field(True, 0.0, "> -1"),
    "payload": Field(False, 0.0, ">= 0"),
    **_MODULATION,
    "viscous": Field(True, 0.0, ">= 0"),
    "coulomb": Field(True, 0.0, ">= 0"),
    "coulomb_vel": Field(False, 0.01, "> 0"),
    **_NOISE,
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
    **_MODULATION,
    "viscous": Field(True, 0.0, ">= 0"),
    "coulomb": Field(True, 0.0, ">= 0"),
    "coulomb_asym": Field(True, 0.0, "in (-1, 1)"),
    "coulomb_vel": Field(False, 0.01, "> 0"),
    "stribeck": Field(True, 0.0, ">= 0"),
    "stribeck_vel": Field(True, 0.1, "> 0"),
    **_NOISE,
}

_SCENARIO = {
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
_OPTIONS = {"smoothing": (tuple(SMOOTHING), "sat"), "form": (FORMS, "textbook")}


# ---------------------------------------------------------------------------
# Loading


def builtin_config_path(name: str = "paper.toml") -> Path:
    """A shipped config: inside the installed package (``jgsmc/configs``, mapped
    from the repository's ``configs/`` by pyproject), else the repository's."""
    for folder in (_HERE / "configs", _HERE.parent / "configs"):
        if (folder / name).is_file():
            return folder / name
    return _HERE.parent / "configs" / name


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a TOML config; None reads the built-in paper.toml."""
    path = builtin_config_path() if path is None else Path(path)
    return config_from_dict(read_toml(path), path)


def read_toml(path: Path) -> dict:
    """The parsed TOML of ``path``, within ``jgsmc.app.bounds``' file bounds."""
    from jgsmc.app import bounds

    text = bounds.read_config_text(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), f"is not valid TOML: {_one_line(e)}") from None
    except RecursionError:
        raise bounds.too_deep(str(path)) from None
    bounds.check_depth(doc, str(path))
    return doc


def config_from_dict(doc: dict, path: str | Path | None = None) -> Config:
    """Validate a parsed TOML document (the dict ``tomllib`` returns)."""
    check_keys(doc, SECTIONS + PASS_THROUGH, "", "top-level")
    precision = choice(doc.get("precision", "float64"), "precision", PRECISIONS)
    sim_raw, sim = _simulation(table(doc, "simulation", required=False), "simulation")
    plant = _plant(table(doc, "plant"), "plant", path)
    chain = _is_chain(plant)
    n = len(plant["gear"]) if chain else len(plant["mass"])
    raw = {
        "precision": precision,
        "simulation": sim_raw,
        "plant": plant,
        "scenario": _scenario(table(doc, "scenario"), "scenario", n, chain),
        "controller": _controllers(doc.get("controller"), n, path),
    }
    sections = {k: doc[k] for k in PASS_THROUGH if k in doc}
    raw.update(sections)
    noisy = any(
        x > 0
        for x in raw["scenario"]["uncertainty"]["noise_q"]
        + raw["scenario"]["uncertainty"]["noise_dq"]
    )
    sim = sim._replace(control=sim.control._replace(measurement_noise=noisy))
    check_torque_lag(raw["scenario"]["torque_lag"], sim.dt, "simulation.dt")
    return Config(path and Path(path), raw, precision, sim, sections)


def resolved_toml(cfg: Config) -> str:
    """``cfg.raw`` as TOML, to be saved beside a run (``config.resolved.toml``)."""
    header = f"# Resolved from {cfg.path or 'a dict'} by jgsmc; every default filled in.\n"
    return header + to_toml(cfg.raw)


def _one_line(err: Exception) -> str:
    return " ".join(str(err).split())


# ---------------------------------------------------------------------------
# Sections


def _simulation(t: dict, where: str) -> tuple[dict, Sim]:
    check_keys(
        t,
        (
            "dt",
            "horizon",
            "save_every",
            "solver",
            "control",
            "control_period",
            "control_delay",
            "t_window",
            "xla_loops",
        ),
        where,
    )
    # How XLA:CPU runs the step loops (jgsmc.app.xla_loops reads it before JAX
    # starts); results do not depend on it, so it is checked here and kept out of raw.
    choice(t.get("xla_loops", "auto"), f"{where}.xla_loops", ("auto", "fused", "thunks"))
    dt = number(t.get("dt", 0.001), f"{where}.dt", Field(False, bound="> 0"))
    horizon = number(t.get("horizon", 10.0), f"{where}.horizon", Field(False, bound="> 0"))
    ratio = horizon / dt
    from jgsmc.app.guards import EXACT_MAX, check_steps

    # Before any loop over the steps; each command checks its own index limit.
    check_steps(ratio, dt, horizon, f"{where}.horizon", EXACT_MAX)
    steps = round(ratio)
    if steps < 1 or abs(ratio - steps) > 1e-9 * steps:
        raise ConfigError(
            f"{where}.horizon",
            f"{horizon} s is not a whole number of dt = {dt} s steps ({ratio:.6g})",
            "make horizon a multiple of dt",
        )
    save_every = integer(t.get("save_every", 10), f"{where}.save_every", minimum=1)
    if steps % save_every:
        raise ConfigError(
            f"{where}.save_every",
            f"{save_every} does not divide the {steps} steps",
            f"use a divisor of {steps}, e.g. {_divisor_near(steps, 10)}",
        )
    solver = choice(t.get("solver", "rk4"), f"{where}.solver", METHODS)
    control = choice(t.get("control", "continuous"), f"{where}.control", CONTROL_MODES)
    period, delay = _control_timing(t, where, dt, horizon, control)
    t_window = number(
        t.get("t_window", horizon / 2), f"{where}.t_window", Field(False, bound=">= 0")
    )
    if t_window >= horizon:
        raise ConfigError(
            f"{where}.t_window",
            f"{t_window} s is not before the horizon {horizon} s",
            "choose 0 <= t_window < horizon",
        )
    raw = {
        "dt": dt,
        "horizon": horizon,
        "save_every": save_every,
        "solver": solver,
        "control": control,
        "control_period": period * dt,
        "control_delay": delay,
        "t_window": t_window,
    }
    timing = Control(control, period=period, delay=delay)
    every = SaveAt(save_every)
    return raw, Sim(dt, steps, t_window, save=every, solver=Solver(solver), control=timing)


def _control_timing(
    t: dict, where: str, dt: float, horizon: float, control: str
) -> tuple[int, int]:
    """(steps per control sample, samples of delay) of a sampled-and-held law."""
    given = number(
        t.get("control_period", dt), f"{where}.control_period", Field(False, bound="> 0")
    )
    period = round(given / dt)
    if period < 1 or abs(given / dt - period) > 1e-9 * period:
        raise ConfigError(
            f"{where}.control_period",
            f"{given} s is not a whole number of dt = {dt} s steps",
            "make control_period a multiple of dt",
        )
    delay = integer(t.get("control_delay", 0), f"{where}.control_delay", minimum=0)
    check_delay(delay, period, dt, horizon, f"{where}.control_delay")
    if (period > 1 or delay) and control != "held":
        raise ConfigError(
            f"{where}.control",
            "a control_period or control_delay needs a sampled law",
            'set control = "held"',
        )
    return period, delay


def _divisor_near(steps: int, target: int) -> int:
    """The divisor of ``steps`` nearest ``target`` (the smaller on a tie); at most
    2 target tries, since 1 divides everything."""
    return divisor_near(steps, target)


def divisor_near(steps: int, target: int) -> int:
    target = max(1, min(target, steps))
    for dist in range(target):
        for d in (target - dist, target + dist):
            if 1 <= d <= steps and steps % d == 0:
                return d
    return 1


def _plant(t: dict, where: str, path=None) -> dict:
    check_keys(t, PLANT_KEYS, where)
    if usercode.is_spec(t.get("model")):
        return _user_plant(t, where, path)
    model = choice(t.get("model", "two_link"), f"{where}.model", MODELS)
    if model in CHAIN_MODELS:
        return _chain_plant(t, where, model, path)
    for key in t:
        if key not in ("model",) + tuple(_PLANT):
            raise ConfigError(
                f"{where}.{key}",
                f"is not a key of the planar model {model!r}",
                f"remove it, or use a 3-D model ({', '.join(CHAIN_MODELS)})",
            )
    if "mass" not in t:
        raise ConfigError(f"{where}.mass", "is required", "add mass = [m1, m2, ...] (kg)")
    n = len(as_list(t["mass"], f"{where}.mass"))
    check_joints(n, f"{where}.mass")
    if model == "two_link" and n != 2:
        raise ConfigError(
            f"{where}.mass",
            f"has {n} entries but model 'two_link' has 2 links",
            "give 2 masses or use model = 'planar'",
        )
    if n < 1:
        raise ConfigError(f"{where}.mass", "is empty", "give one mass per link")
    t = {k: v for k, v in t.items() if k != "model"}
    if "com" not in t and "length" in t:
        # Centres of mass at mid-link, the paper's convention (Eq. 30's 1/4 m l^2 terms).
        t["com"] = [0.5 * x for x in vector(t["length"], f"{where}.length", n, _PLANT["length"])]
    return {"model": model, **_fields(t, _PLANT, where, n)}


def _is_chain(plant: dict) -> bool:
    """A resolved [plant] of a 3-D chain: a chain model's, or a user chain's (gears)."""
    return plant["model"] in CHAIN_MODELS or (usercode.is_spec(plant["model"]) and "gear" in plant)


def _user_plant(t: dict, where: str, path) -> dict:
    """[plant] model = "package.module:factory" (jgsmc.app.usercode): a chain's
    actuators as for the shipped chains; a planar arm's keys default to the
    factory's ArmParams."""
    from jgsmc.plants import ChainModel

    folder = usercode.folder_of(t, where, path)
    model, params = usercode.factory_result(t["model"], f"{where}.model", folder)
    if isinstance(model, ChainModel):
        return _chain_plant({**t, "path": folder}, where, t["model"], path)
    schema = {k: f._replace(default=usercode._plain(getattr(params, k))) for k, f in _PLANT.items()}
    check_keys(t, ("model", "path") + tuple(_PLANT), where, "a user model")
    n = len(as_list(t.get("mass", schema["mass"].default), f"{where}.mass"))
    values = _fields({k: v for k, v in t.items() if k in _PLANT}, schema, where, n)
    usercode.check_plant_shapes(model, _arm_params(values), n, t["model"], f"{where}.model")
    return {"model": t["model"], "path": folder, **values}


def _arm_params(values: dict):
    import numpy as np

    from jgsmc.plants import ArmParams

    return ArmParams(**{k: np.asarray(values[k], dtype=float) for k in ArmParams._fields})


def _chain_plant(t: dict, where: str, model: str, path) -> dict:
    """A 3-D chain's [plant]: the model's source, checked by loading it, and its actuators."""
    allowed = {"urdf": _URDF_KEYS, "dh": _DH_KEYS}.get(model, ())
    allowed = ("path",) if usercode.is_spec(model) else allowed
    allowed = ("model",) + allowed + tuple(_CHAIN_PLANT)
    for key in t:
        if key not in allowed:
            raise ConfigError(
                f"{where}.{key}",
                f"is not a key of model {model!r}",
                f"allowed keys: {', '.join(allowed)}",
            )
    out: dict = {"model": model}
    if usercode.is_spec(model):
        out["path"] = t["path"]
    elif model == "urdf":
        for key in ("path", "tip"):
            if key not in t:
                raise ConfigError(
                    f"{where}.{key}", "is required for model 'urdf'", f'add {key} = "..."'
                )
        out["path"] = _string(t["path"], f"{where}.path")
        resolved = Path(out["path"]).expanduser()
        if not resolved.is_absolute() and path is not None:
            resolved = Path(path).resolve().parent / resolved
        out["path"] = str(resolved)
        out["tip"] = _string(t["tip"], f"{where}.tip")
        if "root" in t:
            out["root"] = _string(t["root"], f"{where}.root")
        lock = as_list(t.get("lock", []), f"{where}.lock")
        out["lock"] = [_string(x, f"{where}.lock") for x in lock]
    elif model == "dh":
        out["convention"] = choice(
            t.get("convention", "standard"), f"{where}.convention", ("standard", "modified")
        )
        links = t.get("links")
        check_joints(len(links) if isinstance(links, list) else 0, f"{where}.links")
        out["links"] = _dh_links(t.get("links"), f"{where}.links")
    chain_model, params = _load_chain(out, where)
    n = chain_model.n
    check_joints(n, f"{where}.model")
    for key, f in _CHAIN_PLANT.items():
        if key in t:
            out[key] = vector(t[key], f"{where}.{key}", n, f)
        elif key == "gravity":
            out[key] = [float(x) for x in chain_model.gravity]
        elif key == "armature":
            out[key] = [float(x) for x in params[3]]
        else:
            out[key] = [f.default] * n
    return out


def _string(v, where: str) -> str:
    if not isinstance(v, str) or not v:
        raise ConfigError(where, f"is {type_name(v)}, expected a non-empty string", 'write "..."')
    return v


def _dh_links(items, where: str) -> list[dict]:
    if not isinstance(items, list) or not items or not all(isinstance(x, dict) for x in items):
        raise ConfigError(
            where,
            "expected a non-empty array of tables",
            "add one [[plant.links]] table per joint (a, alpha, d, theta, mass, com, inertia)",
        )
    out = []
    for i, row in enumerate(items):
        w = f"{where}[{i}]"
        check_keys(row, ("kind",) + tuple(_DH_LINK), w)
        kind = choice(row.get("kind", "revolute"), f"{w}.kind", ("revolute", "prismatic"))
        rest = {k: v for k, v in row.items() if k != "kind"}
        out.append({"kind": kind, **_fields(rest, _DH_LINK, w, 1)})
    return out


_CHAIN_CACHE: dict = {}


def _load_chain(plant: dict, where: str = "plant"):
    """(ChainModel, (mass, com, inertia, armature) as NumPy) of a resolved chain [plant]:
    loaded once per source; a bad file, link or joint is a ``ConfigError``."""
    model = plant["model"]
    key = (model, plant.get("path"), plant.get("tip"), plant.get("root"))
    key += (tuple(plant.get("lock", ())), repr(plant.get("links")), plant.get("convention"))
    if key not in _CHAIN_CACHE:
        _CHAIN_CACHE[key] = _load_chain_uncached(plant, where)
    return _CHAIN_CACHE[key]


def _load_chain_uncached(plant: dict, where: str):
    import jax

    if usercode.is_spec(plant["model"]):
        return _user_chain(plant, where)
    with jax.enable_x64(True):  # the loaders build float64 arrays whatever the precision
        return _load_chain_x64(plant, where)


def _user_chain(plant: dict, where: str):
    """``_load_chain``'s answer for a user chain's factory, its shapes checked."""
    import numpy as np

    from jgsmc.plants.chain import ChainPlant

    model, p = usercode.factory_result(plant["model"], f"{where}.model", plant["path"])
    usercode.check_plant_shapes(ChainPlant(model), p, model.n, plant["model"], f"{where}.model")
    arrays = tuple(np.asarray(x, dtype=np.float64) for x in (p.mass, p.com, p.inertia, p.armature))
    return model, arrays


def _load_chain_x64(plant: dict, where: str):
    import numpy as np

    from jgsmc.plants import library

    model = plant["model"]
    try:
        if model in LIBRARY_MODELS:
            chain_model, p = getattr(library, model)()
        elif model == "urdf":
            from jgsmc.plants.urdf import load_urdf

            chain_model, p = load_urdf(
                plant["path"], plant["tip"], root=plant.get("root"), lock=plant.get("lock", ())
            )
        else:
            from jgsmc.plants.dh import DH, chain_from_dh, params_from_dh

            rows = [DH(r["a"], r["alpha"], r["d"], r["theta"], r["kind"]) for r in plant["links"]]
            conv = plant["convention"]
            chain_model = chain_from_dh(rows, conv)
            p = params_from_dh(
                rows,
                [r["mass"] for r in plant["links"]],
                [r["com"] for r in plant["links"]],
                [r["inertia"] for r in plant["links"]],
                convention=conv,
            )
    except FileNotFoundError as e:  # example-robot-data's URDFs not installed
        raise ConfigError(f"{where}.model", _one_line(e)) from None
    except ImportError as e:  # yourdfpy missing
        raise ConfigError(f"{where}.model", _one_line(e)) from None
    except ValueError as e:  # a bad path, an unknown link, an unsupported joint, a bad row
        field = {"urdf": "path" if "does not exist" in str(e) else "tip", "dh": "links"}
        raise ConfigError(f"{where}.{field.get(model, 'model')}", _one_line(e)) from None
    arrays = tuple(np.asarray(x, dtype=np.float64) for x in (p.mass, p.com, p.inertia, p.armature))
    return chain_model, arrays


def _scenario(t: dict, where: str, n: int, chain: bool = False) -> dict:
    check_keys(t, tuple(_SCENARIO) + ("seed", "reference", "uncertainty"), where)
    out = _fields({k: v for k, v in t.items() if k in _SCENARIO}, _SCENARIO, where, n)
    out["seed"] = check_seed(integer(t.get("seed", 0), f"{where}.seed", minimum=0), f"{where}.seed")
    out["reference"] = _reference(table(t, "reference", where), f"{where}.reference", n)
    unc = table(t, "uncertainty", where, required=False)
    schema = CHAIN_UNCERTAINTY_FIELDS if chain else UNCERTAINTY_FIELDS
    out["uncertainty"] = _fields(unc, schema, f"{where}.uncertainty", n)
    return out


def check_torque_lag(lag: list[float], dt: float, dt_field: str) -> None:
    """``scenario.torque_lag`` is 0 on every joint (no lag) or at least one step
    ``dt`` on every joint: the fixed step resolves no faster lag (and RK4 is
    unstable on it below dt / 2.79)."""
    if not any(lag):
        return
    if min(lag) == 0:
        raise ConfigError(
            "scenario.torque_lag",
            f"{lag} lags some joints and not others",
            "give every joint a time constant > 0, or 0 on all for none",
        )
    if min(lag) < dt:
        raise ConfigError(
            "scenario.torque_lag",
            f"{min(lag)} s is shorter than the step {dt_field} = {dt} s",
            f"use a time constant >= {dt} s, or a smaller {dt_field}",
        )


def _reference(t: dict, where: str, n: int) -> dict:
    if "kind" not in t:
        raise ConfigError(f"{where}.kind", "is required", f"add kind = one of {list(_REFERENCES)}")
    kind = choice(t["kind"], f"{where}.kind", tuple(_REFERENCES))
    fields = _REFERENCES[kind]
    check_keys(t, ("kind",) + tuple(fields), where, f"kind '{kind}'")
    return {"kind": kind, **_fields({k: v for k, v in t.items() if k != "kind"}, fields, where, n)}


def _controllers(items, n: int, path=None) -> list[dict]:
    if items is None:
        raise ConfigError(
            "controller", "no [[controller]] table", "add at least one [[controller]]"
        )
    if not isinstance(items, list) or not all(isinstance(c, dict) for c in items):
        raise ConfigError(
            "controller",
            f"is {type_name(items)}, expected an array of tables",
            "write each controller as a [[controller]] table",
        )
    if not items:
        raise ConfigError("controller", "is empty", "add at least one [[controller]]")
    out, seen = [], {}
    for i, item in enumerate(items):
        c = controller_table(item, f"controller[{i}]", n, path)
        if c["name"] in seen:
            raise ConfigError(
                f"controller[{i}].name",
                f"'{c['name']}' is already the name of controller[{seen[c['name']]}]",
                "give each controller its own name",
            )
        seen[c["name"]] = i
        out.append(c)
    return out


def controller_table(t: dict, where: str, n: int, path=None) -> dict:
    """Validate one ``[[controller]]`` table; returns it resolved (defaults filled in).
    ``path``: the config's file, where a user law's module is looked for first."""
    if "law" not in t:
        raise ConfigError(f"{where}.law", "is required", f"add law = one of {sorted(LAWS)}")
    if usercode.is_spec(t["law"]):
        return usercode.law_table(t, where, n, path)
    law = choice(t["law"], f"{where}.law", tuple(LAWS))
    options = _law_options(law)
    check_keys(t, ("name", "law", "gains") + tuple(options), where, f"law '{law}'")
    name = t.get("name", law)
    if not isinstance(name, str) or not name.strip():
        what = "an empty string" if isinstance(name, str) else type_name(name)
        raise ConfigError(
            f"{where}.name",
            f"is {what}, expected a non-empty string",
            'add name = "..." (the label in tables and plots)',
        )
    out = {"name": name, "law": law}
    for key in options:
        choices, default = _OPTIONS[key]
        out[key] = choice(t.get(key, default), f"{where}.{key}", choices)
    fields = gain_fields(law, n)
    gains = table(t, "gains", where, required=bool(fields))
    out["gains"] = _fields(gains, fields, f"{where}.gains", n, what="gain")
    return out


def _law_options(law: str) -> list[str]:
    if usercode.is_spec(law):
        return []
    cls = LAWS[law][0]
    return [f.name for f in dataclasses.fields(cls) if f.name in _OPTIONS]


def gain_fields(law: str, n: int) -> dict[str, Field]:
    """The gains a law takes. A law added to LAWS without an entry in GAIN_FIELDS
    takes positive per-joint gains (tests/test_app_config.py flags the missing entry)."""
    if law in GAIN_FIELDS:
        return GAIN_FIELDS[law]
    return {name: _VEC for name in LAWS[law][1]._fields}


# ---------------------------------------------------------------------------
# Values


def _fields(t: dict, fields: dict[str, Field], where: str, n: int, what: str = "") -> dict:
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


# ---------------------------------------------------------------------------
# Building the kernels' inputs (JAX arrays from here on)


def apply_precision(cfg: Config) -> None:
    """Set JAX's x64 mode from ``cfg.precision``; the CLI's job, never done at import."""
    import jax

    jax.config.update("jax_enable_x64", cfg.precision == "float64")


def _dtype(cfg: Config):
    import jax
    import jax.numpy as jnp

    if cfg.precision == "float32":
        return jnp.float32
    if not jax.config.read("jax_enable_x64"):
        raise ConfigError(
            "precision",
            "is float64 but JAX's x64 mode is off",
            "call jgsmc.app.config.apply_precision(cfg) first or use 'float32'",
        )
    return jnp.float64


def build_plant(cfg: Config):
    """The ``Plant`` record of ``plant.model`` (the true arm's and the nominal model);
    a ``ChainPlant`` for a 3-D model."""
    if cfg.is_chain:
        from jgsmc.plants.chain import ChainPlant

        return ChainPlant(_load_chain(cfg.raw["plant"])[0])
    plant = cfg.raw["plant"]
    if usercode.is_spec(plant["model"]):
        return usercode.factory_result(plant["model"], "plant.model", plant["path"])[0]
    return PLANTS[plant["model"]]


def _chain_scenario(cfg: Config, arr):
    import jax

    from jgsmc.plants.chain import ChainParams, joint_torque_limits, reflected_inertia
    from jgsmc.scenario import ChainUncertainty, Scenario, no_chain_uncertainty

    plant, scn = cfg.raw["plant"], cfg.raw["scenario"]
    model, (mass, com, inertia, _) = _load_chain(plant)
    armature = arr(plant["armature"]) + arr(
        reflected_inertia(plant["gear"], plant["rotor_inertia"])
    )
    nominal = ChainParams(arr(mass), arr(com), arr(inertia), armature, arr(plant["gravity"]))
    base = no_chain_uncertainty(model)
    unc = ChainUncertainty(
        **{k: arr(scn["uncertainty"].get(k, getattr(base, k))) for k in ChainUncertainty._fields}
    )
    tau_max = arr(scn["tau_max"])
    motor = joint_torque_limits(plant["gear"], motor=plant["motor_torque_max"], n=model.n)
    return Scenario(
        nominal=nominal,
        uncertainty=unc,
        reference=None,
        q0=arr(scn["q0"]),
        dq0=arr(scn["dq0"]),
        tau_max=arr(jax.numpy.minimum(tau_max, arr(motor))),
        key=jax.random.key_data(jax.random.key(scn["seed"])),
        torque_lag=_torque_lag(scn, arr),
    )


def build_scenario(cfg: Config):
    """The ``Scenario`` pytree: nominal arm, uncertainty, reference, initial state."""
    import jax

    from jgsmc.plants import ArmParams
    from jgsmc.reference import Quintic, Sinusoid
    from jgsmc.scenario import Scenario, Uncertainty

    arr = _array_maker(cfg)
    plant, scn = cfg.raw["plant"], cfg.raw["scenario"]
    ref = dict(scn["reference"])
    kind = ref.pop("kind")
    reference = (Sinusoid if kind == "sinusoid" else Quintic)(**{k: arr(v) for k, v in ref.items()})
    if cfg.is_chain:
        return _chain_scenario(cfg, arr)._replace(reference=reference)
    return Scenario(
        nominal=ArmParams(**{k: arr(plant[k]) for k in ArmParams._fields}),
        uncertainty=Uncertainty(**{k: arr(v) for k, v in scn["uncertainty"].items()}),
        reference=reference,
        q0=arr(scn["q0"]),
        dq0=arr(scn["dq0"]),
        tau_max=arr(scn["tau_max"]),
        key=jax.random.key_data(jax.random.key(scn["seed"])),
        torque_lag=_torque_lag(scn, arr),
    )


def _torque_lag(scn: dict, arr):
    """``Scenario.torque_lag``: None for none (0 on every joint), else the array."""
    return arr(scn["torque_lag"]) if any(scn["torque_lag"]) else None


def build_controllers(cfg: Config) -> list[ControllerSpec]:
    """One ``ControllerSpec`` per ``[[controller]]``, in file order."""
    plant, arr = build_plant(cfg), _array_maker(cfg)
    specs = []
    for c in cfg.raw["controller"]:
        if usercode.is_spec(c["law"]):
            law, gains_cls = usercode.build_law(c, plant)
            gains = gains_cls(**{k: arr(v) for k, v in c["gains"].items()})
            specs.append(ControllerSpec(c["name"], c["law"], law, gains))
            continue
        cls, gains_cls = LAWS[c["law"]]
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: c[k] for k in _OPTIONS if k in names}
        if "plant" in names:
            kwargs["plant"] = plant  # the controller's nominal model has the plant's form
        gains = gains_cls(**{k: arr(v) for k, v in c["gains"].items()})
        specs.append(ControllerSpec(c["name"], c["law"], cls(**kwargs), gains))
    return specs


def uses_measurement_noise(cfg: Config) -> bool:
    """Whether the rollout needs ``Control(measurement_noise=True)`` (a noise level > 0)."""
    return cfg.simulation.control.measurement_noise


def _array_maker(cfg: Config):
    import jax.numpy as jnp

    dtype = _dtype(cfg)
    return lambda v: jnp.asarray(v, dtype=dtype)


# ---------------------------------------------------------------------------
# Writing configs back: gains and [[controller]] tables, and a small TOML writer


def gains_to_dict(gains) -> dict:
    """A gains NamedTuple as plain numbers (``tuning.params.gains_to_dict``; imported
    here when called, so that loading a config does not load JAX)."""
    from tuning.params import gains_to_dict as plain

    return plain(gains)


def controller_to_dict(spec: ControllerSpec) -> dict:
    """The ``[[controller]]`` table of a spec (the inverse of ``controller_table``)."""
    out = {"name": spec.label, "law": spec.law}
    if usercode.is_spec(spec.law):
        out["path"] = usercode.import_folder(type(spec.controller))
    for key in _law_options(spec.law):
        out[key] = getattr(spec.controller, key)
    out["gains"] = gains_to_dict(spec.gains)
    return out


def controllers_to_toml(specs: Iterable[ControllerSpec]) -> str:
    """``[[controller]]`` tables that ``load_config`` accepts as they are (tuned gains)."""
    return to_toml({"controller": [controller_to_dict(s) for s in specs]})


def to_toml(doc: dict) -> str:
    """Serialise a dict of TOML types (what ``tomllib`` returns) to TOML text.

    Tables become ``[a.b]`` sections, lists of tables ``[[a]]``; tables inside
    an array-of-tables element are written inline (``gains = { ... }``).
    """
    lines: list[str] = []
    _emit(doc, [], lines, inline_tables=False)
    return "\n".join(lines).lstrip("\n") + "\n"


def _emit(t: dict, path: list[str], lines: list[str], inline_tables: bool) -> None:
    def is_aot(v):
        return isinstance(v, list) and v and all(isinstance(x, dict) for x in v)

    nested = {k: v for k, v in t.items() if (isinstance(v, dict) and not inline_tables)}
    aots = {k: v for k, v in t.items() if is_aot(v) and k not in nested}
    for k, v in t.items():
        if k not in nested and k not in aots:
            lines.append(f"{_toml_key(k)} = {_toml_value(v)}")
    for k, v in nested.items():
        sub = path + [_toml_key(k)]
        lines += ["", f"[{'.'.join(sub)}]"]
        _emit(v, sub, lines, inline_tables=False)
    for k, items in aots.items():
        sub = path + [_toml_key(k)]
        for item in items:
            lines += ["", f"[[{'.'.join(sub)}]]"]
            _emit(item, sub, lines, inline_tables=True)


def _toml_key(k: str) -> str:
    bare = k and all(c.isascii() and (c.isalnum() or c in "_-") for c in k)
    return k if bare else _toml_string(k)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        return ("inf" if v > 0 else "-inf") if math.isinf(v) else repr(v)
    if isinstance(v, str):
        return _toml_string(v)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        items = ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items())
        return "{ " + items + " }" if items else "{}"
    if hasattr(v, "isoformat"):  # TOML dates and times, as tomllib returns them
        return v.isoformat()
    raise TypeError(f"cannot write {type(v).__name__} as TOML")


def _toml_string(s: str) -> str:
    out = []
    for ch in s:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'
