"""Monte-Carlo: chunked == one vmap, sharded == one device, bad samples reported,
and the command's resume, determinism and refusals. Short horizons, few samples."""

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest
from helpers import looped_stages_text

import jgsmc as J
from jgsmc import config as C
from jgsmc import montecarlo as mc
from jgsmc.app.cli import main
from jgsmc.app.runs import partial_path
from jgsmc.config.distributions import parse_distributions

ROOT = Path(__file__).resolve().parents[1]
# B, STEPS and save_every match the command's chunks below, so the compiled GSMC
# program is shared between the API tests and the command tests.
DT, STEPS, B = 1e-3, 200, 4
# A small hard model: offsets, payload, friction and measurement noise all sampled.
DISTS = {
    "mass_offset": {"dist": "uniform", "low": -0.3, "high": 0.3},
    "payload": {"dist": "uniform", "low": 0.0, "high": 0.5},
    "viscous": {"dist": "uniform", "low": 0.0, "high": 0.5},
    "noise_q": {"dist": "fixed", "value": 1e-3},
    "dist_phase": {"dist": "uniform", "low": 0.0, "high": 6.28},
}


@pytest.fixture(scope="module")
def gsmc(tmp_path_factory):
    """The config's scenario and GSMC (config-built leaves are not weakly typed like
    paper_scenario's, so they hit the command's compiled program)."""
    cfg = C.load_config(_config(tmp_path_factory.mktemp("cfg")))
    return C.build_scenario(cfg), C.build_controllers(cfg)[0]


def _evaluate(gsmc, scn, **options):
    spec = gsmc[1]
    res = mc.simulate(
        J.TWO_LINK,
        spec.controller,
        spec.gains,
        scn,
        J.Sim(
            dt=DT,
            steps=STEPS,
            t_window=0.1,
            save=J.SaveAt(50),
            control=J.Control(measurement_noise=True),
        ),
        **options,
    )
    return res.metrics


def _max_rel_diff(a, b) -> float:
    worst = 0.0
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x, float), np.asarray(y, float)
        same_nan = np.isnan(x) & np.isnan(y)
        d = np.abs(x - y) / np.maximum(1.0, np.abs(y))
        worst = max(worst, float(np.max(np.where(same_nan, 0.0, d))))
    return worst


@pytest.fixture(scope="module")
def batch(gsmc):
    return parse_distributions(DISTS, gsmc[0]).sample(jax.random.key(0), B)


@pytest.fixture(scope="module")
def metrics(gsmc, batch):
    return jax.device_get(_evaluate(gsmc, batch))


@pytest.mark.slow
def test_chunked_inside_a_user_jit_equals_one_vmap(gsmc, batch, metrics):
    # 4 samples in chunks of 2 (lax.map over vmapped chunks), inside the user's jit.
    chunked = jax.jit(lambda s: _evaluate(gsmc, s, chunk_size=2))(batch)
    assert _max_rel_diff(chunked, metrics) <= 1e-12
    assert np.ptp(metrics.rms[:, 0]) > 0  # the samples do differ


@pytest.mark.slow
def test_sampling_and_evaluating_inside_a_user_jit_equals_the_eager_study(gsmc, metrics):
    sampler, spec = parse_distributions(DISTS, gsmc[0]), gsmc[1]

    @jax.jit
    def study(key):
        return mc.sample_and_evaluate(
            J.TWO_LINK,
            spec.controller,
            spec.gains,
            sampler,
            key,
            B,
            J.Sim(dt=DT, steps=STEPS, t_window=0.1, control=J.Control(measurement_noise=True)),
        )

    assert _max_rel_diff(study(jax.random.key(0)), metrics) <= 1e-12


@pytest.mark.slow
def test_same_samples_give_identical_metrics(gsmc, batch, metrics):
    again = jax.device_get(_evaluate(gsmc, batch))
    for x, y in zip(again, metrics, strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.slow
def test_a_diverging_sample_is_counted_listed_and_never_averaged_in(gsmc, batch, metrics):
    u = batch.uncertainty
    broken = batch._replace(uncertainty=u._replace(dist_amp=u.dist_amp.at[2].set(1e9)))
    m = jax.device_get(_evaluate(gsmc, broken))
    cols = mc.metric_columns(m)
    params = {"dist_amp": np.asarray(broken.uncertainty.dist_amp)}
    s = mc.summarize(cols, params, tolerances=[("max_window", 0.2)])
    assert (s["bad"], s["good"]) == (1, B - 1)
    assert s["bad_samples"][0]["sample"] == 2
    assert s["bad_samples"][0]["params"]["dist_amp"] == [1e9, 1e9]
    others = np.delete(np.asarray(metrics.rms[:, 0]), 2)  # the other samples are unchanged
    assert s["metrics"]["rms_j1"]["mean"] == pytest.approx(others.mean(), rel=1e-12)
    assert s["metrics"]["rms_j1"]["n"] == B - 1
    assert s["tolerances"][0]["bad"] == 1  # counted as beyond the tolerance, not dropped


SHARDED = textwrap.dedent("""
    import os, sys
    os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=4"
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    import jgsmc as J
    from jgsmc import montecarlo as mc
    from jgsmc.config.distributions import parse_distributions
    assert len(jax.devices()) == 4
    dists = {"mass_offset": {"dist": "uniform", "low": -0.3, "high": 0.3},
             "noise_q": {"dist": "fixed", "value": 1e-3}}
    scn = parse_distributions(dists, J.paper_scenario()).sample(jax.random.key(0), 6)
    run = lambda devices: jax.device_get(mc.evaluate(
        J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), scn,
        J.Sim(1e-3, 200, control=J.Control(measurement_noise=True)), devices=devices))
    one, four = run(jax.devices()[:1]), run(None)  # 6 samples: padded to 8 on 4 devices
    worst = 0.0
    for a, b in zip(one, four):
        a, b = np.asarray(a, float), np.asarray(b, float)
        d = np.where(np.isnan(a) & np.isnan(b), 0.0, np.abs(a - b) / np.maximum(1, np.abs(a)))
        worst = max(worst, float(d.max()))
    print("shape", np.shape(four.rms), "max_rel_diff", worst)
""")


@pytest.mark.slow
def test_sharded_over_4_host_devices_equals_one_device():
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", SHARDED, str(ROOT)],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    words = out.stdout.split()
    assert words[words.index("shape") + 1 : words.index("max_rel_diff")] == ["(6,", "2)"]
    assert float(words[-1]) <= 1e-12


# ---------------------------------------------------------------------------
# The command


def _config(tmp_path: Path, dists=None, **montecarlo) -> Path:
    """configs/montecarlo-hard.toml cut to 0.2 s, GSMC and SMC, 10 samples in chunks of 4."""
    text = (ROOT / "configs" / "montecarlo-hard.toml").read_text()
    head = text.partition("[montecarlo]")[0].replace("horizon = 10.0", "horizon = 0.2")
    head = head.replace("t_window = 5.0", "t_window = 0.1")
    head = "[[controller]]".join(head.split("[[controller]]")[:3])  # GSMC, SMC: two compiles
    head = looped_stages_text(head)
    options = {"samples": 10, "seed": 3, "chunk_size": 4, "save_every": 50, **montecarlo}
    lines = [f"{k} = {json.dumps(v)}" for k, v in options.items()]
    dists = [
        f"{k} = {{ {', '.join(f'{a} = {json.dumps(b)}' for a, b in v.items())} }}"
        for k, v in (DISTS if dists is None else dists).items()
    ]
    path = tmp_path / "mc.toml"
    path.write_text(
        head
        + "[montecarlo]\n"
        + "\n".join(lines)
        + "\n\n[montecarlo.distributions]\n"
        + "\n".join(dists)
        + "\n"
    )
    return path


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("mc")
    out = tmp / "full"
    assert main(["montecarlo", str(_config(tmp)), "--out", str(out)]) == 0
    return out


@pytest.mark.slow
def test_study_writes_every_result_for_every_controller(uninterrupted):
    out = uninterrupted
    for name in (
        "manifest.json",
        "config.resolved.toml",
        "samples.npz",
        "metrics.csv",
        "summary.json",
        "summary.md",
        "bands.png",
        "ecdf.png",
    ):
        assert (out / name).stat().st_size > 0, name
    rows = (out / "metrics.csv").read_text().splitlines()
    assert len(rows) == 1 + 10 * 2 and rows[0].startswith("sample,controller,bad,rms_j1")
    summary = json.loads((out / "summary.json").read_text())
    assert list(summary["controllers"]) == ["GSMC", "SMC"]
    gsmc = summary["controllers"]["GSMC"]
    assert gsmc["samples"] == 10 and gsmc["metrics"]["max_window_j1"]["n"] == gsmc["good"]
    assert set(gsmc["metrics"]["effort"]["worst_params"]) == set(DISTS)
    assert 0.0 <= summary["paired"]["effort"]["GSMC vs SMC"] <= 1.0
    with np.load(out / "samples.npz") as z:
        assert z["uncertainty.payload"].shape == (10,) and z["key"].shape == (10, 2)


@pytest.mark.slow
def test_resume_after_an_interruption_equals_an_uninterrupted_run(uninterrupted, tmp_path):
    cfg, out = _config(tmp_path), tmp_path / "resumed"
    # Stop after 2 of the 6 chunks, as Ctrl-C would: exit 130, finished chunks kept.
    assert main(["montecarlo", str(cfg), "--out", str(out), "--max-chunks", "2"]) == 130
    # The finished chunks are kept in the staging folder; DIR appears only when complete.
    assert len(list((partial_path(out) / "chunks").glob("*.npz"))) == 2
    assert not out.exists()
    assert main(["montecarlo", "--out", str(out), "--resume"]) == 0  # config from the folder
    for name in ("metrics.csv", "summary.md"):
        assert (out / name).read_bytes() == (uninterrupted / name).read_bytes(), name
    a = json.loads((out / "summary.json").read_text())
    b = json.loads((uninterrupted / "summary.json").read_text())
    assert a["controllers"] == b["controllers"] and a["paired"] == b["paired"]


@pytest.mark.slow
def test_resume_refuses_a_folder_of_another_study(uninterrupted, tmp_path, capsys):
    cfg = _config(tmp_path, samples=12)
    assert main(["montecarlo", str(cfg), "--out", str(uninterrupted), "--resume"]) == 2
    assert "finished run" in capsys.readouterr().err


@pytest.mark.slow
def test_existing_results_are_refused_without_force(uninterrupted, tmp_path, capsys):
    assert main(["montecarlo", str(_config(tmp_path)), "--out", str(uninterrupted)]) == 2
    assert "--force" in capsys.readouterr().err


@pytest.mark.parametrize(
    "dists, field",
    [
        ({"mass_offset": {"dist": "normal", "std": 0.1}}, "montecarlo.distributions.mass_offset"),
        (
            {"payload": {"dist": "uniform", "low": 0.5, "high": 0.1}},
            "montecarlo.distributions.payload.low",
        ),
        ({"viscous": {"dist": "normal", "std": -1.0}}, "montecarlo.distributions.viscous.std"),
    ],
)
def test_bad_distribution_exits_2_before_anything_runs(tmp_path, capsys, dists, field):
    out = tmp_path / "never"
    assert main(["montecarlo", str(_config(tmp_path, dists)), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert field in err and len(err.splitlines()) == 1
    assert not out.exists()


def test_bad_montecarlo_options_exit_2(tmp_path, capsys):
    for options, field in [
        ({"samples": 0}, "montecarlo.samples"),
        ({"save_every": 7}, "montecarlo.save_every"),
        ({"headline": ["rmss"]}, "montecarlo.headline[0]"),
        ({"controllers": ["PID"]}, "montecarlo.controllers"),
    ]:
        assert (
            main(["montecarlo", str(_config(tmp_path, **options)), "--out", str(tmp_path / "x")])
            == 2
        )
        assert field in capsys.readouterr().err
