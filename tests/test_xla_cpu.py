"""jgsmc.xla_cpu: XLA:CPU's fused while loops change how a rollout runs, not what it computes.

The option is read once per process, so the programs run in two fresh processes,
one on XLA's default thunks and one with the loops hoisted, and their results
are compared; the optimised HLO shows whether the loop was hoisted at all.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jgsmc import xla_cpu
from jgsmc.config import xla_loops
from jgsmc.config.errors import ConfigError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"

PROGRAM = r"""
import json, sys
import jax, jax.numpy as jnp, numpy as np
jax.config.update("jax_enable_x64", True)
import jgsmc as J
from jgsmc import montecarlo

scn, gains = J.paper_scenario(), J.paper_gsmc_gains()
sim = J.Sim(dt=1e-3, steps=400, save=J.SaveAt(20))
one = jax.jit(lambda g, s: J.rollout(J.TWO_LINK, J.GSMC(), g, s, sim))
hlo = one.lower(gains, scn).compile().as_text()
r = one(gains, scn)
batch = jax.tree.map(lambda a: jnp.stack([a, 1.1 * a, 0.9 * a]), scn)
mc = montecarlo.simulate(J.TWO_LINK, J.GSMC(), gains, batch, J.Sim(dt=1e-3, steps=400))
def loss(g):
    m = J.rollout(J.TWO_LINK, J.GSMC(), g, scn, J.Sim(dt=1e-3, steps=300, save=J.SaveAt(None)))
    return jnp.sum(m.metrics.ise)
grad = jax.jit(jax.grad(loss))(gains)
out = {
    "hoisted": "xla_cpu_small_call" in hlo,
    "q": np.asarray(r.traj.q).tolist(),
    "ise": np.asarray(mc.metrics.ise).tolist(),
    "grad": [np.asarray(x).tolist() for x in jax.tree.leaves(grad)],
}
print("RESULT " + json.dumps(out))
"""


def _run(xla_flags: str) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    env |= {"XLA_FLAGS": xla_flags, "JAX_PLATFORMS": "cpu"}
    out = subprocess.run(
        [sys.executable, "-c", PROGRAM], env=env, capture_output=True, text=True, timeout=600
    )
    assert out.returncode == 0, out.stderr[-2000:]
    line = next(ln for ln in out.stdout.splitlines() if ln.startswith("RESULT "))
    return json.loads(line.removeprefix("RESULT "))


@pytest.mark.slow
def test_fused_loops_give_the_same_rollout_study_and_gradient_as_thunks():
    thunks, fused = _run(""), _run(xla_cpu.fused_loops_flag())
    assert not thunks["hoisted"] and fused["hoisted"]  # the option took effect, and only there
    q0, q1 = np.asarray(thunks["q"]), np.asarray(fused["q"])
    assert q0.shape == q1.shape and np.ptp(q0) > 0.1  # a moving arm, not a trivial one
    np.testing.assert_allclose(q1, q0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fused["ise"], thunks["ise"], rtol=1e-12)
    for g0, g1 in zip(thunks["grad"], fused["grad"], strict=True):
        np.testing.assert_allclose(g1, g0, rtol=1e-10, atol=1e-14)


def test_the_flag_is_added_beside_other_options_and_an_explicit_one_is_kept():
    flag = xla_cpu.fused_loops_flag(5000)
    assert xla_cpu.chosen_threshold(flag) == 5000
    assert xla_cpu.with_fused_loops("", 5000) == flag
    both = xla_cpu.with_fused_loops("--xla_force_host_platform_device_count=2", 7)
    assert both.split()[0] == "--xla_force_host_platform_device_count=2"
    assert xla_cpu.chosen_threshold(both) == 7
    merged = xla_cpu.with_fused_loops("--xla_backend_extra_options=a=1", 9, None)
    assert merged == f"--xla_backend_extra_options=a=1,{xla_cpu.OPTION}=9"
    assert both.split()[2] == f"{xla_cpu.WIDTH}{xla_cpu.VECTOR_WIDTH}"  # 512-bit vectors asked
    own_width = xla_cpu.with_fused_loops(f"{xla_cpu.WIDTH}128", 9).split()
    assert f"{xla_cpu.WIDTH}128" in own_width and len(own_width) == 2  # the caller's width stays
    assert xla_cpu.WIDTH not in xla_cpu.fused_loops_flag(9, None)
    mine = f"--xla_backend_extra_options={xla_cpu.OPTION}=0"
    assert xla_cpu.with_fused_loops(mine, 10**9) == mine  # an explicit 0 stays 0
    assert xla_cpu.chosen_threshold("--xla_cpu_enable_fast_math=false") is None


@pytest.mark.parametrize("bad", [-1, 1.5, True, "9"])
def test_a_threshold_that_is_not_a_byte_count_is_refused(bad):
    with pytest.raises(ValueError, match="threshold"):
        xla_cpu.fused_loops_flag(bad)
    with pytest.raises(ValueError, match="vector_width"):
        xla_cpu.with_fused_loops("", 9, 32 if bad == -1 else bad)


def test_enabling_after_jax_started_says_how_instead(monkeypatch):
    import jax.numpy as jnp

    jnp.zeros(1).block_until_ready()  # this process's backend is up
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv(xla_cpu.ENV, raising=False)
    with pytest.raises(RuntimeError, match="XLA_FLAGS="):
        xla_cpu.enable_fused_loops()
    assert xla_loops.apply("simulate", None) == "fused"  # a started process keeps its own
    assert "XLA_FLAGS" not in os.environ


def test_the_command_fuses_loops_except_where_it_differentiates_a_3d_chain(monkeypatch, tmp_path):
    monkeypatch.delenv(xla_cpu.ENV, raising=False)
    assert xla_loops.choose("tune", CONFIGS / "tune.toml") == "fused"
    assert xla_loops.choose("compare", CONFIGS / "tune-4link.toml") == "fused"
    assert xla_loops.choose("tune", CONFIGS / "panda-tune.toml") == "thunks"
    assert xla_loops.choose("montecarlo", CONFIGS / "panda-montecarlo.toml") == "fused"
    assert xla_loops.choose("simulate", None) == "fused"
    own = tmp_path / "own.toml"
    own.write_text('[simulation]\nxla_loops = "thunks"\n')
    assert xla_loops.choose("simulate", own) == "thunks"
    monkeypatch.setenv(xla_cpu.ENV, "fused")
    assert xla_loops.choose("tune", CONFIGS / "panda-tune.toml") == "fused"
    monkeypatch.setenv(xla_cpu.ENV, "fast")
    with pytest.raises(ConfigError, match="use 'fused' or 'thunks'"):
        xla_loops.choose("simulate", None)


def test_fused_loops_ask_for_wide_vectors_except_for_unrolled_gradients_of_bigger_arms(tmp_path):
    wide = xla_cpu.VECTOR_WIDTH
    unrolled = tmp_path / "unrolled.toml"
    unrolled.write_text('[plant]\nmodel = "planar"\nmass = [1.0, 1.0, 1.0, 1.0]\n')
    assert xla_loops.vector_width("tune", CONFIGS / "tune.toml") == wide
    assert xla_loops.vector_width("compare", unrolled) is None
    assert xla_loops.vector_width("montecarlo", unrolled) == wide
    # tune-4link.toml loops over the RK4 stages: its gradient is faster wide too.
    assert xla_loops.vector_width("compare", CONFIGS / "tune-4link.toml") == wide
    # A 3-D chain's looped stages were not measured so: it keeps XLA's width.
    assert xla_loops.vector_width("pareto", CONFIGS / "panda-tune.toml") is None
    assert xla_loops.vector_width("simulate", None) == wide


def test_host_devices_are_added_once_and_a_count_of_one_changes_nothing(monkeypatch):
    monkeypatch.setattr(
        "jax._src.xla_bridge.backends_are_initialized", lambda: False
    )  # as in a fresh process
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_fast_math=false")
    assert xla_cpu.enable_host_devices(3)
    assert os.environ["XLA_FLAGS"].split() == [
        "--xla_cpu_enable_fast_math=false",
        f"{xla_cpu.DEVICES}3",
    ]
    assert not xla_cpu.enable_host_devices(5)  # the first setting stays
    monkeypatch.delenv("XLA_FLAGS")
    assert not xla_cpu.enable_host_devices(1) and "XLA_FLAGS" not in os.environ
    with pytest.raises(ValueError, match="count"):
        xla_cpu.enable_host_devices(0)
    assert xla_cpu.usable_cores() >= 1


@pytest.mark.slow
def test_a_fresh_command_process_sets_the_flag_and_a_bad_choice_is_one_line(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", xla_cpu.ENV)}
    code = "import os; from jgsmc.config import xla_loops; xla_loops.apply('simulate', None); "
    code += "print(os.environ['XLA_FLAGS'])"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert xla_cpu.chosen_threshold(out.stdout.strip()) == xla_cpu.THRESHOLD
    assert f"{xla_cpu.WIDTH}{xla_cpu.VECTOR_WIDTH}" in out.stdout
    assert xla_cpu.DEVICES not in out.stdout  # only montecarlo splits the CPU
    mc = code.replace("'simulate'", "'montecarlo'")
    out = subprocess.run([sys.executable, "-c", mc], env=env, capture_output=True, text=True)
    cores = xla_cpu.usable_cores()
    assert (f"{xla_cpu.DEVICES}{cores}" in out.stdout) == (cores > 1), out.stderr
    bad = tmp_path / "bad.toml"
    bad.write_text(
        (CONFIGS / "paper.toml")
        .read_text()
        .replace("[simulation]\n", '[simulation]\nxla_loops = "fast"\n', 1)
    )
    for extra, cmd in (({xla_cpu.ENV: "fast"}, ["simulate"]), ({}, ["simulate", str(bad)])):
        r = subprocess.run(
            [sys.executable, "-m", "jgsmc", *cmd, "--out", str(tmp_path / "run")],
            env=env | extra,
            capture_output=True,
            text=True,
        )
        assert r.returncode == 2 and r.stdout == "", (r.stdout, r.stderr)
        (line,) = r.stderr.strip().splitlines()
        assert "xla_loops" in line.lower() and "fused" in line, line
    assert not (tmp_path / "run").exists()
