"""A validated ``Config`` built into the kernels' inputs: the plant, the scenario
pytree, each ``[[controller]]``'s law and gains, and the ``Sim`` a command runs.

JAX arrays from here on, in the config's precision (``apply_precision`` first
for float64). The divergence bound: the kernel flags a state with |q| or |dq|
past ``Sim.blowup``. Its default, 1e6, lets an arm spin to 690 rad at 2e4 rad/s
unflagged; a config's run uses a bound relative to the run instead:
``BOUND_FACTOR`` times (1 + the largest of the reference's |position| and
|velocity| and the initial state's), 135 for the paper's arm. A state past it
is far outside anything a tracking controller does on that reference.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

from jgsmc.config import usercode
from jgsmc.config.chains import load_chain
from jgsmc.config.errors import ConfigError
from jgsmc.config.load import Config
from jgsmc.config.schema import OPTIONS
from jgsmc.controllers import LAWS
from jgsmc.plants import PLANTS

BOUND_FACTOR = 100.0


class ControllerSpec(NamedTuple):
    """One ``[[controller]]`` built: its label, law key, controller object and gains pytree."""

    label: str
    law: str
    controller: Any
    gains: Any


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
            "call jgsmc.config.apply_precision(cfg) first or use 'float32'",
        )
    return jnp.float64


def build_plant(cfg: Config):
    """The ``Plant`` record of ``plant.model`` (the true arm's and the nominal model);
    a ``ChainPlant`` for a 3-D model."""
    if cfg.is_chain:
        from jgsmc.plants.chain import ChainPlant

        return ChainPlant(load_chain(cfg.plant)[0])
    plant = cfg.plant
    if usercode.is_spec(plant["model"]):
        return usercode.factory_result(plant["model"], "plant.model", plant["path"])[0]
    return PLANTS[plant["model"]]


def _chain_scenario(cfg: Config, arr):
    import jax

    from jgsmc.plants.chain import ChainParams, joint_torque_limits, reflected_inertia
    from jgsmc.scenario import ChainUncertainty, Scenario, no_chain_uncertainty

    plant, scn = cfg.plant, cfg.scenario
    model, (mass, com, inertia, _) = load_chain(plant)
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
    plant, scn = cfg.plant, cfg.scenario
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
    for c in cfg.controllers:
        if usercode.is_spec(c["law"]):
            law, gains_cls = usercode.build_law(c, plant)
            gains = gains_cls(**{k: arr(v) for k, v in c["gains"].items()})
            specs.append(ControllerSpec(c["name"], c["law"], law, gains))
            continue
        cls, gains_cls = LAWS[c["law"]]
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: c[k] for k in OPTIONS if k in names}
        if "plant" in names:
            kwargs["plant"] = plant  # the controller's nominal model has the plant's form
        gains = gains_cls(**{k: arr(v) for k, v in c["gains"].items()})
        specs.append(ControllerSpec(c["name"], c["law"], cls(**kwargs), gains))
    return specs


def _array_maker(cfg: Config):
    import jax.numpy as jnp

    dtype = _dtype(cfg)
    return lambda v: jnp.asarray(v, dtype=dtype)


def blowup_bound(cfg: Config) -> float:
    """The run-relative divergence bound of a config, in rad and rad/s."""
    scn = cfg.scenario
    ref = scn["reference"]
    if ref["kind"] == "sinusoid":
        q = max(abs(o) + abs(a) for o, a in zip(ref["offset"], ref["amplitude"], strict=True))
        dq = max(abs(a * w) for a, w in zip(ref["amplitude"], ref["frequency"], strict=True))
    else:  # quintic: positions between start and goal, peak speed 1.875 |goal - start| / T
        q = max(max(abs(s), abs(g)) for s, g in zip(ref["start"], ref["goal"], strict=True))
        span = max(abs(g - s) for s, g in zip(ref["start"], ref["goal"], strict=True))
        dq = 1.875 * span / ref["duration"]
    q = max(q, *(abs(x) for x in scn["q0"]))
    dq = max(dq, *(abs(x) for x in scn["dq0"]))
    return BOUND_FACTOR * (1.0 + max(q, dq))


def run_sim(cfg, sim=None):
    """The ``Sim`` a command runs for ``cfg``: ``sim`` (default the config's
    ``[simulation]``) with the run-relative divergence bound."""
    sim = cfg.simulation if sim is None else sim
    return sim._replace(blowup=blowup_bound(cfg))
