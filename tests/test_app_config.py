"""The config format (README.md, config reference): validation names the field, defaults fill
in, configs round-trip through TOML, and the shipped configs are the paper's."""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgsmc
import jgsmc as J
from jgsmc import config as C
from jgsmc.config import schema as S
from jgsmc.config.errors import ConfigError
from jgsmc.controllers import LAWS
from jgsmc.scenario import ChainUncertainty

ROOT = Path(__file__).resolve().parent.parent

MINIMAL = """
[plant]
mass = [4.8152, 0.7134]
length = [0.300, 0.268]
inertia = [7.462, 0.106]
[scenario]
q0 = [-0.17453292519943295, 0.3490658503988659]
[scenario.reference]
kind = "sinusoid"
amplitude = [0.17453292519943295, 0.17453292519943295]
[[controller]]
law = "gsmc"
gains = { gamma = 5.0, kappa = [5.0, 5.0], l = [5.0, 10.0], rho = [100.0, 10.0], zeta = 0.5 }
[[controller]]
name = "SMC printed"
law = "smc"
form = "printed"
gains = { C = [10.0, 10.0], K = [15.0, 5.0], eta = 50.0, phi = 1.0 }
"""


def base() -> dict:
    return tomllib.loads(MINIMAL)


def error_of(doc: dict) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        C.config_from_dict(doc)
    err = info.value
    assert "\n" not in str(err), str(err)
    return err


def _set(path: str, value):
    """A mutation of the base document: set (or, with value DELETE, remove) a dotted key."""

    def apply(doc):
        *parents, last = path.split(".")
        t = doc
        for p in parents:
            t = t[int(p)] if isinstance(t, list) else t[p]
        if value is DELETE:
            del t[last]
        else:
            t[last] = value
        return doc

    return apply


DELETE = object()

# (mutation, the field the error must name)
BAD = {
    "unknown top-level key": (_set("simulaton", {}), "simulaton"),
    "unknown simulation key": (_set("simulation", {"dtt": 0.001}), "simulation.dtt"),
    "unknown gain": (_set("controller.0.gains.rhoo", 1.0), "controller[0].gains.rhoo"),
    "unknown uncertainty key": (
        _set("scenario.uncertainty", {"mass_ofset": [0.1, 0.1]}),
        "scenario.uncertainty.mass_ofset",
    ),
    "option of another law": (_set("controller.1.smoothing", "sat"), "controller[1].smoothing"),
    "dt as string": (_set("simulation", {"dt": "0.001"}), "simulation.dt"),
    "dt as bool": (_set("simulation", {"dt": True}), "simulation.dt"),
    "gain as bool": (_set("controller.0.gains.zeta", True), "controller[0].gains.zeta"),
    "scalar gain as list": (_set("controller.1.gains.eta", [1.0, 2.0]), "controller[1].gains.eta"),
    "short list": (_set("plant.length", [0.3]), "plant.length"),
    "long gain list": (_set("controller.0.gains.rho", [1.0, 2.0, 3.0]), "controller[0].gains.rho"),
    "negative rho entry": (
        _set("controller.0.gains.rho", [100.0, -1.0]),
        "controller[0].gains.rho",
    ),
    "zero zeta": (_set("controller.0.gains.zeta", 0.0), "controller[0].gains.zeta"),
    "negative kappa": (_set("controller.0.gains.kappa", [-1.0, 5.0]), "controller[0].gains.kappa"),
    "zero gain, printed form": (_set("controller.1.gains.eta", 0), "controller[1].gains.eta"),
    "infinite gain": (_set("controller.1.gains.K", [math.inf, 1.0]), "controller[1].gains.K"),
    "missing gain": (_set("controller.0.gains.zeta", DELETE), "controller[0].gains.zeta"),
    "missing gains table": (_set("controller.1.gains", DELETE), "controller[1].gains"),
    "zero dt": (_set("simulation", {"dt": 0.0}), "simulation.dt"),
    "negative dt": (_set("simulation", {"dt": -0.001}), "simulation.dt"),
    "fractional steps": (_set("simulation", {"horizon": 0.5005}), "simulation.horizon"),
    "save_every not dividing": (
        _set("simulation", {"horizon": 0.5, "save_every": 7}),
        "simulation.save_every",
    ),
    "save_every zero": (_set("simulation", {"save_every": 0}), "simulation.save_every"),
    "save_every float": (_set("simulation", {"save_every": 10.0}), "simulation.save_every"),
    "t_window at horizon": (
        _set("simulation", {"horizon": 1.0, "t_window": 1.0}),
        "simulation.t_window",
    ),
    "unknown control mode": (_set("simulation", {"control": "sampled"}), "simulation.control"),
    "unknown law": (_set("controller.0.law", "gsmcc"), "controller[0].law"),
    "unknown smoothing": (_set("controller.0.smoothing", "sign"), "controller[0].smoothing"),
    "unknown form": (_set("controller.1.form", "book"), "controller[1].form"),
    "unknown model": (_set("plant.model", "scara"), "plant.model"),
    "unknown precision": (_set("precision", "float16"), "precision"),
    "unknown reference kind": (_set("scenario.reference.kind", "step"), "scenario.reference.kind"),
    "zero mass": (_set("plant.mass", [0.0, 0.7]), "plant.mass"),
    "negative length": (_set("plant.length", [0.3, -0.2]), "plant.length"),
    "zero inertia": (_set("plant.inertia", [7.4, 0.0]), "plant.inertia"),
    "two_link with 3 links": (_set("plant.mass", [1.0, 1.0, 1.0]), "plant.mass"),
    "duplicate names": (_set("controller.1.name", "gsmc"), "controller[1].name"),
    "missing q0": (_set("scenario.q0", DELETE), "scenario.q0"),
    "missing scenario": (_set("scenario", DELETE), "scenario"),
    "controller as a table": (_set("controller", {"law": "gsmc"}), "controller"),
    "no controller": (_set("controller", DELETE), "controller"),
    "quintic without duration": (
        _set("scenario.reference", {"kind": "quintic", "start": 0.0, "goal": 1.0}),
        "scenario.reference.duration",
    ),
    "seed negative": (_set("scenario.seed", -1), "scenario.seed"),
    "negative torque lag": (_set("scenario.torque_lag", -0.01), "scenario.torque_lag"),
    "torque lag on some joints": (_set("scenario.torque_lag", [0.01, 0.0]), "scenario.torque_lag"),
    "torque lag below dt": (_set("scenario.torque_lag", 1e-4), "scenario.torque_lag"),
    "mass modulation >= 1": (
        _set("scenario.uncertainty", {"mod_amp": 1.0}),
        "scenario.uncertainty.mod_amp",
    ),
}


@pytest.mark.parametrize("case", list(BAD))
def test_each_bad_input_names_its_field(case):
    mutate, field = BAD[case]
    err = error_of(mutate(base()))
    assert err.field == field
    assert str(err).startswith(field + ": ")


def test_unknown_key_suggests_the_close_one():
    assert "did you mean 'simulation'" in str(error_of(_set("simulaton", {})(base())))
    err = error_of(_set("controller.0.gains.rhoo", 1.0)(base()))
    assert "did you mean 'rho'" in str(err)


def test_kappa_zero_is_allowed():
    cfg = C.config_from_dict(_set("controller.0.gains.kappa", [0.0, 0.0])(base()))
    assert cfg.raw["controller"][0]["gains"]["kappa"] == [0.0, 0.0]


def test_missing_file_names_the_path(tmp_path):
    path = tmp_path / "nope.toml"
    with pytest.raises(ConfigError) as info:
        C.load_config(path)
    assert info.value.field == str(path)


def test_unparsable_file_names_the_path_and_line(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[simulation]\ndt = = 0.001\n")
    with pytest.raises(ConfigError) as info:
        C.load_config(path)
    assert info.value.field == str(path)
    assert "line 2" in str(info.value) and "\n" not in str(info.value)


def test_defaults_fill_in():
    raw = C.config_from_dict(base()).raw
    assert raw["precision"] == "float64"
    assert raw["simulation"] == {
        "dt": 0.001,
        "horizon": 10.0,
        "save_every": 10,
        "solver": "rk4",
        "control": "continuous",
        "t_window": 5.0,
        "control_period": 0.001,
        "control_delay": 0,
    }
    assert raw["plant"]["model"] == "two_link"
    assert raw["plant"]["com"] == [0.15, 0.134]
    assert raw["plant"]["gravity"] == 9.81
    scn = raw["scenario"]
    assert scn["dq0"] == [0.0, 0.0] and scn["tau_max"] == [math.inf, math.inf]
    assert scn["seed"] == 0
    assert scn["reference"] == {
        "kind": "sinusoid",
        "amplitude": [math.pi / 18] * 2,
        "frequency": [1.0, 1.0],
        "phase": [0.0, 0.0],
        "offset": [0.0, 0.0],
    }
    unc = scn["uncertainty"]
    assert set(unc) == set(jgsmc.Uncertainty._fields)
    assert unc["coulomb_vel"] == 0.01 and unc["payload"] == 0.0 and unc["mod_amp"] == [0.0, 0.0]
    gsmc = raw["controller"][0]
    assert gsmc["name"] == "gsmc" and gsmc["smoothing"] == "sat"
    assert gsmc["gains"]["gamma"] == [5.0, 5.0]  # a number applies to every joint


def test_torque_lag_builds_the_scenarios_lag():
    assert C.build_scenario(C.config_from_dict(base())).torque_lag is None  # 0: none
    doc = _set("scenario.torque_lag", [0.002, 0.005])(base())
    lag = C.build_scenario(C.config_from_dict(doc)).torque_lag
    np.testing.assert_array_equal(np.asarray(lag), [0.002, 0.005])


def test_simulation_spec_counts_steps():
    doc = base()
    doc["simulation"] = {"dt": 0.002, "horizon": 0.5, "save_every": 5, "control": "held"}
    sim = C.config_from_dict(doc).simulation
    expected = J.Sim(0.002, 250, 0.25, save=J.SaveAt(5), control=J.Control("held"))
    assert sim == expected and sim.horizon == 0.5


def test_resolved_config_round_trips():
    doc = base()
    doc["montecarlo"] = {"samples": 64, "spread": {"mass": [0.1, 0.2]}, "runs": [{"a": 1}]}
    cfg = C.config_from_dict(doc)
    again = C.config_from_dict(tomllib.loads(C.resolved_toml(cfg)))
    assert again.raw == cfg.raw
    assert again.sections == {"montecarlo": doc["montecarlo"]}


def test_controllers_toml_loads_back_identically():
    cfg = C.config_from_dict(base())
    specs = C.build_controllers(cfg)
    doc = copy.deepcopy(cfg.raw)
    doc["controller"] = tomllib.loads(C.controllers_to_toml(specs))["controller"]
    again = C.build_controllers(C.config_from_dict(doc))
    for a, b in zip(specs, again, strict=True):
        assert (a.label, a.law, a.controller) == (b.label, b.law, b.controller)
        assert_trees_equal(a.gains, b.gains)


def test_gains_to_dict_keeps_shapes():
    assert C.gains_to_dict(jgsmc.paper_smc_gains()) == {
        "C": [10.0, 10.0],
        "K": [15.0, 5.0],
        "eta": 50.0,
        "phi": 1.0,
    }


def test_schemas_cover_the_kernels():
    for law, (_, gains_cls) in LAWS.items():
        if gains_cls._fields:
            assert law in C.GAIN_FIELDS, f"add law '{law}' to jgsmc.config.schema.GAIN_FIELDS"
            assert tuple(C.GAIN_FIELDS[law]) == gains_cls._fields
    assert tuple(C.UNCERTAINTY_FIELDS) == jgsmc.Uncertainty._fields
    assert tuple(S.PLANT_FIELDS) == jgsmc.ArmParams._fields
    assert tuple(S.REFERENCES["sinusoid"]) == jgsmc.Sinusoid._fields
    assert tuple(S.REFERENCES["quintic"]) == jgsmc.Quintic._fields


def assert_trees_equal(a, b):
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_paper_toml_is_the_papers_scenario_and_gains():
    cfg = C.load_config(None)
    assert cfg.path == C.builtin_config_path() and cfg.path.name == "paper.toml"
    assert_trees_equal(C.build_scenario(cfg), jgsmc.paper_scenario())
    gsmc, smc, robust = C.build_controllers(cfg)
    assert gsmc.controller == jgsmc.GSMC(smoothing="sat")
    assert smc.controller == jgsmc.SMC(form="textbook")
    assert robust.controller == jgsmc.Robust(form="textbook")
    assert_trees_equal(gsmc.gains, jgsmc.paper_gsmc_gains())
    assert_trees_equal(smc.gains, jgsmc.paper_smc_gains())
    assert_trees_equal(robust.gains, jgsmc.paper_robust_gains())
    assert cfg.simulation == J.Sim(0.001, 10000, 5.0, save=J.SaveAt(10))


def test_reproduction_toml_is_paper_toml_plus_variants():
    paper = C.load_config(ROOT / "configs" / "paper.toml")
    repro = C.load_config(ROOT / "configs" / "reproduction.toml")
    for section in ("precision", "simulation", "plant", "scenario"):
        assert repro.raw[section] == paper.raw[section]
    assert repro.raw["controller"][:3] == paper.raw["controller"]
    specs = {s.label: s for s in C.build_controllers(repro)}
    assert_trees_equal(specs["GSMC kappa=0"].gains, jgsmc.paper_gsmc_gains(kappa=0.0))
    assert specs["GSMC linear"].controller == jgsmc.GSMC(smoothing="linear")
    assert specs["SMC printed"].controller == jgsmc.SMC(form="printed")
    assert specs["Robust printed"].controller == jgsmc.Robust(form="printed")
    assert_trees_equal(specs["Ideal kappa=0"].gains, jgsmc.paper_ideal_gains(kappa=0.0))
    assert_trees_equal(specs["Ideal kappa=5"].gains, jgsmc.paper_ideal_gains(kappa=5.0))
    assert_trees_equal(specs["CTC-PD"].gains, jgsmc.default_pd_gains())


@pytest.mark.slow
def test_quintic_toml_starts_at_rest_on_the_reference():
    cfg = C.load_config(ROOT / "configs" / "quintic.toml")
    scn = C.build_scenario(cfg)
    ref = scn.reference(jnp.asarray(0.0))
    np.testing.assert_array_equal(ref.q, scn.q0)
    assert_trees_equal(scn.uncertainty, jgsmc.paper_uncertainty())
    assert [s.label for s in C.build_controllers(cfg)] == ["GSMC", "SMC", "Robust"]


def test_float32_precision_builds_float32():
    doc = base()
    doc["precision"] = "float32"
    cfg = C.config_from_dict(doc)
    leaves = jax.tree.leaves((C.build_scenario(cfg).nominal, C.build_controllers(cfg)[0].gains))
    assert {x.dtype for x in leaves} == {jnp.dtype("float32")}


def test_float64_without_x64_is_a_config_error():
    cfg = C.config_from_dict(base())
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(ConfigError) as info:
            C.build_scenario(cfg)
    finally:
        jax.config.update("jax_enable_x64", True)
    assert info.value.field == "precision"


def test_planar_model_takes_n_links():
    doc = base()
    doc["plant"] = {
        "model": "planar",
        "mass": [1.0, 1.0, 1.0],
        "length": [0.3, 0.3, 0.3],
        "inertia": [0.01, 0.01, 0.01],
    }
    doc["scenario"] = {"q0": [0.0, 0.0, 0.0], "reference": {"kind": "sinusoid", "amplitude": 0.1}}
    doc["controller"] = [{"law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}}]
    cfg = C.config_from_dict(doc)
    assert cfg.n_joints == 3
    assert C.build_plant(cfg) is jgsmc.PLANAR
    assert C.build_controllers(cfg)[0].gains.kp.shape == (3,)


def test_pyproject_lists_every_package():
    """The package list is explicit (configs/ installs as jgsmc.configs): a new
    package folder must be added to [tool.setuptools] packages."""
    setup = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    assert setup["package-dir"] == {"jgsmc.configs": "configs"}
    listed = set(setup["packages"]) - {"jgsmc.configs"}
    found = set()
    for top in ("jgsmc", "tuning"):
        for folder in [ROOT / top, *(ROOT / top).rglob("*")]:
            if folder.is_dir() and folder.name != "__pycache__" and any(folder.glob("*.py")):
                found.add(".".join(folder.relative_to(ROOT).parts))
    assert found == listed, "make [tool.setuptools] packages in pyproject.toml match the folders"


# --- 3-D chains: [plant] model = "urdf" | "dh" | "puma560" | "panda" | "ur5" ------------

TWO_JOINT_URDF = """<robot name="two">
  <link name="base"/>
  <link name="l1"><inertial><mass value="2.0"/><origin xyz="0 0 0.1"/>
    <inertia ixx="0.02" iyy="0.02" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="l2"><inertial><mass value="1.0"/><origin xyz="0.1 0 0"/>
    <inertia ixx="0.01" iyy="0.01" izz="0.005" ixy="0" ixz="0" iyz="0"/></inertial></link>
  <link name="tool"/>
  <joint name="j1" type="revolute"><parent link="base"/><child link="l1"/>
    <axis xyz="0 0 1"/><limit effort="10" velocity="1" lower="-3" upper="3"/></joint>
  <joint name="j2" type="{j2}"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0.3" rpy="1.5707963267948966 0 0"/><axis xyz="0 0 1"/>
    <limit effort="10" velocity="1" lower="-3" upper="3"/></joint>
  <joint name="tool_joint" type="fixed"><parent link="l2"/><child link="tool"/>
    <origin xyz="0.2 0 0"/></joint>
</robot>
"""


def chain_doc(plant: dict, n: int) -> dict:
    return {
        "plant": plant,
        "scenario": {
            "q0": [0.1] * n,
            "reference": {"kind": "sinusoid", "amplitude": 0.1},
            "uncertainty": {"payload_mass": 0.5, "stribeck": 0.2, "coulomb_asym": 0.1},
        },
        "controller": [{"law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}}],
    }


@pytest.mark.slow
def test_urdf_model_loads_relative_to_the_config_and_builds_a_chain(tmp_path):
    (tmp_path / "two.urdf").write_text(TWO_JOINT_URDF.format(j2="revolute"))
    doc = chain_doc(
        {
            "model": "urdf",
            "path": "two.urdf",
            "tip": "tool",
            "gear": [10.0, 20.0],
            "rotor_inertia": [1e-4, 2e-4],
            "motor_torque_max": [0.5, 0.2],
        },  # fmt: skip
        2,
    )
    doc["scenario"]["tau_max"] = [3.0, 10.0]
    cfg = C.config_from_dict(doc, tmp_path / "run.toml")
    assert cfg.is_chain and cfg.n_joints == 2
    assert cfg.raw["plant"]["path"] == str(tmp_path / "two.urdf")
    assert C.config_from_dict(cfg.raw).raw == cfg.raw  # the resolved document loads back
    plant, scn = C.build_plant(cfg), C.build_scenario(cfg)
    assert plant.model.joint_names == ("j1", "j2") and plant.model.flange_translation[0] == 0.2
    # armature G^2 J; joint limit min(tau_max, |G| motor limit)
    np.testing.assert_allclose(scn.nominal.armature, [100 * 1e-4, 400 * 2e-4], rtol=1e-15)
    np.testing.assert_allclose(scn.tau_max, [3.0, 4.0], rtol=1e-15)
    assert isinstance(scn.uncertainty, ChainUncertainty)
    np.testing.assert_allclose(scn.uncertainty.mount_translation, [0.2, 0.0, 0.0])
    assert float(scn.uncertainty.payload_mass) == 0.5
    np.testing.assert_allclose(scn.uncertainty.stribeck, [0.2, 0.2])


@pytest.mark.parametrize(
    "plant, field, message",
    [
        ({"path": "missing.urdf", "tip": "tool"}, "plant.path", "does not exist"),
        ({"path": "two.urdf", "tip": "gripper"}, "plant.tip", "gripper"),
        ({"path": "floating.urdf", "tip": "tool"}, "plant.tip", "'floating'"),
        ({"path": "two.urdf"}, "plant.tip", "is required"),
        ({"path": "two.urdf", "tip": "tool", "mass": [1.0]}, "plant.mass", "not a key"),
        ({"path": "two.urdf", "tip": "tool", "gear": [1.0]}, "plant.gear", "expected 2"),
    ],
)
@pytest.mark.slow
def test_bad_urdf_models_are_refused_in_one_line(tmp_path, plant, field, message):
    (tmp_path / "two.urdf").write_text(TWO_JOINT_URDF.format(j2="revolute"))
    (tmp_path / "floating.urdf").write_text(TWO_JOINT_URDF.format(j2="floating"))
    with pytest.raises(ConfigError) as e:
        C.config_from_dict(chain_doc({"model": "urdf", **plant}, 2), tmp_path / "run.toml")
    assert e.value.field == field and message in str(e.value) and "\n" not in str(e.value)


def test_bad_urdf_exits_2_from_the_command_line(tmp_path, capsys):
    from jgsmc.app import cli

    (tmp_path / "two.urdf").write_text(TWO_JOINT_URDF.format(j2="floating"))
    doc = chain_doc({"model": "urdf", "path": "two.urdf", "tip": "tool"}, 2)
    (tmp_path / "run.toml").write_text(C.to_toml(doc))
    assert cli.main(["simulate", str(tmp_path / "run.toml"), "--check"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "plant.tip" in err and "'j2'" in err
    assert "Traceback" not in err


@pytest.mark.slow
def test_dh_table_model_matches_the_kernels_dh_loader():
    from jgsmc.plants.dh import DH, chain_from_dh, params_from_dh

    links = [
        {"a": 0.0, "alpha": 1.5707963267948966, "d": 0.3, "mass": 2.0, "com": [0.0, -0.1, 0.0],
         "inertia": [0.02, 0.01, 0.02, 0.0, 0.0, 0.0]},
        {"a": 0.4, "mass": 1.5, "com": [-0.2, 0.0, 0.0], "inertia": [0.01, 0.03, 0.03, 0, 0, 0]},
        {"kind": "prismatic", "theta": 0.3, "mass": 0.5, "inertia": [1e-3, 1e-3, 1e-3, 0, 0, 0]},
    ]  # fmt: skip
    cfg = C.config_from_dict(chain_doc({"model": "dh", "links": links}, 3))
    plant, scn = C.build_plant(cfg), C.build_scenario(cfg)
    rows = [DH(0.0, 1.5707963267948966, 0.3), DH(0.4), DH(theta=0.3, kind="prismatic")]
    model = chain_from_dh(rows)
    assert plant.model == model
    p = params_from_dh(
        rows,
        [2.0, 1.5, 0.5],
        [[0, -0.1, 0], [-0.2, 0, 0], [0, 0, 0]],
        [[0.02, 0.01, 0.02, 0, 0, 0], [0.01, 0.03, 0.03, 0, 0, 0], [1e-3, 1e-3, 1e-3, 0, 0, 0]],
    )
    for a, b in zip(scn.nominal, p, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=1e-15)


@pytest.mark.parametrize(
    "links, field, message",
    [
        ([], "plant.links", "non-empty array"),
        ([{"mass": 1.0}], "plant.links[0].inertia", "required"),
        ([{"mass": 1.0, "inertia": [1, 1, 1, 0, 0, 0], "kind": "ball"}], "plant.links[0].kind", ""),
        ([{"mass": 1.0, "inertia": [1, 1, 1]}], "plant.links[0].inertia", "expected 6"),
    ],
)
def test_bad_dh_tables_are_refused(links, field, message):
    with pytest.raises(ConfigError) as e:
        C.config_from_dict(chain_doc({"model": "dh", "links": links}, 1))
    assert e.value.field == field and message in str(e.value)


def test_chain_uncertainty_schema_covers_the_kernels_and_planar_keys_are_refused():
    settable = tuple(
        f for f in ChainUncertainty._fields if f not in ("mount_rotation", "mount_translation")
    )
    assert tuple(C.CHAIN_UNCERTAINTY_FIELDS) == settable
    doc = chain_doc({"model": "puma560"}, 6)
    doc["scenario"]["uncertainty"]["length_offset"] = 0.1  # planar only
    with pytest.raises(ConfigError) as e:
        C.config_from_dict(doc)
    assert e.value.field == "scenario.uncertainty.length_offset"
    doc = base()
    doc["plant"]["tip"] = "tool"
    with pytest.raises(ConfigError) as e:
        C.config_from_dict(doc)
    assert e.value.field == "plant.tip" and "planar model" in str(e.value)


def test_shipped_models_by_name():
    cfg = C.config_from_dict(chain_doc({"model": "puma560"}, 6))
    assert cfg.n_joints == 6 and C.build_plant(cfg).name == "puma560"
    # the Puma's own armature G^2 J_m is the default, rotor_inertia adds to it
    np.testing.assert_allclose(C.build_scenario(cfg).nominal.armature[1], 107.815**2 * 200e-6)


@pytest.mark.slow
def test_panda_toml_loads_with_four_laws_payload_and_friction():
    cfg = C.load_config(ROOT / "configs" / "panda.toml")
    assert cfg.n_joints == 7 and C.build_plant(cfg).name == "panda"
    assert [c["law"] for c in cfg.raw["controller"]] == ["gsmc", "smc", "robust", "ctc_pd"]
    u = C.build_scenario(cfg).uncertainty
    assert float(u.payload_mass) > 0 and float(np.min(u.viscous)) > 0
    assert float(np.min(u.stribeck)) > 0 and float(np.min(u.coulomb_asym)) > 0


PAPER_CONTROL = (
    'control = "continuous"  # the law is evaluated at every RK4 stage, as in a continuous model.\n'
)


@pytest.mark.parametrize(
    "lines, field, needle",
    [
        ('control = "held"\ncontrol_period = 0.004\ncontrol_delay = 2\n', None, None),
        ("control_period = 0.004\n", "simulation.control", 'control = "held"'),
        ('control = "held"\ncontrol_delay = 1\n', None, None),
        ('control = "held"\ncontrol_period = 0.0025\n', "simulation.control_period", "multiple"),
        ('control = "held"\ncontrol_delay = -1\n', "simulation.control_delay", ">= 0"),
    ],
)
def test_control_period_and_delay_are_read_into_the_sim(lines, field, needle, tmp_path):
    text = (Path(__file__).parents[1] / "configs" / "paper.toml").read_text()
    assert PAPER_CONTROL in text
    path = tmp_path / "c.toml"
    path.write_text(text.replace(PAPER_CONTROL, lines))
    if field is None:
        control = C.load_config(path).simulation.control
        want = tomllib.loads("[s]\n" + lines)["s"]
        period = round(want.get("control_period", 0.001) / 0.001)
        assert control == J.Control("held", period=period, delay=want.get("control_delay", 0))
        return
    with pytest.raises(ConfigError) as err:
        C.load_config(path)
    assert err.value.field == field and needle in str(err.value)


def test_the_solver_is_read_into_the_sim_and_a_wrong_one_refused():
    cfg = base()
    cfg["simulation"] = {"solver": "rk4-loop"}
    assert C.config_from_dict(cfg).simulation.solver == J.Solver("rk4-loop")
    cfg["simulation"]["solver"] = "rk45"
    with pytest.raises(ConfigError) as err:
        C.config_from_dict(cfg)
    assert err.value.field == "simulation.solver" and "rk4-loop" in str(err.value)
