"""TOML run configurations: read, validate, fill in defaults.

``load_config`` is pure Python (no JAX array is built, no JAX flag flipped) and
raises ``ConfigError`` naming the dotted field for every bad input. The result,
``Config``, holds the resolved document (defaults filled in) as typed views:
``plant``, ``scenario``, ``controllers`` and ``simulation_table`` are its
validated tables and ``simulation`` the ``Sim`` built from them; written back
with ``jgsmc.config.toml.to_toml``, ``raw`` loads to the same ``Config``.
``jgsmc.config.build`` turns it into the kernels' inputs. The format is
described in docs/config.md and shown, commented, in configs/paper.toml.
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path

from jgsmc.config import limits, usercode
from jgsmc.config.errors import ConfigError, one_line
from jgsmc.config.fields import Field, check_keys, choice, integer, number, table, type_name
from jgsmc.config.limits import EXACT_MAX, check_delay, check_seed, check_steps
from jgsmc.config.noise import measurement_noise
from jgsmc.config.plant import is_chain, plant_table
from jgsmc.config.schema import (
    CHAIN_UNCERTAINTY_FIELDS,
    OPTIONS,
    PASS_THROUGH,
    PRECISIONS,
    REFERENCES,
    SCENARIO_FIELDS,
    SECTIONS,
    UNCERTAINTY_FIELDS,
    gain_fields,
    law_options,
    resolve_fields,
)
from jgsmc.controllers import LAWS
from jgsmc.sim import CONTROL_MODES, METHODS, Control, SaveAt, Sim, Solver

_HERE = Path(__file__).resolve().parents[1]  # the jgsmc package folder


@dataclasses.dataclass(frozen=True)
class Config:
    """A validated run configuration. ``raw`` holds every value, defaults filled in;
    read it through the typed views below rather than by key."""

    path: Path | None
    raw: dict
    precision: str
    simulation: Sim  # with measurement noise on if a noise level is > 0 (jgsmc.config.noise)
    sections: dict  # the sections the commands own ([montecarlo], [tuning], [worst]), as given

    @property
    def plant(self) -> dict:
        """The resolved ``[plant]`` table."""
        return self.raw["plant"]

    @property
    def scenario(self) -> dict:
        """The resolved ``[scenario]`` table, its ``reference`` and ``uncertainty`` included."""
        return self.raw["scenario"]

    @property
    def controllers(self) -> list[dict]:
        """The resolved ``[[controller]]`` tables, in file order."""
        return self.raw["controller"]

    @property
    def controller_names(self) -> list[str]:
        return [c["name"] for c in self.controllers]

    @property
    def simulation_table(self) -> dict:
        """The resolved ``[simulation]`` table (times in seconds), as written back."""
        return self.raw["simulation"]

    def with_section(self, name: str, t: dict) -> Config:
        """This config with a command's section (``PASS_THROUGH``) replaced by ``t``
        (a study's variant of ``[tuning]``, say); checked when that command's parser reads it."""
        if name not in PASS_THROUGH:
            raise ValueError(f"{name!r} is not one of the sections {PASS_THROUGH}")
        raw, sections = {**self.raw, name: t}, {**self.sections, name: t}
        return dataclasses.replace(self, raw=raw, sections=sections)

    @property
    def n_joints(self) -> int:
        plant = self.plant
        return len(plant["mass"]) if "mass" in plant else len(plant["gear"])

    @property
    def is_chain(self) -> bool:
        """A 3-D serial chain (``jgsmc.plants.chain``), not a planar arm."""
        return is_chain(self.plant)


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
    """The parsed TOML of ``path``, within ``jgsmc.config.limits``' file bounds."""
    text = limits.read_config_text(path)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(str(path), f"is not valid TOML: {one_line(e)}") from None
    except RecursionError:
        raise limits.too_deep(str(path)) from None
    limits.check_depth(doc, str(path))
    return doc


def config_from_dict(doc: dict, path: str | Path | None = None) -> Config:
    """Validate a parsed TOML document (the dict ``tomllib`` returns)."""
    check_keys(doc, SECTIONS + PASS_THROUGH, "", "top-level")
    precision = choice(doc.get("precision", "float64"), "precision", PRECISIONS)
    sim_raw, sim = _simulation(table(doc, "simulation", required=False), "simulation")
    plant = plant_table(table(doc, "plant"), "plant", path)
    chain = is_chain(plant)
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
    noisy = measurement_noise(raw["scenario"])
    sim = sim._replace(control=sim.control._replace(measurement_noise=noisy))
    check_torque_lag(raw["scenario"]["torque_lag"], sim.dt, "simulation.dt")
    return Config(path and Path(path), raw, precision, sim, sections)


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
    # How XLA:CPU runs the step loops (jgsmc.config.xla_loops reads it before JAX
    # starts); results do not depend on it, so it is checked here and kept out of raw.
    choice(t.get("xla_loops", "auto"), f"{where}.xla_loops", ("auto", "fused", "thunks"))
    dt = number(t.get("dt", 0.001), f"{where}.dt", Field(False, bound="> 0"))
    horizon = number(t.get("horizon", 10.0), f"{where}.horizon", Field(False, bound="> 0"))
    ratio = horizon / dt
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
            f"use a divisor of {steps}, e.g. {divisor_near(steps, 10)}",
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


def divisor_near(steps: int, target: int) -> int:
    """The divisor of ``steps`` nearest ``target`` (the smaller on a tie); at most
    2 target tries, since 1 divides everything."""
    target = max(1, min(target, steps))
    for dist in range(target):
        for d in (target - dist, target + dist):
            if 1 <= d <= steps and steps % d == 0:
                return d
    return 1


def _scenario(t: dict, where: str, n: int, chain: bool = False) -> dict:
    check_keys(t, tuple(SCENARIO_FIELDS) + ("seed", "reference", "uncertainty"), where)
    out = resolve_fields(
        {k: v for k, v in t.items() if k in SCENARIO_FIELDS}, SCENARIO_FIELDS, where, n
    )
    out["seed"] = check_seed(integer(t.get("seed", 0), f"{where}.seed", minimum=0), f"{where}.seed")
    out["reference"] = _reference(table(t, "reference", where), f"{where}.reference", n)
    unc = table(t, "uncertainty", where, required=False)
    schema = CHAIN_UNCERTAINTY_FIELDS if chain else UNCERTAINTY_FIELDS
    out["uncertainty"] = resolve_fields(unc, schema, f"{where}.uncertainty", n)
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
        raise ConfigError(f"{where}.kind", "is required", f"add kind = one of {list(REFERENCES)}")
    kind = choice(t["kind"], f"{where}.kind", tuple(REFERENCES))
    fields = REFERENCES[kind]
    check_keys(t, ("kind",) + tuple(fields), where, f"kind '{kind}'")
    return {
        "kind": kind,
        **resolve_fields({k: v for k, v in t.items() if k != "kind"}, fields, where, n),
    }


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
    options = law_options(law)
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
        choices, default = OPTIONS[key]
        out[key] = choice(t.get(key, default), f"{where}.{key}", choices)
    fields = gain_fields(law, n)
    gains = table(t, "gains", where, required=bool(fields))
    out["gains"] = resolve_fields(gains, fields, f"{where}.gains", n, what="gain")
    return out
