"""Hostile input, round two (issue #36): sizes bounded before anything is built, seeds,
config files that are not files, deep nesting, long names, damaged runs, a missing
JAX backend, stdout errors, and the quiet surprises. Each refusal is one line, exit
2, with nothing written; in process where the case allows, else a subprocess (slow)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jgsmc.app import bounds, cli, progress
from jgsmc.app.mc_chunks import chunk_path
from jgsmc.config import limits
from jgsmc.config.errors import ConfigError

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "configs" / "paper.toml").read_text()
TUNE = (ROOT / "configs" / "tune.toml").read_text()
MC = (ROOT / "configs" / "montecarlo.toml").read_text()
CONFIGS = {"simulate": PAPER, "montecarlo": MC, "tune": TUNE}
ENV = {**os.environ, "PYTHONPATH": str(ROOT)}


def refused(argv, capsys, *needles) -> str:
    """argv in process: exit 2, one line on stderr naming every needle."""
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("jgsmc") and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


def check(tmp_path, command: str, text: str, capsys, *needles) -> str:
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    err = refused([command, str(cfg), "--out", str(tmp_path / "o"), "--check"], capsys, *needles)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]
    return err


def in_section(text: str, section: str, **values) -> str:
    """``text`` with ``values`` set in ``[section]`` (replacing the keys it has)."""
    head, sep, tail = text.partition(f"[{section}]\n")
    assert sep, section
    for key in values:
        tail = re.sub(rf"(?m)^{key} = .*\n", "", tail, count=1)
    lines = "".join(f"{k} = {json.dumps(v)}\n" for k, v in values.items())
    return head + sep + lines + tail


# ---------------------------------------------------------------------------
# Sizes


@pytest.mark.parametrize("command", sorted(CONFIGS))
def test_a_control_delay_of_a_billion_samples_is_refused_by_check(command, tmp_path, capsys):
    text = in_section(CONFIGS[command], "simulation", control="held", control_delay=10**9)
    check(tmp_path, command, text, capsys, "simulation.control_delay", "longer than the horizon")


def test_a_delay_within_the_horizon_but_past_the_carry_bound_is_refused(tmp_path, capsys):
    text = in_section(PAPER, "simulation", control="held", control_delay=limits.MAX_DELAY + 1)
    check(tmp_path, "simulate", text, capsys, "simulation.control_delay", str(limits.MAX_DELAY))
    text = in_section(PAPER, "simulation", control="held", control_delay=5)
    cfg = tmp_path / "ok.toml"
    cfg.write_text(text)
    assert cli.main(["simulate", str(cfg), "--out", str(tmp_path / "o"), "--check"]) == 0


def planar_arm(links: int) -> str:
    head = PAPER.split("[plant]")[0]
    return head + (
        f'[plant]\nmodel = "planar"\nmass = {[1.0] * links}\nlength = {[0.1] * links}\n'
        f"inertia = {[0.01] * links}\n[scenario]\nq0 = 0.0\n[scenario.reference]\n"
        'kind = "sinusoid"\namplitude = 0.1\n[[controller]]\nname = "PD"\nlaw = "passive"\n'
    )


def test_a_3000_link_planar_arm_is_refused_by_check_at_once(tmp_path, capsys):
    start = time.perf_counter()
    check(tmp_path, "simulate", planar_arm(3000), capsys, "plant.mass", "3000 joints")
    assert time.perf_counter() - start < 10
    cfg = tmp_path / "ok.toml"
    cfg.write_text(planar_arm(limits.MAX_JOINTS))
    assert cli.main(["simulate", str(cfg), "--out", str(tmp_path / "o"), "--check"]) == 0


def test_a_dh_table_of_too_many_links_is_refused_before_it_is_built(tmp_path, capsys):
    rows = "".join(
        "[[plant.links]]\na = 0.1\nmass = 1.0\ninertia = [0.01, 0.01, 0.01, 0, 0, 0]\n"
        for _ in range(limits.MAX_JOINTS + 1)
    )
    text = PAPER.split("[plant]")[0] + '[plant]\nmodel = "dh"\n' + rows
    text += PAPER[PAPER.index("[scenario]") :]
    check(tmp_path, "simulate", text, capsys, "plant.links", f"{limits.MAX_JOINTS + 1} joints")


def test_tuning_steps_of_10_to_the_12_are_refused_by_check_unless_budget_inf(tmp_path, capsys):
    text = in_section(TUNE, "tuning.optimizer", steps=10**12)
    err = check(tmp_path, "tune", text, capsys, "tuning.optimizer.steps", "budget of 24 h")
    assert "at least" in err and "--budget" in err
    cfg = tmp_path / "c.toml"
    argv = ["tune", str(cfg), "--out", str(tmp_path / "o"), "--check", "--budget", "inf"]
    assert cli.main(argv) == 0
    capsys.readouterr()
    refused(["tune", str(cfg), "--budget", "-1"], capsys, "--budget")


def test_a_simulate_horizon_that_no_machine_finishes_is_refused(tmp_path, capsys):
    text = PAPER.replace("horizon = 10.0", "horizon = 4.5e12").replace(
        "save_every = 10 ", "save_every = 1000000 "
    )
    check(tmp_path, "simulate", text, capsys, "simulation.horizon", "at least")


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self):
        return self.now


def test_a_run_past_its_budget_is_refused_from_its_timed_steps(monkeypatch):
    # The first step holds the compile; from the second the estimate is the
    # measured rate times the steps: 1000 steps at 10 s is 2.8 h > 1 h.
    clock = Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    bounds.set_budget(1.0)
    try:
        p = progress.Progress(1000, "tune", "step", "tuning.optimizer.steps", quiet=True)
        clock.now = 600.0  # the compile: not counted
        p.update(1)
        clock.now = 610.0
        with pytest.raises(ConfigError, match="tuning.optimizer.steps: 999 steps at 10 s"):
            p.update(1)
        bounds.set_budget(float("inf"))
        p.update(1)  # no limit
    finally:
        bounds.set_budget(bounds.DEFAULT_BUDGET_HOURS)


def test_progress_lines_come_every_30_s_when_stderr_is_not_a_terminal(monkeypatch, capsys):
    clock = Clock()
    monkeypatch.setattr(progress.time, "perf_counter", clock)
    p = progress.Progress(100, "montecarlo", "chunk", "montecarlo.samples")
    for k in range(1, 11):
        clock.now = 10.0 * k
        p.update(1)
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 3, err  # at 30, 60 and 90 s
    assert err[0].startswith("  montecarlo: 3% of 100 chunks, 30 s so far, about")
    assert err[-1].endswith("about 15.2 min left")  # 91 chunks left at 10 s


# ---------------------------------------------------------------------------
# Seeds and names


SEEDS = [
    ("simulate", "scenario", "seed"),
    ("montecarlo", "montecarlo", "seed"),
    ("tune", "tuning.data", "seed"),
    ("tune", "tuning.data", "test_seed"),
]


@pytest.mark.parametrize("command, section, key", SEEDS)
def test_a_seed_of_2_to_the_63_is_refused_naming_the_field(command, section, key, tmp_path, capsys):
    text = in_section(CONFIGS[command], section, **{key: 2**63})
    check(tmp_path, command, text, capsys, f"{section}.{key}", "2**63")
    (tmp_path / "c.toml").write_text(in_section(CONFIGS[command], section, **{key: 2**63 - 1}))
    argv = [command, str(tmp_path / "c.toml"), "--out", str(tmp_path / "o"), "--check"]
    assert cli.main(argv) == 0, capsys.readouterr().err


def test_names_make_bounded_escaped_distinct_file_names(tmp_path):
    long_a, long_b = "G" * 300 + "a", "G" * 300 + "b"
    names = [chunk_path(tmp_path, 0, n, 3).name for n in (long_a, long_b, "../../x y", "PD")]
    assert all(len(n) <= bounds.MAX_STEM + 20 for n in names), names
    assert names[0] != names[1] and names[0] == chunk_path(tmp_path, 0, long_a, 3).name
    assert names[2] == "c0-.._.._x_y-00003.npz" and names[3] == "c0-PD-00003.npz"
    for n in names:  # the file system takes each
        (tmp_path / n).write_bytes(b"")


# ---------------------------------------------------------------------------
# Config files that are not configs


def test_deep_nesting_and_huge_files_are_one_line(tmp_path, capsys):
    for name, text in (
        ("arrays.toml", "x = " + "[" * 10_000 + "]" * 10_000 + "\n"),
        ("tables.toml", "x = " + "{a = " * 10_000 + "1" + "}" * 10_000 + "\n"),
        ("shallow.toml", PAPER + "\n[tuning]\nx = " + "[" * 40 + "]" * 40 + "\n"),
        ("big.toml", PAPER + "#" * (limits.MAX_CONFIG_BYTES + 1) + "\n"),
    ):
        cfg = tmp_path / name
        cfg.write_text(text)
        refused(["simulate", str(cfg), "--out", str(tmp_path / "o"), "--check"], capsys, name)
    refused(["simulate", str(tmp_path), "--check"], capsys, "is a folder")
    assert not (tmp_path / "o").exists()


def run_jgsmc(*args, timeout=120, **kw):
    return subprocess.run(
        [sys.executable, "-m", "jgsmc", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        env=kw.pop("env", ENV),
        cwd=kw.pop("cwd", ROOT),
        **kw,
    )


@pytest.mark.slow
def test_dev_zero_and_a_fifo_as_config_never_block(tmp_path):
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    for path in ("/dev/zero", str(fifo)):
        r = run_jgsmc("simulate", path, "--out", str(tmp_path / "o"), "--check", timeout=60)
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr[-2000:]
        assert "not a regular file" in r.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["fifo.toml"]


# ---------------------------------------------------------------------------
# The JAX backend, stdout


def short_run(text: str, name: str = "PD") -> str:
    text = text.replace("horizon = 10.0", "horizon = 0.2").replace(
        "t_window = 5.0", "t_window = 0.1"
    )
    head = text.split("[[controller]]")[0]
    return head + f'[[controller]]\nname = "{name}"\nlaw = "passive"\n'


@pytest.mark.slow
def test_a_missing_jax_backend_is_one_line_and_nothing_is_written(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_run(PAPER))
    for check_only in ((), ("--check",)):
        r = run_jgsmc(
            "simulate", str(cfg), "--out", str(tmp_path / "o"), *check_only,
            env={**ENV, "JAX_PLATFORMS": "gpu"},
        )  # fmt: skip
        assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr[-3000:]
        assert r.stderr.startswith("jgsmc: error: JAX_PLATFORMS")
    # XLA aborts on a bad flag (uncatchable), but before the lock and staging folder.
    r = run_jgsmc(
        "simulate", str(cfg), "--out", str(tmp_path / "o"),
        env={**ENV, "XLA_FLAGS": "--xla_no_such_flag_at_all=1"},
    )  # fmt: skip
    assert r.returncode != 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml"]


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished simulate run (a passive law named with glyphs DejaVu lacks) and
    its stderr."""
    tmp = tmp_path_factory.mktemp("run")
    cfg = tmp / "c.toml"
    cfg.write_text(short_run(PAPER, name="PD \U0001f916 \u63a7\u5236"))
    r = run_jgsmc("simulate", str(cfg), "--out", str(tmp / "run"), timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    return tmp / "run", r.stderr


@pytest.mark.slow
def test_matplotlib_warnings_are_one_line_without_source_paths(finished):
    _, err = finished
    assert "UserWarning" not in err and ".py:" not in err, err
    assert err.count("not in matplotlib's font") == 1, err


@pytest.mark.slow
def test_stdout_to_dev_full_or_closed_is_exit_1_with_one_line(finished):
    run, _ = finished
    with open("/dev/full", "w") as full:
        r = subprocess.run(
            [sys.executable, "-m", "jgsmc", "report", str(run)],
            stdout=full,
            stderr=subprocess.PIPE,
            text=True,
            env=ENV,
            timeout=120,
        )
    assert r.returncode == 1 and r.stderr.count("\n") == 1, r.stderr
    assert "cannot write to standard output" in r.stderr
    r = subprocess.run(
        [sys.executable, "-m", "jgsmc", "report", str(run)],
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
        preexec_fn=lambda: os.close(1),
        timeout=120,
    )
    assert r.returncode == 1 and r.stderr == (
        "jgsmc: error: standard output is closed; redirect it (> FILE)\n"
    )


# ---------------------------------------------------------------------------
# A damaged run


def damage(run: Path, tmp: Path, name: str, how) -> Path:
    copy = tmp / f"damaged-{len(list(tmp.iterdir()))}"
    copy.mkdir()
    for p in run.iterdir():
        if p.is_file():
            (copy / p.name).write_bytes(p.read_bytes())
    how(copy / name)
    return copy


def truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])


def edit_json(change):
    def how(path: Path) -> None:
        doc = json.loads(path.read_text())
        change(doc)
        path.write_text(json.dumps(doc))

    return how


def to_text_symlink(path: Path) -> None:
    text = path.parent / "notes.txt"
    text.write_text("my notes\n")
    path.unlink()
    path.symlink_to(text)


def first_controller(doc):
    return next(iter(doc["controllers"].values()))


@pytest.mark.slow
@pytest.mark.parametrize(
    "how",
    [
        truncate,
        edit_json(lambda d: d["meta"].update(t_window="soon")),
        edit_json(lambda d: first_controller(d).update(rms="1,5")),
        edit_json(lambda d: d.update(controllers=[1, 2])),
        edit_json(lambda d: d.pop("meta")),
        to_text_symlink,
    ],
    ids=["truncated", "string-window", "string-metric", "list", "no-meta", "symlink"],
)
def test_report_on_a_damaged_metrics_json_names_it_in_one_line(how, finished, tmp_path, capsys):
    run = damage(finished[0], tmp_path, "metrics.json", how)
    refused(["report", str(run)], capsys, "metrics.json", "is damaged")


@pytest.mark.slow
@pytest.mark.parametrize("how", [truncate, to_text_symlink], ids=["truncated", "symlink"])
def test_plot_on_a_damaged_trajectories_npz_names_it_in_one_line(how, finished, tmp_path, capsys):
    run = damage(finished[0], tmp_path, "trajectories.npz", how)
    before = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    refused(["plot", str(run)], capsys, "trajectories.npz", "is damaged")
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == before


def test_a_damaged_npz_of_the_wrong_shapes_is_named():
    from jgsmc.app.runfiles import check_trajectories

    arrays = {k: np.zeros((1, 5, 2)) for k in ("q", "dq", "e", "tau", "surface")}
    arrays |= {"names": np.array(["a"]), "laws": np.array(["passive"]), "t": np.zeros(5)}
    arrays |= {"q_ref": np.zeros((5, 2)), "t_window": np.array(0.1), "diverged_time": np.zeros(1)}
    check_trajectories(arrays, Path("t.npz"))
    arrays["tau"] = np.zeros((1, 4, 2))
    with pytest.raises(ConfigError, match=r"t.npz: is damaged \(tau has shape \(1, 4, 2\)"):
        check_trajectories(arrays, Path("t.npz"))


# ---------------------------------------------------------------------------
# Quiet surprises


def test_a_monte_carlo_study_in_which_nothing_varies_is_warned_about(tmp_path, capsys):
    text = MC.split("[montecarlo.distributions]")[0]
    cfg = tmp_path / "c.toml"
    cfg.write_text(text)
    assert cli.main(["montecarlo", str(cfg), "--out", str(tmp_path / "o"), "--check"]) == 0
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "nothing varies between samples" in err, err
    cfg.write_text(MC)
    assert cli.main(["montecarlo", str(cfg), "--out", str(tmp_path / "o"), "--check"]) == 0
    assert "nothing varies" not in capsys.readouterr().err


def test_main_restores_stdout_and_the_warning_hook(capsys):
    import warnings

    before = (sys.stdout, warnings.showwarning)
    assert cli.main(["--version"]) == 0
    assert (sys.stdout, warnings.showwarning) == before
    assert capsys.readouterr().out.startswith("jgsmc ")


# ---------------------------------------------------------------------------
# End to end (slow): a long name in a Monte-Carlo run, a run past its budget


def small_mc(name: str) -> str:
    """configs/montecarlo.toml at 0.1 s, one passive controller named ``name``, 2 samples."""
    head, _, tail = MC.partition("\n[montecarlo]")
    head = re.sub(r"horizon = [0-9.]+", "horizon = 0.1", head)
    head = re.sub(r"t_window = [0-9.]+", "t_window = 0.05", head)
    head = head.split("[[controller]]")[0] + f'[[controller]]\nname = "{name}"\nlaw = "passive"\n'
    tail = re.sub(r"\nsamples = \d+", "\nsamples = 2", tail)
    tail = re.sub(r"\ncontrollers = \[[^\]]*\]", "", tail)
    tail = re.sub(r"\nsave_every = \d+", "\nsave_every = 10", tail)
    tail = re.sub(r"\nheadline = \[[^\]]*\]", "", tail)
    return head + "\n[montecarlo]" + tail


@pytest.mark.slow
def test_a_monte_carlo_controller_of_a_300_character_name_runs(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text(small_mc("G" * 300))
    assert cli.main(["montecarlo", str(cfg), "--out", str(tmp_path / "o")]) == 0
    (chunk,) = (tmp_path / "o" / "chunks").iterdir()
    assert len(chunk.name) <= bounds.MAX_STEM + 20
    assert "G" * 300 in (tmp_path / "o" / "metrics.csv").read_text()


@pytest.mark.slow
def test_a_tuning_run_in_a_log_shows_progress_and_stops_past_its_budget(
    tmp_path, capsys, monkeypatch
):
    # stderr is not a terminal here: a progress line (every EVERY s, 0 here) after
    # the first step; after the second, timed, the estimate is past the budget.
    from helpers import small_config

    monkeypatch.setattr(progress, "EVERY", 0.0)
    opt = {"steps": 1000, "snapshot_every": 500}
    cfg = small_config(tmp_path, optimizer=opt, loss={"margin_weight": 0.0})
    code = cli.main(["tune", str(cfg), "--out", str(tmp_path / "o"), "--budget", "1e-7"])
    line, err = capsys.readouterr().err.splitlines()
    assert code == 2 and line.startswith("  tune: 0% of 1,000 steps, "), (line, err)
    assert err.startswith("jgsmc: error: tuning.optimizer.steps: 999 steps at ")
    assert "past the budget of 1e-07 h" in err and "--budget inf" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["small.toml"]
