"""`jgsmc simulate` end to end on a 0.5 s version of configs/paper.toml: the files it
writes, its numbers (those of a direct rollout), and how it refuses bad input."""

from __future__ import annotations

import csv
import json
import math
import os
import re
import subprocess
import sys
import tomllib
import types
from pathlib import Path

import numpy as np
import pytest

import jgsmc
from jgsmc import config as C
from jgsmc.app import cli, simulate

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "configs" / "paper.toml").read_text()
FILES = [
    "manifest.json",
    "metrics.json",
    "metrics.csv",
    "metrics.md",
    "config.resolved.toml",
    "trajectories.npz",
    "overview.png",
] + [
    f"fig{k}_{kind}_joint{j}.png"
    for k, kind, j in [
        (1, "tracking", 1),
        (2, "tracking", 2),
        (3, "error", 1),
        (4, "error", 2),
        (5, "torque", 1),
        (6, "torque", 2),
    ]
]


def short_paper(controllers: int) -> str:
    """paper.toml over 0.5 s (window from 0.25 s) with its first ``controllers`` laws."""
    text = PAPER.replace("horizon = 10.0", "horizon = 0.5").replace(
        "t_window = 5.0", "t_window = 0.25"
    )
    assert "horizon = 0.5" in text and "t_window = 0.25" in text
    head, *tables = text.split("[[controller]]")
    return "[[controller]]".join([head, *tables[:controllers]])


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """One in-process run of GSMC and SMC, shared by the tests that read its files."""
    tmp = tmp_path_factory.mktemp("cli")
    cfg = write(tmp / "short.toml", short_paper(2))
    out = tmp / "run"
    assert cli.main(["simulate", str(cfg), "--out", str(out)]) == 0
    return cfg, out


@pytest.mark.slow
def test_simulate_writes_every_file(run):
    _, out = run
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)


def direct_rollout(controller, gains):
    return jgsmc.rollout(
        jgsmc.TWO_LINK,
        controller,
        gains,
        jgsmc.paper_scenario(),
        jgsmc.Sim(dt=0.001, steps=500, t_window=0.25, save=jgsmc.SaveAt(10)),
    )


@pytest.mark.slow
def test_metrics_equal_a_direct_rollout(run):
    cfg, out = run
    doc = json.loads((out / "metrics.json").read_text())
    assert list(doc["controllers"]) == ["GSMC", "SMC"]
    # GSMC from the kernels' own paper constructors, independent of jgsmc.config
    # (their weakly typed scalars cost one more compile); SMC from the config builders.
    gsmc = direct_rollout(jgsmc.GSMC(smoothing="sat"), jgsmc.paper_gsmc_gains())
    c = C.load_config(cfg)
    smc = C.build_controllers(c)[1]
    smc_result = jgsmc.rollout(
        C.build_plant(c),
        smc.controller,
        smc.gains,
        C.build_scenario(c),
        jgsmc.Sim(dt=0.001, steps=500, t_window=0.25, save=jgsmc.SaveAt(10)),
    )
    for name, result in {"GSMC": gsmc, "SMC": smc_result}.items():
        got = doc["controllers"][name]
        assert got["diverged"] is False and got["diverged_time"] is None
        for field, value in result.metrics._asdict().items():
            if field == "diverged":
                continue
            value = np.asarray(value, dtype=float)
            if np.all(np.isnan(value)):  # laws without GSMC's surface: NaN, written as null
                assert got[field] is None, field
                continue
            np.testing.assert_allclose(got[field], value, rtol=1e-12, atol=0, err_msg=field)
            assert np.all(np.isfinite(got[field])), field


@pytest.mark.slow
def test_csv_has_one_row_per_controller_and_column_per_joint(run):
    _, out = run
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    doc = json.loads((out / "metrics.json").read_text())["controllers"]
    assert [r["name"] for r in rows] == ["GSMC", "SMC"]
    for r in rows:
        assert float(r["rms_window_j1"]) == doc[r["name"]]["rms_window"][0]
        assert float(r["peak_tau_j2"]) == doc[r["name"]]["peak_tau"][1]
        assert float(r["effort"]) == doc[r["name"]]["effort"]


@pytest.mark.slow
def test_resolved_config_and_trajectories(run):
    cfg, out = run
    resolved = C.config_from_dict(tomllib.loads((out / "config.resolved.toml").read_text()))
    assert resolved.raw == C.load_config(cfg).raw
    with np.load(out / "trajectories.npz") as z:
        assert list(z["names"]) == ["GSMC", "SMC"]
        assert z["t"].shape == (51,) and z["q"].shape == (2, 51, 2) and z["q_ref"].shape == (51, 2)
        np.testing.assert_allclose(np.rad2deg(z["e"][0, 0]), [-10.0, 10.0], rtol=1e-12)


def snapshot(folder: Path) -> dict:
    return {p.name: (p.stat().st_mtime_ns, p.read_bytes()) for p in folder.iterdir()}


@pytest.mark.slow
def test_existing_out_is_refused_and_untouched(run, capsys):
    cfg, out = run
    before = snapshot(out)
    assert cli.main(["simulate", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--force" in err and "Traceback" not in err
    assert snapshot(out) == before


@pytest.mark.slow
def test_force_replaces_the_run_and_prints_the_table(run, capsys):
    cfg, out = run
    before = snapshot(out)
    assert cli.main(["simulate", str(cfg), "--out", str(out), "--force"]) == 0
    text = capsys.readouterr().out
    assert re.search(r"^GSMC +1 ", text, re.MULTILINE) and re.search(r"^SMC +1 ", text, re.M)
    assert f"results in {out}" in text
    after = snapshot(out)
    assert set(after) == set(before)
    assert all(after[k][0] != before[k][0] for k in after)
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no staging left


def test_bad_config_exits_2_with_one_line_and_writes_nothing(tmp_path, capsys):
    bad = write(tmp_path / "bad.toml", short_paper(1).replace("zeta = 0.5", "zeta = -0.5"))
    out = tmp_path / "out"
    assert cli.main(["simulate", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "controller[0].gains.zeta" in err and "Traceback" not in err
    assert not out.exists()


def test_missing_config_exits_2(tmp_path, capsys):
    assert cli.main(["simulate", str(tmp_path / "nope.toml"), "--out", str(tmp_path / "o")]) == 2
    assert "no such file" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("argv", [[], ["simulate", "--bogus"], ["nosuchcommand"]])
def test_usage_errors_exit_2(argv, capsys):
    assert cli.main(argv) == 2
    assert "Traceback" not in capsys.readouterr().err


def test_version(capsys):
    assert cli.main(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"jgsmc {jgsmc.__version__}"


@pytest.mark.parametrize("command", sorted(cli.COMMANDS))
def test_every_command_explains_its_options_and_exit_codes(command, capsys):
    assert cli.main([command, "--help"]) == 0
    out = capsys.readouterr().out
    assert f"usage: jgsmc {command}" in out and "130" in out and "bad input" in out


def test_top_level_help_lists_commands_and_exit_codes(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(name in out for name in cli.COMMANDS) and "exit status" in out


def test_plugin_gets_its_arguments_lazily(monkeypatch):
    fake = types.ModuleType("fake_montecarlo_cli")
    fake.add_arguments = lambda p: p.add_argument("--samples", type=int)
    fake.run = lambda args: 40 + args.samples
    monkeypatch.setitem(sys.modules, "fake_montecarlo_cli", fake)
    monkeypatch.setitem(cli.COMMANDS, "montecarlo", ("fake_montecarlo_cli", "Monte-Carlo"))
    assert cli.main(["montecarlo", "--samples", "2"]) == 42
    # Another command never imports the plugin.
    monkeypatch.setitem(cli.COMMANDS, "montecarlo", ("no_such_module_at_all", "Monte-Carlo"))
    assert cli.main(["--version"]) == 0


@pytest.mark.parametrize("where", ["run_controllers", "write_run"])
@pytest.mark.slow
def test_interrupt_exits_130_and_leaves_nothing(where, run, tmp_path, monkeypatch, capsys):
    cfg, _ = run

    def interrupt(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(simulate, where, interrupt)
    out = tmp_path / "out"
    assert cli.main(["simulate", str(cfg), "--out", str(out)]) == 130
    assert list(tmp_path.iterdir()) == []
    assert "interrupted" in capsys.readouterr().err


@pytest.mark.slow
def test_diverged_controller_is_reported_not_summarised(tmp_path, capsys):
    # Computed torque with kd = 1e4 at dt = 10 ms: dt * lambda = -100, far outside
    # RK4's stability region, so the state blows up within a few steps.
    text = (
        short_paper(0)
        .replace("dt = 0.001", "dt = 0.01")
        .replace("save_every = 10", "save_every = 5")
    )
    text += '[[controller]]\nname = "unstable"\nlaw = "ctc_pd"\n'
    text += "gains = { kp = [1e6, 1e6], kd = [1e4, 1e4] }\n"
    out = tmp_path / "out"
    assert cli.main(["simulate", str(write(tmp_path / "c.toml", text)), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert re.search(r"^unstable +DIVERGED at t = 0\.0\d* s$", captured.out, re.MULTILINE)
    assert "DIVERGED" in captured.err
    rec = json.loads((out / "metrics.json").read_text())["controllers"]["unstable"]
    assert rec["diverged"] is True and 0 < rec["diverged_time"] <= 0.05
    md = (out / "metrics.md").read_text()
    assert md.count("| unstable | **DIVERGED at t = ") == 2  # both tables


@pytest.mark.slow
def test_module_runs_as_a_subprocess(run, tmp_path):
    cfg = write(tmp_path / "one.toml", short_paper(1))
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "jgsmc.app.cli", "simulate", str(cfg), "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in out.iterdir()) == sorted(FILES)
    got = json.loads((out / "metrics.json").read_text())["controllers"]["GSMC"]
    want = json.loads((run[1] / "metrics.json").read_text())["controllers"]["GSMC"]
    assert math.isclose(got["effort"], want["effort"], rel_tol=1e-12)
    assert got["rms_window"] == pytest.approx(want["rms_window"], rel=1e-12)


@pytest.mark.slow
def test_figures_redraw_from_a_run_for_chosen_controllers(run, tmp_path):

    _, out = run
    assert cli.main(["plot", str(out), "--only", "SMC", "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        f for f in FILES if f.endswith(".png")
    )


@pytest.mark.slow
def test_report_rebuilds_the_tables_from_metrics_json(run, capsys):

    _, out = run
    for fmt, name in (("markdown", "metrics.md"), ("csv", "metrics.csv")):
        assert cli.main(["report", str(out), "--format", fmt]) == 0
        assert capsys.readouterr().out == (out / name).read_text()
