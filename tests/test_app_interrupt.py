"""Ctrl-C, SIGTERM and kill -9 with real subprocesses, each landing at an exact point
(issue #37): the command's fault hook (``JGSMC_FAULT``, jgsmc/app/faults.py) raises
the signal at itself after the N-th chunk or snapshot is durable, inside a write,
or before the final replace. So every test states where the fault lands, and
asserts the exact state left (which files, which lock) and the result of --resume,
on any machine, however fast or loaded: no test polls the file system or sleeps to
aim a signal. The one test aimed at start-up (Ctrl-C while JAX imports) waits for
the command's readiness line, not a delay.

The interrupted runs are subprocesses (the command leaves with ``os._exit(130)``);
the resumed and reference runs are in-process, under the suite's XLA flags, and the
subprocesses get the same flags (see ``env``), so results compare byte for byte.
benchmarks/fault_loop.py runs this file and tests/test_app_faults.py 20 times, and
20 more under load."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import looped_stages_text, mc_text, names, short_paper

from jgsmc.app import cli
from jgsmc.app.runs import lock_path, partial_path

ROOT = Path(__file__).resolve().parent.parent
READY = "jgsmc: fault: ready"

pytestmark = pytest.mark.slow


def env(fault: str | None) -> dict:
    """The subprocess's environment: this tree, the fault, and the in-process tests'
    XLA flags (fused and thunk loops round differently in the last bit;
    JGSMC_XLA_LOOPS=thunks: the command adds nothing to them)."""
    e = {k: v for k, v in os.environ.items() if k != "JGSMC_FAULT"}
    e |= {"PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1", "JGSMC_XLA_LOOPS": "thunks"}
    e["XLA_FLAGS"] = os.environ["JGSMC_TESTS_XLA_FLAGS"]
    if fault:
        e["JGSMC_FAULT"] = fault
    return e


def start(argv: list[str], cwd: Path, fault: str | None) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "jgsmc", *argv],
        cwd=cwd,
        env=env(fault),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )


def run(argv: list[str], cwd: Path, fault: str) -> tuple[int, str]:
    """``jgsmc argv`` in ``cwd`` with ``JGSMC_FAULT=fault``: (exit status, stderr)."""
    proc = start(argv, cwd, fault)
    _, err = proc.communicate(timeout=600)
    return proc.returncode, err


def wait_ready(proc: subprocess.Popen) -> None:
    """Read the command's stderr up to its readiness line (a handshake: no delay)."""
    for line in proc.stderr:
        if line.startswith(READY):
            return
    raise AssertionError(f"no readiness line; exit {proc.wait()}")


def interrupted_cleanly(code: int, err: str, command: str, why: str = "Ctrl-C") -> str:
    """Exit 130, no traceback, and the last line the one interruption message."""
    assert code == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"jgsmc {command}: {why}: interrupted"), err
    return last


def listing(folder: Path) -> dict:
    return {p: (folder / p).read_bytes() for p in names(folder) if (folder / p).is_file()}


CHUNKS = [f"chunks/c0-GSMC-{i:05d}.npz" for i in range(4)]
RESULTS = ("metrics.csv", "samples.npz", "summary.md", *CHUNKS)


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """The uninterrupted montecarlo run, in-process."""
    d = tmp_path_factory.mktemp("reference")
    (d / "c.toml").write_text(mc_text())
    assert cli.main(["montecarlo", str(d / "c.toml"), "--out", str(d / "ref")]) == 0
    return d / "ref"


def same_results(out: Path, reference: Path) -> None:
    for name in RESULTS:
        assert (out / name).read_bytes() == (reference / name).read_bytes(), name
    assert json.loads((out / "manifest.json").read_text())["state"] == "complete"


def test_montecarlo_killed_after_chunk_2_of_4_resumes_over_its_stale_lock(tmp_path, reference):
    """kill -9 right after chunk 2 of 4 is durable: no cleanup runs, so the staging
    folder holds exactly chunks 1 and 2 and the lock names the dead process;
    --resume takes the lock over, computes chunks 3 and 4, and ends byte-identical
    to an uninterrupted run."""
    (tmp_path / "c.toml").write_text(mc_text())
    proc = start(["montecarlo", "c.toml", "--out", "out"], tmp_path, "after-chunk:2:kill")
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == -signal.SIGKILL, err
    part = partial_path(tmp_path / "out")
    assert names(tmp_path) == [
        ".out.lock",
        ".out.partial",
        ".out.partial/chunks",
        ".out.partial/chunks/c0-GSMC-00000.npz",
        ".out.partial/chunks/c0-GSMC-00001.npz",
        ".out.partial/config.resolved.toml",
        ".out.partial/manifest.json",
        ".out.partial/samples.npz",
        "c.toml",
    ]
    lock = json.loads(lock_path(tmp_path / "out").read_text())
    assert (lock["pid"], lock["host"], lock["command"]) == (
        proc.pid,
        socket.gethostname(),
        "montecarlo",
    )
    assert json.loads((part / "manifest.json").read_text())["state"] == "running"
    assert cli.main(["montecarlo", "--out", str(tmp_path / "out"), "--resume"]) == 0
    same_results(tmp_path / "out", reference)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out"]


def test_montecarlo_ctrl_c_after_chunk_2_of_4_keeps_2_whole_chunks(tmp_path, reference):
    """Ctrl-C right after chunk 2 of 4: exit 130, one line saying 2 of 4 chunks are
    kept and how to finish; the lock is released; --resume gives the same results."""
    (tmp_path / "c.toml").write_text(mc_text())
    code, err = run(["montecarlo", "c.toml", "--out", "out"], tmp_path, "after-chunk:2:sigint")
    last = interrupted_cleanly(code, err, "montecarlo")
    assert "2 of 4 chunks are kept in .out.partial" in last, last
    assert last.endswith("finish with: jgsmc montecarlo --out out --resume"), last
    assert names(tmp_path / ".out.partial") == [
        "chunks",
        *CHUNKS[:2],
        "config.resolved.toml",
        "manifest.json",
        "samples.npz",
    ]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.partial", "c.toml"]
    assert cli.main(["montecarlo", "--out", str(tmp_path / "out"), "--resume"]) == 0
    same_results(tmp_path / "out", reference)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out"]


def test_sigterm_while_a_run_holds_its_lock_and_a_second_writer_is_refused(tmp_path, capsys):
    """A run paused right after chunk 1 of 4 (its readiness line) holds the lock: a
    second 'jgsmc montecarlo ... --force' on the same --out is refused in one line
    naming it. SIGTERM then acts as Ctrl-C: exit 130, 1 of 4 chunks kept, no lock."""
    (tmp_path / "c.toml").write_text(mc_text())
    argv = ["montecarlo", "c.toml", "--out", "out"]
    first = start(argv, tmp_path, "after-chunk:1:pause")
    try:
        wait_ready(first)
        code = cli.main(
            ["montecarlo", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out"), "--force"]
        )
    finally:
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=600)
    second = capsys.readouterr().err
    assert code == 2 and second.count("\n") == 1, second
    assert "in use by another jgsmc montecarlo" in second and f"pid {first.pid}" in second
    last = interrupted_cleanly(first.returncode, err, "montecarlo", "SIGTERM")
    assert "1 of 4 chunks are kept" in last, last
    assert names(tmp_path / ".out.partial" / "chunks") == [CHUNKS[0].split("/")[1]]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.partial", "c.toml"]


def test_simulate_ctrl_c_inside_its_first_write_writes_nothing(tmp_path):
    """Ctrl-C inside simulate's first write (the staging folder's manifest): that
    write completes, nothing more is written, and the staging folder and the lock
    are removed: exit 130, 'nothing was written', only CONFIG is left."""
    (tmp_path / "c.toml").write_text(short_paper())
    code, err = run(["simulate", "c.toml", "--out", "out"], tmp_path, "write:1:sigint")
    last = interrupted_cleanly(code, err, "simulate")
    assert "nothing was written" in last, last
    assert names(tmp_path) == ["c.toml"]


def test_simulate_sigterm_before_the_final_replace_leaves_the_old_run_whole(tmp_path):
    """--force over a finished run, SIGTERM when the new run is complete but not yet
    moved into place: exit 130, the old run byte-identical, no staging folder, no
    lock, no renamed-aside copy."""
    (tmp_path / "c.toml").write_text(short_paper())
    assert cli.main(["simulate", str(tmp_path / "c.toml"), "--out", str(tmp_path / "out")]) == 0
    before = listing(tmp_path / "out")
    argv = ["simulate", "c.toml", "--out", "out", "--force"]
    code, err = run(argv, tmp_path, "before-replace:term")
    interrupted_cleanly(code, err, "simulate", "SIGTERM")
    assert listing(tmp_path / "out") == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out"]


def tune_text() -> str:
    text = (ROOT / "configs" / "tune.toml").read_text()
    text = text.replace("horizon = 5.0", "horizon = 0.2").replace(
        "t_window = 2.5", "t_window = 0.1"
    )
    text = looped_stages_text(text)
    for key, value in (
        ("steps", "3"),
        ("snapshot_every", "1"),
        ("train_batch", "2"),
        ("test_batch", "4"),
        ("validation_batch", "4"),  # the test set's shape: no second forward compiled
        ("remat", "false"),
    ):
        text, count = re.subn(rf"\n{key} = \S+", f"\n{key} = {value}", text, count=1)
        assert count == 1, key
    return text


def test_tune_ctrl_c_after_snapshot_1_resumes_to_the_same_gains(tmp_path):
    """Ctrl-C right after tune's first snapshot is durable: exit 130, one line
    naming the step it holds and the --resume command; the snapshot is kept, the
    lock released; --resume ends with the gains of an uninterrupted run."""
    (tmp_path / "c.toml").write_text(tune_text())
    argv = ["tune", "c.toml", "--out", "out", "--quiet"]
    code, err = run(argv, tmp_path, "after-snapshot:1:sigint")
    last = interrupted_cleanly(code, err, "tune")
    part = partial_path(tmp_path / "out")
    step = json.loads((part / "snapshot.json").read_text())["step"]
    assert f"the snapshot after step {step} of 3 is kept" in last, last
    assert "jgsmc tune --out out --resume" in last, last
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.partial", "c.toml"]
    assert cli.main(["tune", "--out", str(tmp_path / "out"), "--resume", "--quiet"]) == 0
    ref = tmp_path / "ref"
    assert cli.main(["tune", str(tmp_path / "c.toml"), "--out", str(ref), "--quiet"]) == 0
    for name in ("gains.json", "tuned.toml"):
        assert (tmp_path / "out" / name).read_bytes() == (ref / name).read_bytes(), name
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out", "ref"]


def test_ctrl_c_while_python_imports_jax_exits_130(tmp_path):
    """Ctrl-C right after the command's readiness line, printed once its handlers are
    in and before its modules and JAX import: exit 130 in each of 3 copies."""
    (tmp_path / "c.toml").write_text(short_paper())
    procs = [
        start(["simulate", "c.toml", "--out", f"o{i}"], tmp_path, "before-import:ready")
        for i in range(3)
    ]
    for proc in procs:
        wait_ready(proc)
        proc.send_signal(signal.SIGINT)
    for proc in procs:
        _, err = proc.communicate(timeout=600)
        interrupted_cleanly(proc.returncode, err, "simulate")
    assert names(tmp_path) == ["c.toml"]


def worst_text() -> str:
    """configs/tune.toml at 0.4 s with two computed-torque controllers (one compile,
    two resumable units) and a small [worst] search over the link masses."""
    import tomllib

    from jgsmc.config.toml import to_toml

    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["simulation"] |= {"dt": 0.004, "horizon": 0.4, "save_every": 5, "t_window": 0.1}
    pd = {"law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}}
    doc["controller"] = [{"name": "PD", **pd}, {"name": "PD2", **pd}]
    doc.pop("tuning")
    doc["worst"] = {
        "starts": 4,
        "steps": 10,
        "distributions": {"mass_offset": {"dist": "uniform", "low": -0.2, "high": 0.2}},
        "baselines": {"methods": ["monte-carlo"], "seeds": 2, "batch": 16},
    }
    return looped_stages_text(to_toml(doc))


def test_worst_ctrl_c_after_controller_1_of_2_keeps_it_and_resumes_to_the_same_arms(tmp_path):
    """Ctrl-C right after the first of two controllers is durable: exit 130, one line
    saying 1 of 2 is kept and how to finish, the lock released; --resume computes the
    second only, and both worst arms equal an uninterrupted run's byte for byte."""
    (tmp_path / "c.toml").write_text(worst_text())
    code, err = run(["worst", "c.toml", "--out", "out"], tmp_path, "after-chunk:1:sigint")
    last = interrupted_cleanly(code, err, "worst")
    assert "1 of 2 controllers are kept in .out.partial" in last, last
    assert last.endswith("finish with: jgsmc worst --out out --resume"), last
    part = tmp_path / ".out.partial"
    assert names(part / "controllers") == ["PD.json"]
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.partial", "c.toml"]
    kept = (part / "controllers" / "PD.json").read_bytes()
    assert cli.main(["worst", "--out", str(tmp_path / "out"), "--resume"]) == 0
    out, ref = tmp_path / "out", tmp_path / "ref"
    assert (out / "controllers" / "PD.json").read_bytes() == kept  # not computed again
    assert cli.main(["worst", str(tmp_path / "c.toml"), "--out", str(ref)]) == 0
    for name in ("worst-PD.toml", "worst-PD2.toml"):
        assert (out / name).read_bytes() == (ref / name).read_bytes(), name
    for label in ("PD", "PD2"):
        got, want = (
            json.loads((d / "controllers" / f"{label}.json").read_text()) for d in (out, ref)
        )
        assert (got["value"], got["arm"], got["u"]) == (want["value"], want["arm"], want["u"]), (
            label
        )
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out", "ref"]
