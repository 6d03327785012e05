"""A config's own law and arm (jgsmc.config.usercode): imported from next to the
config or sys.path, run by the commands, and every bad case refused in one line."""

from __future__ import annotations

import shutil
import textwrap
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import example

from jgsmc import config as C
from jgsmc.app import cli

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
CONFIG = EXAMPLES / "extending.toml"
ROOT_CONFIGS = EXAMPLES.parent / "configs"
STA = "super_twisting:SuperTwisting"
STA_GAINS = {"lam": [5.0, 10.0], "k1": [10.0, 20.0], "k2": [50.0, 200.0], "phi": 0.05}


def _doc(**sizes) -> dict:
    """The shipped example as a dict, its modules found by absolute paths."""
    with open(CONFIG, "rb") as f:
        doc = tomllib.load(f)
    doc["plant"]["path"] = str(EXAMPLES)
    doc["controller"][0]["path"] = str(EXAMPLES)
    return doc


def _write(tmp_path: Path, doc: dict) -> Path:
    path = tmp_path / "config.toml"
    path.write_text(C.to_toml(doc))
    return path


def _refused(tmp_path, capsys, doc, *needles):
    out = tmp_path / "out"
    assert cli.main(["simulate", str(_write(tmp_path, doc)), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err
    for needle in needles:
        assert needle in err, err
    assert not out.exists()


def test_modules_next_to_the_config_import(tmp_path):
    for name in ("extending.toml", "super_twisting.py", "two_link_arm.py"):
        shutil.copy(EXAMPLES / name, tmp_path / name)
    cfg = C.load_config(tmp_path / "extending.toml")
    assert cfg.raw["plant"]["path"] == str(tmp_path.resolve())
    specs = C.build_controllers(cfg)
    assert [s.label for s in specs] == ["STA", "GSMC"]
    assert type(specs[0].controller).__name__ == "SuperTwisting"
    assert specs[0].gains._fields == ("lam", "k1", "k2", "phi")
    assert C.build_plant(cfg).name == "my_two_link"
    # The written-back [[controller]] (tune's tuned.toml) names the same folder.
    assert C.controller_to_dict(specs[0])["path"] == str(tmp_path.resolve())


def test_a_module_on_sys_path_imports(tmp_path, monkeypatch):
    import sys

    monkeypatch.delitem(sys.modules, "super_twisting", raising=False)  # imported afresh
    monkeypatch.syspath_prepend(str(EXAMPLES))
    doc = _doc()
    doc["controller"][0]["path"] = str(tmp_path)  # nothing there: sys.path serves
    cfg = C.config_from_dict(doc, tmp_path / "config.toml")
    assert cfg.raw["controller"][0]["gains"] == STA_GAINS


def test_a_module_that_does_not_import_is_named(tmp_path, capsys):
    doc = _doc()
    doc["controller"][0]["law"] = "no_such_module:Law"
    _refused(tmp_path, capsys, doc, "controller[0].law", "module 'no_such_module' does not import")


def test_a_module_whose_import_fails_is_named(tmp_path, capsys):
    (tmp_path / "broken.py").write_text("raise RuntimeError('oops')\n")
    doc = _doc()
    doc["plant"]["model"], doc["plant"]["path"] = "broken:arm", str(tmp_path)
    _refused(tmp_path, capsys, doc, "plant.model", "module 'broken' does not import", "oops")


def test_a_missing_attribute_is_refused(tmp_path, capsys):
    doc = _doc()
    doc["controller"][0]["law"] = "super_twisting:Nope"
    _refused(tmp_path, capsys, doc, "controller[0].law", "has no attribute 'Nope'")


def test_a_class_that_is_not_a_controller_is_refused(tmp_path, capsys):
    doc = _doc()
    doc["controller"][0]["law"] = "super_twisting:SuperTwistingGains"
    _refused(tmp_path, capsys, doc, "controller[0].law", "not a controller class", "init")


@pytest.mark.parametrize(
    "gains, needles",
    [
        ({**STA_GAINS, "k3": 1.0}, ("gains.k3", "not a field of SuperTwistingGains")),
        ({k: v for k, v in STA_GAINS.items() if k != "k2"}, ("gains.k2", "missing")),
        ({**STA_GAINS, "lam": [5.0, 10.0, 1.0]}, ("gains.lam", "3 entries for 2 joints")),
    ],
)
def test_gains_that_do_not_match_the_fields_are_refused(tmp_path, capsys, gains, needles):
    doc = _doc()
    doc["controller"][0]["gains"] = gains
    _refused(tmp_path, capsys, doc, *needles)


def test_a_plant_whose_shapes_do_not_match_the_joints_is_refused(tmp_path, capsys):
    (tmp_path / "three_link.py").write_text(
        textwrap.dedent(
            """
            import jax.numpy as jnp
            from jgsmc import Plant, paper_arm
            from two_link_arm import ARM

            def arm():  # two-link functions, three links of parameters
                p = paper_arm()
                grow = lambda a: jnp.concatenate([a, a[:1]])
                p = p._replace(mass=grow(p.mass), length=grow(p.length), com=grow(p.com),
                               inertia=grow(p.inertia))
                return ARM, p
            """
        )
    )
    doc = _doc()
    doc["plant"]["model"], doc["plant"]["path"] = "three_link:arm", str(tmp_path)
    import sys

    sys.path.insert(0, str(EXAMPLES))
    try:
        _refused(tmp_path, capsys, doc, "plant.model", "mass_matrix gives (2, 2)", "3 joints")
    finally:
        sys.path.remove(str(EXAMPLES))


def test_a_factory_returning_something_else_is_refused(tmp_path, capsys):
    doc = _doc()
    doc["plant"]["model"] = "two_link_arm:mass_matrix"  # needs arguments: fails
    _refused(tmp_path, capsys, doc, "plant.model", "fails")
    doc["plant"]["model"] = "super_twisting:SuperTwisting"  # returns a law, not (Plant, params)
    _refused(tmp_path, capsys, doc, "plant.model", "not (Plant, ArmParams)")


def _tiny(tmp_path: Path) -> Path:
    doc = _doc()
    doc["simulation"].update(horizon=0.2, save_every=5, t_window=0.1)
    doc["montecarlo"].update(samples=4, chunk_size=4, save_every=10)
    doc["tuning"]["horizon"] = 0.2
    doc["tuning"]["loss"]["t_window"] = 0.1
    doc["tuning"]["optimizer"].update(steps=2)
    doc["tuning"]["data"].update(train_batch=2, test_batch=2)
    return _write(tmp_path, doc)


@pytest.mark.slow
def test_the_example_runs_through_simulate_montecarlo_and_tune(tmp_path):
    cfg = _tiny(tmp_path)
    for command in ("simulate", "montecarlo", "tune"):
        out = tmp_path / command
        assert cli.main([command, str(cfg), "--out", str(out)]) == 0, command
        assert (out / "manifest.json").is_file()
    import csv

    with open(tmp_path / "simulate" / "metrics.csv") as f:
        sta = next(r for r in csv.DictReader(f) if r["name"] == "STA")
    assert sta["law"] == STA and sta["diverged"] == "False"
    assert all(np.isfinite(float(sta[k])) for k in ("rms_window_j1", "rms_window_j2", "effort"))
    tuned = C.load_config(tmp_path / "tune" / "config.tuned.toml")  # it loads back
    assert [c["law"] for c in tuned.raw["controller"]] == [STA, STA]
    # The tune run's tuned law exports (a stateful user law: s is its integral v).
    from jgsmc import exported

    artifact = tmp_path / "sta.jgsmc"
    assert cli.main(["export", str(tmp_path / "tune"), "--out", str(artifact)]) == 0
    header, f = exported.load(artifact.read_bytes())
    assert (header["controller"], header["law"], header["m"]) == ("STA tuned", STA, 2)
    q = jnp.array([0.1, -0.2])
    tau, dv = f["controller"](0.0, q, jnp.zeros(2), f["init"](q, jnp.zeros(2)))
    assert tau.shape == dv.shape == (2,) and bool(jnp.all(jnp.isfinite(tau)))


@pytest.mark.slow
def test_the_example_laws_gradient_matches_finite_differences():
    import jgsmc as J

    sta, ARM = example("super_twisting"), example("two_link_arm").ARM
    SuperTwisting, SuperTwistingGains = sta.SuperTwisting, sta.SuperTwistingGains
    law, scn = SuperTwisting(plant=ARM), J.paper_scenario()
    sim = J.Sim(dt=2e-3, steps=100, t_window=0.0, save=J.SaveAt(None))
    gains = SuperTwistingGains(**{k: jnp.asarray(v) for k, v in STA_GAINS.items()})

    def loss(g):
        m = J.rollout(ARM, law, g, scn, sim).metrics
        return m.ise.sum() + 1e-5 * m.effort

    grad = jax.grad(loss)(gains)
    for name in ("lam", "k1", "k2", "phi"):
        base = np.asarray(getattr(gains, name), dtype=float)
        for i in np.ndindex(base.shape):
            h = 1e-5 * max(abs(base[i]), 1.0)

            def at(x, name=name, i=i, base=base):
                v = base.copy()
                v[i] = x
                return float(loss(gains._replace(**{name: jnp.asarray(v)})))

            fd = (at(base[i] + h) - at(base[i] - h)) / (2 * h)
            g = float(np.asarray(getattr(grad, name))[i])
            assert abs(g - fd) <= 1e-5 * max(abs(fd), 1e-3), (name, i, g, fd)


@pytest.mark.slow
def test_a_chain_factory_is_a_3d_arm(tmp_path):
    (tmp_path / "my_chain.py").write_text(
        "from jgsmc.plants import library\n\n\ndef arm():\n    return library.panda()\n"
    )
    with open(ROOT_CONFIGS / "panda.toml", "rb") as f:
        doc = tomllib.load(f)
    shipped = C.config_from_dict(doc)
    doc["plant"]["model"] = "my_chain:arm"
    ours = C.config_from_dict(doc, tmp_path / "config.toml")
    assert ours.is_chain and ours.n_joints == shipped.n_joints == 7
    assert ours.raw["plant"]["armature"] == shipped.raw["plant"]["armature"]
    assert C.build_plant(ours).model == C.build_plant(shipped).model
    # The written-back config loads back as the same chain.
    again = C.config_from_dict(tomllib.loads(C.to_toml(ours.raw)), None)
    assert again.raw["plant"] == ours.raw["plant"]
