"""Run folders you can trust (issue #14): --force replaces only run folders, bad input
and bad targets are refused before any work and without writing anything, a second
writer is refused by the lock, --resume checks the whole config, size guards, the
nonsense flags and the messages. In-process and fast: every refusal here happens
before JAX compiles anything. The real-signal tests are in test_app_interrupt.py."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from jgsmc.app import cli, progress, simulate
from jgsmc.app.runs import lock_path, partial_path

ROOT = Path(__file__).resolve().parent.parent
PAPER = (ROOT / "configs" / "paper.toml").read_text()
TUNE = (ROOT / "configs" / "tune.toml").read_text()
MC = (ROOT / "configs" / "montecarlo.toml").read_text()


def short_paper(horizon: str = "0.2", controllers: int = 1) -> str:
    text = PAPER.replace("horizon = 10.0", f"horizon = {horizon}")
    text = text.replace("t_window = 5.0", "t_window = 0.1")
    head, *tables = text.split("[[controller]]")
    return "[[controller]]".join([head, *tables[:controllers]])


def write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def listing(folder: Path) -> dict:
    """Every file under folder (names relative), with its bytes."""
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


def refused(argv, capsys, *needles) -> str:
    """Run argv in process; it must exit 2 with one line naming every needle."""
    code = cli.main(argv)
    err = capsys.readouterr().err
    assert code == 2, err
    assert err.count("\n") == 1 and err.startswith("jgsmc") and "Traceback" not in err, err
    for n in needles:
        assert n in err, (n, err)
    return err


def fake_run(folder: Path, command: str, files: int = 12) -> dict:
    """A finished run folder as jgsmc leaves it: a manifest and some results."""
    folder.mkdir(parents=True)
    (folder / "manifest.json").write_text(json.dumps({"jgsmc_run": command, "state": "complete"}))
    for i in range(files):
        (folder / f"result{i}.txt").write_text(f"result {i}\n")
    return listing(folder)


@pytest.fixture
def no_compute(monkeypatch):
    """Any simulation that starts fails the test: refusals come before the work."""

    def boom(*a, **k):
        raise AssertionError("the command started working before refusing")

    monkeypatch.setattr(simulate, "run_controllers", boom)
    import jgsmc.app.montecarlo as mc
    import tuning.problem

    monkeypatch.setattr(mc, "run_chunks", boom)
    monkeypatch.setattr(tuning.problem, "solve", boom)
    import jgsmc.app.tune as tune

    monkeypatch.setattr(tune, "solve", boom, raising=False)


COMMANDS = {
    "simulate": lambda tmp: write(tmp / "c.toml", short_paper()),
    "montecarlo": lambda tmp: write(tmp / "c.toml", MC),
    "tune": lambda tmp: write(tmp / "c.toml", TUNE),
}


# ---------------------------------------------------------------------------
# 1. --force deletes nothing but a run folder


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_force_refuses_a_folder_that_is_not_a_run_and_the_users_file_survives(
    command, tmp_path, capsys, no_compute
):
    cfg = COMMANDS[command](tmp_path)
    out = tmp_path / "mine"
    out.mkdir()
    (out / "thesis.tex").write_text("two years of work\n")
    refused([command, str(cfg), "--out", str(out), "--force"], capsys, "not a jgsmc run folder")
    assert listing(out) == {"thesis.tex": b"two years of work\n"}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "mine"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_force_refuses_the_folder_holding_config_and_config_survives(
    command, tmp_path, capsys, no_compute
):
    out = tmp_path / "run"
    before = fake_run(out, command)
    cfg = COMMANDS[command](out)  # CONFIG inside the run folder
    before["c.toml"] = cfg.read_bytes()
    refused([command, str(cfg), "--out", str(out), "--force"], capsys, "holds CONFIG")
    assert listing(out) == before
    # --out the folder of CONFIG, named as "."-relative from inside it, too.
    cwd = os.getcwd()
    try:
        os.chdir(out)
        refused([command, "c.toml", "--out", ".", "--force"], capsys, "holds CONFIG")
    finally:
        os.chdir(cwd)
    assert listing(out) == before


@pytest.mark.parametrize(
    "old, new, field",
    [
        ("zeta = [0.01, 10.0]", "zeta = [10.0, 0.01]", "tuning.bounds.zeta"),
        ("frozen = []", 'frozen = ["rho[5]"]', "tuning.frozen"),
    ],
)
def test_a_finished_tune_run_survives_a_refused_config(old, new, field, tmp_path, capsys):
    out = tmp_path / "run"
    before = fake_run(out, "tune", files=12)  # 13 files with the manifest
    text = TUNE.replace(old, new, 1)
    assert text != TUNE
    cfg = write(tmp_path / "bad.toml", text)
    refused(["tune", str(cfg), "--out", str(out), "--force"], capsys, field)
    assert listing(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml", "run"]


@pytest.mark.slow
def test_force_replaces_a_run_only_when_the_new_one_is_complete(tmp_path, capsys):
    """Ctrl-C (here the test hook) during a --force run leaves the old results whole;
    the work done is kept beside them for --resume, which then replaces them."""
    out = tmp_path / "run"
    before = fake_run(out, "montecarlo")
    cfg = write(tmp_path / "mc.toml", small_mc())
    argv = ["montecarlo", str(cfg), "--out", str(out), "--force"]
    assert cli.main(argv + ["--max-chunks", "1"]) == 130
    err = capsys.readouterr().err
    assert "1 of 2 chunks are kept" in err and "is untouched" in err and "--resume" in err
    assert listing(out) == before
    assert len(list((partial_path(out) / "chunks").glob("*.npz"))) == 1
    assert not lock_path(out).exists()
    assert cli.main(["montecarlo", "--out", str(out), "--resume"]) == 0
    assert (out / "metrics.csv").is_file() and not (out / "result0.txt").exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []
    assert json.loads((out / "manifest.json").read_text())["state"] == "complete"


def small_mc(**options) -> str:
    """configs/montecarlo.toml at 0.1 s, its GSMC only, 4 samples in 2 chunks."""
    head, _, tail = MC.partition("\n[montecarlo]")
    head = re.sub(r"horizon = [0-9.]+", "horizon = 0.1", head)
    head = re.sub(r"t_window = [0-9.]+", "t_window = 0.05", head)
    head = "[[controller]]".join(head.split("[[controller]]")[:2])
    tail = re.sub(r"\nsamples = \d+", "\nsamples = 4", tail)
    tail = re.sub(r"\nchunk_size = \d+", "\nchunk_size = 2", tail)
    tail = re.sub(r"\ncontrollers = \[[^\]]*\]", "", tail)
    tail = re.sub(r"\nsave_every = \d+", "\nsave_every = 10", tail)
    for k, v in options.items():
        tail = f"\n{k} = {json.dumps(v)}" + tail
    return head + "\n[montecarlo]" + tail


# ---------------------------------------------------------------------------
# 4, 5. Bad targets and bad input write nothing, and are found before the work


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_an_out_under_a_file_or_in_proc_is_refused_before_any_work(
    command, tmp_path, capsys, no_compute
):
    cfg = COMMANDS[command](tmp_path)
    (tmp_path / "afile").write_text("x")
    refused([command, str(cfg), "--out", str(tmp_path / "afile" / "run")], capsys, "is a file")
    refused([command, str(cfg), "--out", str(tmp_path / "afile")], capsys, "not a folder")
    refused([command, str(cfg), "--out", "/proc/jgsmc-run"], capsys, "cannot write in /proc")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["afile", "c.toml"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_an_out_in_a_read_only_folder_is_refused(tmp_path, capsys, no_compute):
    cfg = COMMANDS["simulate"](tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        refused(["simulate", str(cfg), "--out", str(ro / "run")], capsys, "cannot write in")
    finally:
        ro.chmod(0o700)
    assert list(ro.iterdir()) == []


ALL_FROZEN = 'frozen = ["gamma", "kappa", "l", "rho", "zeta"]'


@pytest.mark.parametrize(
    "replace, field",
    [
        (("zeta = [0.01, 10.0]", "zeta = [10.0, 0.01]"), "tuning.bounds.zeta"),
        (("frozen = []", 'frozen = ["rho[5]"]'), "tuning.frozen"),
        (("frozen = []", 'frozen = ["nosuch"]'), "tuning.frozen"),
        (("frozen = []", ALL_FROZEN), "tuning.frozen"),
        (('dist = "uniform"', 'dist = "uniformm"'), "tuning.distributions"),
        (("\nsteps = ", "\nsteps = 0  # "), "tuning.optimizer.steps"),  # the first: optimizer's
    ],
)
def test_bad_tuning_input_writes_nothing(replace, field, tmp_path, capsys, no_compute):
    text = TUNE.replace(*replace, 1)
    assert text != TUNE, replace
    cfg = write(tmp_path / "bad.toml", text)
    out = tmp_path / "never"
    refused(["tune", str(cfg), "--out", str(out)], capsys, field)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_tuning_every_gain_frozen_says_there_is_nothing_to_tune(tmp_path, capsys):
    text = TUNE.replace("frozen = []", ALL_FROZEN, 1)
    cfg = write(tmp_path / "frozen.toml", text)
    refused(["tune", str(cfg), "--out", str(tmp_path / "o")], capsys, "nothing to tune")


def test_tuning_a_passive_law_is_refused_in_one_line(tmp_path, capsys, no_compute):
    text = TUNE.replace(
        "[[controller]]",
        '[[controller]]\nname = "free"\nlaw = "passive"\n\n[[controller]]',
        1,
    )
    text = text.replace('controller = "GSMC"', 'controller = "free"', 1)
    cfg = write(tmp_path / "passive.toml", text)
    refused(["tune", str(cfg), "--out", str(tmp_path / "o")], capsys, "no gains", "nothing to tune")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["passive.toml"]


# ---------------------------------------------------------------------------
# 6. Resume and concurrency


def test_resume_on_a_missing_folder_is_refused(tmp_path, capsys, no_compute):
    for command in ("montecarlo", "tune"):
        refused([command, "--out", str(tmp_path / "nothing"), "--resume"], capsys, "no interrupted")
    assert list(tmp_path.iterdir()) == []


def interrupted_partial(tmp_path, command: str, text: str) -> Path:
    """The staging folder an interrupted run leaves: manifest (its fingerprint) and config."""
    from jgsmc import config as C
    from jgsmc.app.runs import fingerprint

    cfg_path = write(tmp_path / "orig.toml", text)
    out = tmp_path / "run"
    part = partial_path(out)
    part.mkdir()
    cfg = C.load_config(cfg_path)
    doc = {"jgsmc_run": command, "state": "running", "fingerprint": fingerprint(cfg)}
    (part / "manifest.json").write_text(json.dumps(doc))
    (part / "config.resolved.toml").write_text(C.resolved_toml(cfg))
    return out


@pytest.mark.parametrize("command, text", [("tune", TUNE), ("montecarlo", MC)])
def test_resume_with_a_changed_plant_or_disturbance_is_refused(
    command, text, tmp_path, capsys, no_compute
):
    out = interrupted_partial(tmp_path, command, text)
    before = listing(partial_path(out))
    for old, new in (("mass = [4.8152", "mass = [5.8152"), ("dist_amp = [0.5", "dist_amp = [0.6")):
        changed = write(tmp_path / "changed.toml", text.replace(old, new, 1))
        assert changed.read_text() != text, old
        refused([command, str(changed), "--out", str(out), "--resume"], capsys, "--resume")
    assert listing(partial_path(out)) == before
    # Without CONFIG the saved config is used: it matches.
    assert cli.main([command, "--out", str(out), "--resume", "--check"]) == 0
    assert "ok:" in capsys.readouterr().out


def test_a_fresh_start_over_an_interrupted_run_needs_force(tmp_path, capsys, no_compute):
    out = interrupted_partial(tmp_path, "tune", TUNE)
    before = listing(partial_path(out))
    cfg = write(tmp_path / "t.toml", TUNE)
    refused(["tune", str(cfg), "--out", str(out)], capsys, "--resume", "--force")
    assert listing(partial_path(out)) == before


def test_a_second_writer_is_refused_by_the_lock_and_a_dead_ones_lock_is_taken_over(
    tmp_path, capsys, no_compute
):
    cfg = COMMANDS["simulate"](tmp_path)
    out = tmp_path / "run"
    lock = lock_path(out)
    # A live owner: this test's parent process, on this host.
    import socket

    lock.write_text(json.dumps({"pid": os.getppid(), "host": socket.gethostname(), "command": "x"}))
    err = refused(["simulate", str(cfg), "--out", str(out)], capsys, "in use", str(os.getppid()))
    assert "delete" in err and not out.exists()
    # A dead owner's lock is stale: taken over (the run then starts, and fails here).
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    lock.write_text(json.dumps({"pid": dead.pid, "host": socket.gethostname(), "command": "x"}))
    with pytest.raises(AssertionError, match="started working"):
        cli.main(["simulate", str(cfg), "--out", str(out)])
    assert not lock.exists() and not out.exists() and not partial_path(out).exists()


# ---------------------------------------------------------------------------
# 3. Size guards, before any work


@pytest.mark.parametrize(
    "old, new, needle",
    [
        # float64 runs in segments with int64 step indices: 3e9 and 1e12 steps
        # pass the index check and are refused for their trajectories' memory.
        ("horizon = 10.0", "horizon = 3e6", "this machine has available"),
        ("horizon = 10.0", "horizon = 1e9", "this machine has available"),
        ("dt = 0.001", "dt = 1e-12", "this machine has available"),
        ("dt = 0.001", "dt = 1e-20", "float64 time grid"),  # 1e21 steps: past 2**53
        ("dt = 0.001", "dt = 5e-324", "float64 time grid"),  # horizon / dt = inf
    ],
)
def test_size_guards_refuse_in_one_line_before_any_work(
    old, new, needle, tmp_path, capsys, no_compute
):
    text = PAPER.replace(old, new, 1)
    assert text != PAPER
    cfg = write(tmp_path / "big.toml", text)
    # Before any work: no_compute fails the test if a simulation starts (no clock).
    err = refused(["simulate", str(cfg), "--out", str(tmp_path / "o")], capsys, needle)
    assert "steps" in err or "needs about" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["big.toml"]


def test_float32_keeps_the_int32_step_index(tmp_path, capsys, no_compute):
    text = PAPER.replace('precision = "float64"', 'precision = "float32"')
    cfg = write(tmp_path / "f32.toml", text.replace("horizon = 10.0", "horizon = 3e6"))
    refused(["simulate", str(cfg), "--out", str(tmp_path / "o")], capsys, "int32 step index")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f32.toml"]


def test_a_long_float64_horizon_with_sparse_saving_is_accepted(tmp_path, capsys, no_compute):
    # 3e9 steps (past int32) saved every 1e6: legitimate in float64 (int64
    # step indices, in segments); --check validates it without running it.
    text = PAPER.replace("horizon = 10.0", "horizon = 3e6").replace(
        "save_every = 10 ", "save_every = 1000000 "
    )
    cfg = write(tmp_path / "long.toml", text)
    assert cli.main(["simulate", str(cfg), "--out", str(tmp_path / "o"), "--check"]) == 0
    assert "3,000,000,000 steps" in capsys.readouterr().out


@pytest.mark.slow
def test_a_long_run_goes_in_segments_with_progress(tmp_path, capsys, monkeypatch):
    # 300 steps in five segments of 60: progress lines (not a terminal), and
    # the metrics of one rollout call.
    monkeypatch.setattr(simulate, "SEGMENT_STEPS", 80)
    monkeypatch.setattr(progress, "EVERY", 0.0)
    head = short_paper("0.3").split("[[controller]]")[0]
    text = head.replace("save_every = 10 ", "save_every = 20 ")
    text += '[[controller]]\nname = "PD"\nlaw = "passive"\n'  # the cheapest compile
    cfg = write(tmp_path / "c.toml", text)
    assert cli.main(["simulate", str(cfg), "--out", str(tmp_path / "seg")]) == 0
    err = capsys.readouterr().err
    assert "of 300 steps" in err and "s left" in err, err
    monkeypatch.setattr(simulate, "SEGMENT_STEPS", 10**6)
    assert cli.main(["simulate", str(cfg), "--out", str(tmp_path / "one")]) == 0
    seg = json.loads((tmp_path / "seg" / "metrics.json").read_text())
    one = json.loads((tmp_path / "one" / "metrics.json").read_text())
    for name, rec in one["controllers"].items():
        for key, value in rec.items():
            if isinstance(value, (float, list)):
                np.testing.assert_allclose(seg["controllers"][name][key], value, rtol=1e-12)
            else:
                assert seg["controllers"][name][key] == value, key
    assert list(simulate.segment_lengths(300, 20, 80)) == [60] * 5
    assert list(simulate.segment_lengths(340, 20, 80)) == [80] * 4 + [20]  # 17 blocks: prime
    assert list(simulate.segment_lengths(10**7, 10, 2**15)) == [31250] * 320


def test_a_billion_samples_are_refused_and_nothing_is_left_behind(tmp_path, capsys, no_compute):
    text = re.sub(r"\nsamples = \d+", "\nsamples = 1000000000", MC)
    cfg = write(tmp_path / "mc.toml", text)
    refused(["montecarlo", str(cfg), "--out", str(tmp_path / "o")], capsys, "montecarlo.samples")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mc.toml"]


# ---------------------------------------------------------------------------
# 7. Nonsense is flagged


@pytest.mark.slow
def test_an_arm_spinning_far_from_its_reference_is_flagged_diverged(tmp_path, capsys):
    # rho = 1e6 at dt = 10 ms: the arm spins to hundreds of rad, under the kernel's
    # 1e6 default bound but far past the run's (100 x (1 + 0.349) = 134.9).
    text = (
        short_paper("0.5")
        .replace("dt = 0.001", "dt = 0.01")
        .replace("save_every = 10", "save_every = 1")
    )
    text = text.replace("rho = [100.0, 10.0]", "rho = [1e6, 1e6]")
    assert "rho = [1e6, 1e6]" in text
    out = tmp_path / "o"
    assert cli.main(["simulate", str(write(tmp_path / "c.toml", text)), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert re.search(r"^GSMC +DIVERGED at t = ", captured.out, re.M), captured.out
    assert "past 134.9" in captured.err
    assert json.loads((out / "metrics.json").read_text())["controllers"]["GSMC"]["diverged"]


@pytest.mark.slow
def test_an_infinite_metric_is_flagged_and_large_numbers_print_short(tmp_path, capsys):
    text = short_paper("0.2").replace("mass = [4.8152, 0.7134]", "mass = [1e300, 1e300]")
    assert "1e300" in text
    out = tmp_path / "o"
    assert cli.main(["simulate", str(write(tmp_path / "c.toml", text)), "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert re.search(r"^GSMC +(NON-FINITE|DIVERGED)", captured.out, re.M), captured.out
    table = captured.out.split("results in")[0]
    assert max(len(w) for w in table.split()) < 20, table
    rec = json.loads((out / "metrics.json").read_text())["controllers"]["GSMC"]
    assert rec["diverged"] or rec["flags"]


def test_large_numbers_are_written_in_scientific_notation():
    from jgsmc.app.report import _fmt

    assert _fmt(1.5e300) == "1.5e+300" and _fmt(2.5e7) == "2.5e+07" and _fmt(1234.4) == "1234"


# ---------------------------------------------------------------------------
# 8. Messages


def test_an_unknown_option_is_one_line(capsys):
    assert cli.main(["simulate", "--bogus"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--bogus" in err and "--help" in err


@pytest.mark.parametrize(
    "old, new, needle",
    [
        ('name = "GSMC"', 'name = ""', "is an empty string, expected a non-empty string"),
        ("tau_max = [inf, inf]", "tau_max = [nan, inf]", "is nan, expected a number (inf is"),
    ],
)
def test_messages_say_what_is_wrong(old, new, needle, tmp_path, capsys, no_compute):
    text = PAPER.replace(old, new, 1)
    assert text != PAPER, old
    refused(["simulate", str(write(tmp_path / "c.toml", text)), "--check"], capsys, needle)


def test_measurement_noise_yes_gets_a_fix(tmp_path, capsys, no_compute):
    text = MC.replace("[montecarlo]\n", '[montecarlo]\nmeasurement_noise = "yes"\n', 1)
    cfg = write(tmp_path / "mc.toml", text)
    refused(["montecarlo", str(cfg), "--check"], capsys, "write measurement_noise = true")


def test_help_lists_the_exit_codes(capsys):
    assert cli.main(["--help"]) == 0
    out = capsys.readouterr().out
    assert all(f"  {code} " in out for code in (0, 1, 2, 130))


@pytest.mark.slow
def test_a_diverging_monte_carlo_controller_is_counted_without_numpy_warnings(tmp_path, capfd):
    # Computed torque with kd = 1e4 at dt = 1 ms: dt * lambda = -10, outside RK4's
    # stability region, so every sample diverges within a few steps.
    text = small_mc().replace(
        "\n[montecarlo]",
        '\n[[controller]]\nname = "unstable"\nlaw = "ctc_pd"\n'
        "gains = { kp = [1e6, 1e6], kd = [1e4, 1e4] }\n\n[montecarlo]",
        1,
    )
    cfg = write(tmp_path / "mc.toml", text)
    assert cli.main(["montecarlo", str(cfg), "--out", str(tmp_path / "o")]) == 0
    out, err = capfd.readouterr()
    assert "unstable: 4 of 4 samples diverged or non-finite" in out, out
    assert "Warning" not in err and ".py:" not in err, err


# ---------------------------------------------------------------------------
# 9. Nothing written outside the run folder, nothing of the user's lost (issue #36)


@pytest.fixture(scope="module")
def finished_simulate(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("sim")
    cfg = write(d / "c.toml", short_paper())
    assert cli.main(["simulate", str(cfg), "--out", str(d / "run")]) == 0
    return d / "run"


@pytest.mark.slow  # its fixture runs simulate
def test_a_finished_run_lists_its_own_files_in_its_manifest(finished_simulate):
    files = json.loads((finished_simulate / "manifest.json").read_text())["files"]
    assert files == sorted(listing(finished_simulate)) and "trajectories.npz" in files


@pytest.mark.slow
def test_plot_replaces_a_symlinked_figure_and_never_writes_through_it(
    finished_simulate, tmp_path, capsys
):
    run = tmp_path / "run"
    run.mkdir()
    for name, data in listing(finished_simulate).items():
        (run / name).write_bytes(data)
    victim = write(tmp_path / "victim.txt", "the user's file\n")
    (run / "overview.png").unlink()
    (run / "overview.png").symlink_to(victim)
    assert cli.main(["plot", str(run)]) == 0
    assert victim.read_text() == "the user's file\n"
    assert not (run / "overview.png").is_symlink()
    assert (run / "overview.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run", "victim.txt"]


@pytest.mark.slow
def test_plot_out_a_folder_of_the_users_files_is_refused_without_force(
    finished_simulate, tmp_path, capsys
):
    mine = tmp_path / "figures"
    mine.mkdir()
    for name in ("fig1_tracking_joint1.png", "overview.png", "notes.txt"):
        write(mine / name, f"my {name}\n")
    before = listing(mine)
    refused(["plot", str(finished_simulate), "--out", str(mine)], capsys, "--force", str(mine))
    assert listing(mine) == before
    # With --force the figures are written among them and every other file is kept.
    assert cli.main(["plot", str(finished_simulate), "--out", str(mine), "--force"]) == 0
    assert (mine / "notes.txt").read_bytes() == before["notes.txt"]
    assert (mine / "overview.png").read_bytes()[:4] == b"\x89PNG"
    # A missing or empty --out needs no --force.
    assert cli.main(["plot", str(finished_simulate), "--out", str(tmp_path / "new" / "f")]) == 0
    assert (tmp_path / "new" / "f" / "overview.png").is_file()


def compare_doc(baselines: bool) -> dict:
    """A compare.json's fields the figures read: each method's curve and held-out arms."""
    arms = {"test_per_arm": [0.5, 0.25, 1.0]}
    curve = {
        "curve": [
            {"rollouts": 1, "wall": 0.1, "best": 2.0},
            {"rollouts": 9, "wall": 0.4, "best": 1.0},
        ]
    }
    doc = {"start": dict(arms), "gradient": arms | curve}
    if baselines:
        doc["cma-es"] = arms | curve
    return doc


@pytest.mark.parametrize("baselines", [True, False])
def test_plot_redraws_a_compare_runs_figures(tmp_path, capsys, baselines):
    run = tmp_path / "compare"
    run.mkdir()
    (run / "compare.json").write_text(json.dumps(compare_doc(baselines)))
    out = tmp_path / "figures"
    assert cli.main(["plot", str(run), "--out", str(out), "--title", "a study"]) == 0
    drawn = sorted(p.name for p in out.iterdir())
    assert drawn == (["compare.png", "ecdf.png"] if baselines else ["ecdf.png"])
    assert all((out / name).read_bytes()[:4] == b"\x89PNG" for name in drawn)
    capsys.readouterr()
    refused(["plot", str(run), "--only", "GSMC"], capsys, "--only")
    (run / "compare.json").write_text("{")
    refused(["plot", str(run)], capsys, "compare.json cannot be read")


def fake_listed_run(folder: Path, command: str) -> dict:
    """A finished run whose manifest lists its files, as jgsmc writes it now."""
    fake_run(folder, command, files=3)
    doc = {"jgsmc_run": command, "state": "complete"}
    doc["files"] = sorted([*listing(folder), "manifest.json"])
    (folder / "manifest.json").write_text(json.dumps(doc))
    return listing(folder)


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_force_on_a_run_holding_the_users_notes_is_refused_naming_them(
    command, tmp_path, capsys, no_compute
):
    cfg = COMMANDS[command](tmp_path)
    out = tmp_path / "run"
    fake_listed_run(out, command)
    write(out / "NOTES.txt", "what I saw\n")
    before = listing(out)
    refused([command, str(cfg), "--out", str(out), "--force"], capsys, "NOTES.txt", "move them")
    assert listing(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "run"]


@pytest.mark.parametrize("command", sorted(COMMANDS))
def test_force_through_a_symlink_is_refused_and_leaves_no_debris(
    command, tmp_path, capsys, no_compute
):
    cfg = COMMANDS[command](tmp_path)
    real = tmp_path / "real"
    before = fake_listed_run(real, command)
    (tmp_path / "link").symlink_to(real)
    refused([command, str(cfg), "--out", str(tmp_path / "link"), "--force"], capsys, str(real))
    assert (tmp_path / "link").is_symlink() and listing(real) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "link", "real"]


def dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_a_run_left_renamed_aside_by_a_kill_is_put_back(tmp_path, capsys, no_compute):
    """Killed between publish()'s two renames: the old run is back in place before
    anything else is decided; after the second rename, the aside copy is deleted."""
    cfg = COMMANDS["simulate"](tmp_path)
    out = tmp_path / "run"
    before = fake_listed_run(tmp_path / f".run.old-{dead_pid()}", "simulate")
    refused(["simulate", str(cfg), "--out", str(out)], capsys, "already holds results")
    assert listing(out) == before
    fake_listed_run(tmp_path / f".run.old-{dead_pid()}", "simulate")
    refused(["simulate", str(cfg), "--out", str(out)], capsys, "already holds results")
    assert listing(out) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "run"]


@pytest.mark.parametrize("command", [*sorted(COMMANDS), "plot"])
def test_an_empty_out_is_refused(command, tmp_path, capsys, no_compute, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = COMMANDS.get(command, lambda tmp: tmp)(tmp_path)
    refused([command, str(cfg), "--out", ""], capsys, "--out", "is empty")
    assert sorted(p.name for p in tmp_path.iterdir()) == ([] if command == "plot" else ["c.toml"])


@pytest.mark.slow
def test_a_damaged_chunk_is_computed_again_on_resume(tmp_path, capsys):
    """A truncated chunk file in an interrupted run: --resume warns in one line naming
    it, computes it again (chunks are deterministic) and ends as an uninterrupted run,
    whose summary names the final folder's config, not the staging folder's."""
    cfg = write(tmp_path / "mc.toml", small_mc())
    out = tmp_path / "run"
    assert cli.main(["montecarlo", str(cfg), "--out", str(out), "--max-chunks", "1"]) == 130
    (chunk,) = (partial_path(out) / "chunks").glob("*.npz")  # chunk 1 of 2
    chunk.write_bytes(chunk.read_bytes()[:1000])
    capsys.readouterr()
    assert cli.main(["montecarlo", "--out", str(out), "--resume"]) == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warned) == 1 and chunk.name in warned[0] and "again" in warned[0], warned
    assert cli.main(["montecarlo", str(cfg), "--out", str(tmp_path / "ref")]) == 0
    for name in ("metrics.csv", "summary.md", "chunks/" + chunk.name):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name
    study = json.loads((out / "summary.json").read_text())["study"]
    assert study["config"] == str(out / "config.resolved.toml")


def test_a_damaged_snapshot_is_refused_saying_what_to_do(tmp_path, capsys, no_compute):
    out = interrupted_partial(tmp_path, "tune", TUNE)
    write(partial_path(out) / "snapshot.json", '{"spec": {"lr": 0.0')
    before = listing(partial_path(out))
    refused(["tune", "--out", str(out), "--resume"], capsys, "snapshot", "damaged", "--force")
    assert listing(partial_path(out)) == before
