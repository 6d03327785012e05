"""Disk errors at exact points (issues #36, #37): the fault hook (``JGSMC_FAULT``,
jgsmc/app/faults.py) fails the N-th file write with ENOSPC, EFBIG or EIO, and a
real file-size limit (``RLIMIT_FSIZE``, what ``ulimit -f`` sets) fails it in a
child process. Either way: one line naming the file, exit 1, the run not marked
finished, no temporary file, the lock released, and what is complete enough kept
for --resume, which then ends as an uninterrupted run."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from helpers import mc_text, names, short_paper

from jgsmc.app import cli, faults
from jgsmc.app.runs import partial_path

ROOT = Path(__file__).resolve().parent.parent


def failed_on_disk(capsys, command: str, file: str, why: str) -> str:
    """The command's one line (its last; simulate's progress lines come before)."""
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert "Traceback" not in err and [x for x in lines if x.startswith("jgsmc")] == lines[-1:], err
    err = lines[-1]
    assert err.startswith(f"jgsmc {command}: error: cannot write ") and file in err, err
    assert why in err, err
    return err


@pytest.mark.parametrize(
    "text, problem",
    [
        ("after-chunk:2", "expected POINT[:N]:ACTION"),
        ("after-chunks:2:kill", "expected POINT[:N]:ACTION"),
        ("write:0:enospc", "is not a whole number"),
        ("write:x:enospc", "is not a whole number"),
        ("write:1:2:eio", "expected POINT[:N]:ACTION"),
    ],
)
def test_a_bad_fault_is_one_line_naming_the_variable(text, problem, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("JGSMC_FAULT", text)
    (tmp_path / "c.toml").write_text(short_paper())
    assert cli.main(["simulate", str(tmp_path / "c.toml"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "JGSMC_FAULT" in err and problem in err, err
    assert names(tmp_path) == ["c.toml"]


def test_the_fault_fires_at_its_nth_time_only(monkeypatch):
    monkeypatch.setenv("JGSMC_FAULT", "write:3:eio")
    faults.load()
    faults.at("write")
    faults.at("after-chunk")
    faults.at("write")
    with pytest.raises(OSError, match="Input/output error"):
        faults.at("write", "x.npz")
    faults.at("write")  # the 4th: nothing
    monkeypatch.delenv("JGSMC_FAULT")
    faults.load()
    faults.at("write")


@pytest.mark.slow
def test_montecarlo_disk_full_in_chunk_2_of_4_keeps_chunk_1_for_resume(
    tmp_path, monkeypatch, capsys
):
    """Writes, in order: manifest, config, samples, manifest, chunk 1, chunk 2: the
    6th fails with ENOSPC half-way. Exit 1 in one line naming chunk 2 and the
    --resume command; chunk 1 is kept, the run is not finished; --resume completes
    it with the results of an uninterrupted run."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(mc_text())
    out = tmp_path / "out"
    monkeypatch.setenv("JGSMC_FAULT", "write:6:enospc")
    assert cli.main(["montecarlo", str(cfg), "--out", str(out)]) == 1
    err = failed_on_disk(capsys, "montecarlo", "c0-GSMC-00001.npz", "No space left on device")
    assert f"jgsmc montecarlo --out {out} --resume" in err, err
    part = partial_path(out)
    assert names(part) == [
        "chunks",
        "chunks/c0-GSMC-00000.npz",
        "config.resolved.toml",
        "manifest.json",
        "samples.npz",
    ]
    assert json.loads((part / "manifest.json").read_text())["state"] == "running"
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.partial", "c.toml"]
    monkeypatch.delenv("JGSMC_FAULT")
    assert cli.main(["montecarlo", "--out", str(out), "--resume"]) == 0
    assert cli.main(["montecarlo", str(cfg), "--out", str(tmp_path / "ref")]) == 0
    for name in ("metrics.csv", "samples.npz", "summary.md"):
        assert (out / name).read_bytes() == (tmp_path / "ref" / name).read_bytes(), name


@pytest.mark.slow
@pytest.mark.parametrize("action, why", [("eio", "Input/output error"), ("efbig", "too large")])
def test_simulate_disk_error_in_its_last_write_keeps_the_old_run(
    action, why, tmp_path, monkeypatch, capsys
):
    """--force over a finished run; its last write (the figures come last) fails:
    exit 1 in one line, nothing kept, the old run byte-identical, no lock, no temp."""
    cfg = tmp_path / "c.toml"
    cfg.write_text(short_paper())
    out = tmp_path / "out"
    assert cli.main(["simulate", str(cfg), "--out", str(out)]) == 0
    capsys.readouterr()
    before = {p: (out / p).read_bytes() for p in names(out)}
    writes = len(before)  # one write per file, and the manifest twice
    monkeypatch.setenv("JGSMC_FAULT", f"write:{writes}:{action}")
    assert cli.main(["simulate", str(cfg), "--out", str(out), "--force"]) == 1
    err = failed_on_disk(capsys, "simulate", ".png", why)
    assert err.rstrip().endswith(f"nothing was kept ({out} is untouched)"), err
    assert {p: (out / p).read_bytes() for p in names(out)} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out"]


# The child sets its own limit, then runs the command (no preexec_fn: a fork of
# this multithreaded process).
CAPPED = (
    "import resource, runpy, sys; "
    "resource.setrlimit(resource.RLIMIT_FSIZE, (40_000, 40_000)); "
    "sys.argv = ['jgsmc', *sys.argv[1:]]; runpy.run_module('jgsmc', run_name='__main__')"
)


@pytest.mark.slow
def test_a_file_size_limit_in_a_child_process_is_one_line_and_resumable(tmp_path):
    """ulimit -f 40 KB (RLIMIT_FSIZE): the 4 chunks (under 10 KB each) are written, the
    report's larger files are not. Exit 1, 'File too large' naming the file, the 4
    chunks kept; --resume without the limit completes the run."""
    (tmp_path / "c.toml").write_text(mc_text())
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_") and k != "JGSMC_FAULT"}
    env |= {"PYTHONPATH": str(ROOT), "PYTHONDONTWRITEBYTECODE": "1"}
    argv = ["montecarlo", "c.toml", "--out", "out"]
    done = subprocess.run(
        [sys.executable, "-c", CAPPED, *argv],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 1, done.stderr
    err = done.stderr
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert re.match(
        r"jgsmc montecarlo: error: cannot write \.out\.partial/[^/ ]+: File too large; "
        r"the finished work is kept in \.out\.partial; ",
        err,
    ), err
    assert err.rstrip().endswith("jgsmc montecarlo --out out --resume"), err
    chunks = names(tmp_path / ".out.partial" / "chunks")
    assert len(chunks) == 4 and all(c.endswith(".npz") for c in chunks), chunks
    assert sorted(p.name for p in tmp_path.iterdir()) == [".out.partial", "c.toml"]
    resumed = subprocess.run(
        [sys.executable, "-m", "jgsmc", "montecarlo", "--out", "out", "--resume"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert json.loads((tmp_path / "out" / "manifest.json").read_text())["state"] == "complete"
