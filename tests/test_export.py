"""``jgsmc export``: the compiled controller reloads in a process without jgsmc and
gives jgsmc's torques; bad files and existing outputs are refused in one line."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import flatbuffers  # noqa: F401 - jax.export's serialization needs it
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgsmc as J
from jgsmc import exported
from jgsmc.app import cli
from jgsmc.controllers.gsmc import GSMCState

ROOT = Path(__file__).resolve().parents[1]
PAPER = ROOT / "configs" / "paper.toml"

# Loads the file with jgsmc/exported.py run as a script (jgsmc is not importable:
# PYTHONPATH is cleared) and evaluates the recorded states.
FRESH = textwrap.dedent(
    """
    import runpy, sys
    import jax
    import numpy as np
    jax.config.update("jax_enable_x64", True)
    load = runpy.run_path(sys.argv[1])["load"]
    header, f = load(open(sys.argv[2], "rb").read())
    d = np.load(sys.argv[3])
    rows = zip(d["t"], d["q"], d["dq"], d["s"])
    taus, ds = zip(*(f["controller"](t, q, dq, s) for t, q, dq, s in rows))
    s0 = f["init"](d["q"][0], d["dq"][0])
    assert not any(m == "jgsmc" or m.startswith("jgsmc.") for m in sys.modules)
    np.savez(sys.argv[4], tau=np.stack(taus), ds=np.stack(ds), s0=s0, n=header["n"])
    """
)


@pytest.fixture(scope="module")
def artifact(tmp_path_factory):
    out = tmp_path_factory.mktemp("export") / "gsmc.jgsmc"
    assert cli.main(["export", str(PAPER), "--out", str(out)]) == 0
    return out


def _recorded_states(k: int = 100):
    """100 states of the paper's loop: t, q, dq from a rollout and the auxiliary arm
    near them (q_a, dq_a drift from q, dq as the law integrates its own state)."""
    scn = J.paper_scenario()
    r = J.rollout(
        J.TWO_LINK,
        J.GSMC(),
        J.paper_gsmc_gains(),
        scn,
        J.Sim(dt=1e-3, steps=2000, save=J.SaveAt(20)),
    )
    t, q, dq = (np.asarray(a)[:k] for a in (r.traj.t, r.traj.q, r.traj.dq))
    wiggle = 0.01 * np.sin(np.arange(k))[:, None]
    return t, q, dq, np.concatenate([q + wiggle, dq - wiggle], axis=1)


@pytest.mark.slow
def test_a_fresh_process_without_jgsmc_gives_the_same_torques(artifact, tmp_path):
    t, q, dq, s = _recorded_states()
    np.savez(tmp_path / "states.npz", t=t, q=q, dq=dq, s=s)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    args = [ROOT / "jgsmc" / "exported.py", artifact, tmp_path / "states.npz", tmp_path / "o.npz"]
    done = subprocess.run(
        [sys.executable, "-c", FRESH, *map(str, args)], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr
    got = np.load(tmp_path / "o.npz")
    law, gains, scn = J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario()

    @jax.jit
    def ours(t, q, dq, s):
        out = law.output(gains, GSMCState(s[:2], s[2:]), t, q, dq, scn.reference(t), scn.nominal)
        return out.tau, jnp.concatenate(out.dstate)

    for i in range(len(t)):
        tau, ds = ours(t[i], q[i], dq[i], s[i])
        np.testing.assert_allclose(got["tau"][i], tau, rtol=1e-15, atol=1e-15)
        np.testing.assert_allclose(got["ds"][i], ds, rtol=1e-15, atol=1e-15)
    assert np.max(np.abs(got["tau"])) > 1.0  # real torques
    np.testing.assert_array_equal(got["s0"], np.concatenate([q[0], dq[0]]))  # eps(0) = 0


def test_the_header_says_shapes_dtype_and_version(artifact):
    header, _ = exported.read_header(artifact.read_bytes())
    assert (header["n"], header["m"], header["dtype"]) == (2, 4, "float64")
    assert header["format"] == exported.FORMAT and header["platform"] == jax.default_backend()
    assert header["functions"]["controller"]["args"] == [[], [2], [2], [4]]
    assert header["law"] == "gsmc"


def test_a_wrong_file_and_another_platforms_file_are_refused(artifact, tmp_path):
    wrong = tmp_path / "wrong.bin"
    wrong.write_bytes(b"not an export")
    with pytest.raises(ValueError, match="^not a jgsmc export file"):
        exported.load(wrong.read_bytes())
    data = artifact.read_bytes()
    header, body = exported.read_header(data)
    blobs = {
        name: data[body + spec["offset"] : body + spec["offset"] + spec["size"]]
        for name, spec in header["functions"].items()
    }
    other = tmp_path / "tpu.jgsmc"
    other.write_bytes(exported.write({**header, "platform": "tpu"}, blobs))
    with pytest.raises(
        ValueError, match=f"^compiled for tpu, this process runs on {jax.default_backend()}$"
    ):
        exported.load(other.read_bytes())
    newer = tmp_path / "newer.jgsmc"
    newer.write_bytes(data.replace(b'"format": 1', b'"format": 9', 1))
    with pytest.raises(ValueError, match="format 9"):
        exported.load(newer.read_bytes())


def test_an_existing_file_is_kept_without_force(artifact, tmp_path, capsys):
    out = tmp_path / "kept.jgsmc"
    out.write_bytes(b"mine")
    assert cli.main(["export", str(PAPER), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--force" in err
    assert out.read_bytes() == b"mine"
    assert cli.main(["export", str(tmp_path), "--out", str(tmp_path / "x")]) == 2
    assert "not a jgsmc run folder" in capsys.readouterr().err
    assert not (tmp_path / "x").exists()
