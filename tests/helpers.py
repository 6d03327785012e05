"""Shared by the tests (``from helpers import ...``; pytest puts tests/ on sys.path):
the tuning problems, and the paper's arm as a 3-D chain.

Short horizons (0.2 s at 4 ms) and batches of 2-4 keep the tuning tests fast; the
cost is compilation, so the jitted problems below are built once per test session
(``functools.cache``) and every module's fixtures hand out the same compiled
functions.

The sampler is built from the kernel's own data types (``jgsmc.distributions``),
so the kernel's tests do not import the application; tests/test_app_tuning.py
checks that ``jgsmc.config.distributions.parse_distributions`` reads its TOML form
to the same sampler.
"""

from __future__ import annotations

import functools
import re
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

import jgsmc as J
from jgsmc.distributions import FieldDist, Sampler, centre
from jgsmc.plants.chain import IDENTITY, ChainModel, ChainPlant, chain_params
from jgsmc.scenario import ChainUncertainty, no_chain_uncertainty
from tuning.loss import LossSpec, Task, make_loss
from tuning.optimize import as_weight, make_gradient
from tuning.params import gain_map, unconstrain

ROOT = Path(__file__).resolve().parents[1]

DT, STEPS = 0.004, 50  # 0.2 s

# What [tuning.distributions] would say as TOML (tests/test_app_tuning.py reads it).
SAMPLER_TABLE = {
    "mass_offset": {"dist": "uniform", "low": -0.2, "high": 0.2},
    "dist_phase": {"dist": "uniform", "low": -3.0, "high": 3.0},
}


def uniform(base, name: str, low: float, high: float) -> FieldDist:
    """A uniform deviation of ``name`` in [low, high] around its centre in ``base``."""
    shape = centre(base, name).shape
    return FieldDist(
        field=name,
        kind="uniform",
        low=np.full(shape, low),
        high=np.full(shape, high),
        mean=np.full(shape, 0.0),
        std=np.full(shape, 0.0),
        value=np.full(shape, 0.0),
        relative=False,
    )


_BASE = J.paper_scenario()
SAMPLER = Sampler(
    _BASE,
    tuple(uniform(_BASE, name, d["low"], d["high"]) for name, d in SAMPLER_TABLE.items()),
)
SAMPLE = jax.jit(SAMPLER.sample, static_argnums=1)


def batch(seed, n=2):
    """``n`` sampled arms from ``SAMPLER`` (the same arms for the same seed)."""
    return SAMPLE(jax.random.key(seed), n)


class Store:
    """What ``tune``'s on_snapshot callback was last given (a run folder's file)."""

    def __init__(self):
        self.text = None

    def __call__(self, text):
        self.text = text


@functools.cache
def pd_problem():
    """Computed-torque PD (the cheapest law to compile): (gm, task, spec, vg, evaluate)
    with vg the jitted reverse-mode loss-and-gradient, evaluate the jitted loss."""
    gm = gain_map(J.default_pd_gains())
    # RK4's stages looped: what these tests check does not depend on the solver, and
    # the gradient compiles in about 60 % of the unrolled stages' time.
    task = Task(J.TWO_LINK, J.ComputedTorquePD(), J.Sim(DT, STEPS, solver=J.Solver("rk4-loop")))
    spec = LossSpec(effort_weight=1e-4)
    vg = make_gradient(task, gm, spec)
    evaluate = jax.jit(make_loss(task, gm, spec))
    # Compile both here, for the batches of 2 the tests use, so that the cost lands on
    # the fixture that shares them and not on whichever test happens to run first.
    args = (jnp.asarray(unconstrain(gm)), batch(0), as_weight(spec.effort_weight))
    jax.block_until_ready((vg(*args), evaluate(*args)))
    return gm, task, spec, vg, evaluate


def looped_stages_text(text: str) -> str:
    """A config's TOML text with ``solver = "rk4-loop"`` added to ``[simulation]``: RK4's
    stages as a loop, the same method to rounding, compiled in about 60 % of the time
    (for tests whose check does not depend on the solver)."""
    assert "\nsolver = " not in text, "the config already chooses a solver"
    return text.replace("[simulation]\n", '[simulation]\nsolver = "rk4-loop"\n', 1)


def small_config(tmp_path: Path, **tuning) -> Path:
    """configs/tune.toml shrunk to 0.2 s, two steps and a PD controller, with the
    ``tuning`` tables' keys added to the shipped ones; written to tmp_path."""
    from jgsmc import config as C

    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["simulation"] |= {"dt": DT, "horizon": 0.2, "save_every": 5, "t_window": 0.1}
    doc["controller"].append({"name": "PD", "law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}})
    t = doc["tuning"]
    t["controller"] = "PD"
    t["optimizer"] |= {"steps": 2, "snapshot_every": 1, "test_every": 1}
    t["data"] |= {"train_batch": 2, "test_batch": 3, "validation_batch": 0}
    t["loss"] |= {"t_window": 0.1}
    for key, value in tuning.items():  # a table's keys are added to the shipped ones
        t[key] = t[key] | value if isinstance(value, dict) and key in t else value
    path = tmp_path / "small.toml"
    path.write_text(C.to_toml(doc))
    return path


def planar_chain(arm, plane: str = "xz"):
    """The paper's arm as a 3-D chain: in the x-z plane (joints about -y, gravity -z) or
    the x-y plane (joints about z, gravity -y); angles from the horizontal x axis, the
    flange at the second link's tip (where the planar payload sits)."""
    axis, gravity = ((0.0, -1.0, 0.0), (0.0, 0.0, -1.0)) if plane == "xz" else (
        (0.0, 0.0, 1.0), (0.0, -1.0, 0.0))  # fmt: skip
    l1, l2 = (float(x) for x in arm.length)
    model = ChainModel(
        ("revolute", "revolute"),
        (axis, axis),
        (IDENTITY, IDENTITY),
        ((0.0, 0.0, 0.0), (l1, 0.0, 0.0)),
        flange_translation=(l2, 0.0, 0.0),
        name="paper_chain",
    )
    k = 1 if plane == "xz" else 2  # the inertia about the joint axis; the rest cannot act
    inertia = []
    for i_axis in np.asarray(arm.inertia):
        diag = [0.6 * i_axis, 0.7 * i_axis, 0.5 * i_axis]
        diag[k] = i_axis
        inertia.append([*diag, 0.05 * i_axis, 0.02 * i_axis, 0.04 * i_axis])
    com = [[float(c), 0.0, 0.0] for c in arm.com]
    g = float(arm.gravity) * np.array(gravity)
    return model, chain_params(model, arm.mass, com, inertia, None, g)


def paper_pair():
    """The paper's scenario with offsets, payload and friction, planar and as a chain."""
    scn = J.paper_scenario()
    u = scn.uncertainty._replace(
        mass_offset=jnp.array([0.1, -0.2]),
        com_offset=jnp.array([0.05, -0.1]),
        inertia_offset=jnp.array([-0.1, 0.2]),
        payload=jnp.array(0.3, dtype=float),  # not weakly typed: paper_scenario's programs
        viscous=jnp.array([0.5, 0.2]),
        coulomb=jnp.array([0.3, 0.1]),
    )
    scn = scn._replace(uncertainty=u)
    model, p = planar_chain(scn.nominal)
    same = {k: getattr(u, k) for k in ChainUncertainty._fields if k in u._fields}
    cu = no_chain_uncertainty(model)._replace(payload_mass=u.payload, **same)
    return scn, ChainPlant(model), scn._replace(nominal=p, uncertainty=cu)


def example(name: str):
    """A module of examples/ (a user's own code), loaded by its path."""
    import importlib.util

    path = Path(__file__).resolve().parents[1] / "examples" / f"{name}.py"
    spec = importlib.util.spec_from_file_location(f"examples_{name}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


# Walking a parsed TOML document (the config fuzzes)


def leaves(doc, path=()):
    """(path, value) of every scalar and array in a TOML document, arrays' items too."""
    if isinstance(doc, dict):
        for k, v in doc.items():
            yield from leaves(v, (*path, k))
    elif isinstance(doc, list):
        yield path, doc
        for i, v in enumerate(doc):
            yield from leaves(v, (*path, i))
    else:
        yield path, doc


def tables(doc, path=()):
    if isinstance(doc, dict):
        yield path
        for k, v in doc.items():
            yield from tables(v, (*path, k))
    elif isinstance(doc, list):
        for i, v in enumerate(doc):
            yield from tables(v, (*path, i))


def set_at(doc, path, value):
    node = doc
    for k in path[:-1]:
        node = node[k]
    node[path[-1]] = value


# The fault-injection tests' runs (tests/test_app_interrupt.py, tests/test_app_faults.py).


def mc_text(samples: int = 8, chunk_size: int = 2) -> str:
    """configs/montecarlo.toml at 0.1 s, its GSMC only, ``samples`` in chunks of
    ``chunk_size`` (8 in 2: 4 chunks), RK4's stages looped (it compiles faster)."""
    text = (ROOT / "configs" / "montecarlo.toml").read_text()
    head, _, tail = looped_stages_text(text).partition("\n[montecarlo]")
    head = re.sub(r"horizon = [0-9.]+", "horizon = 0.1", head)
    head = re.sub(r"t_window = [0-9.]+", "t_window = 0.05", head)
    head = "[[controller]]".join(head.split("[[controller]]")[:2])
    for key, value in (("samples", samples), ("chunk_size", chunk_size), ("save_every", 10)):
        tail, n = re.subn(rf"\n{key} = \d+", f"\n{key} = {value}", tail)
        assert n == 1, key
    tail = re.sub(r"\ncontrollers = \[[^\]]*\]", "", tail)
    return head + "\n[montecarlo]" + tail


def short_paper() -> str:
    """configs/paper.toml at 0.2 s, its first controller only, RK4's stages looped."""
    text = (ROOT / "configs" / "paper.toml").read_text()
    text = text.replace("horizon = 10.0", "horizon = 0.2").replace(
        "t_window = 5.0", "t_window = 0.1"
    )
    head, *tables = looped_stages_text(text).split("[[controller]]")
    return "[[controller]]".join([head, tables[0]])


def names(folder: Path) -> list[str]:
    """Every path under ``folder``, relative, hidden files included."""
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


def rest_base():
    """The paper's arm held at a constant reference, exactly modelled, from rest:
    computed torque makes e'' + kd e' + kp e = 0, critically damped, so |e_j|
    decays monotonically from |e_j(0)| and max |e| over the run is |q0 - q_ref|
    (the worst-arm searches' problem with a known worst vertex)."""
    scn = J.paper_scenario()
    ref = J.Sinusoid(jnp.zeros(2), jnp.ones(2), jnp.zeros(2), jnp.array([0.2, -0.3]))
    return scn._replace(uncertainty=J.no_uncertainty(2), reference=ref, q0=ref.offset)
