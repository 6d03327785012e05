"""Ctrl-C and SIGTERM with real subprocesses (issue #14): exit 130 every time, one
message saying what was kept and how to resume, no traceback, no segfault (139),
no swallowed interrupt (0), and a stop within about a second, whenever the signal
lands: while the command's modules import, while XLA compiles, mid-rollout, between
chunks or tuning steps. Each command is started 10 times at once and each copy is
signalled at its own moment after its handlers are installed (read from
/proc/PID/status, so no moment is lost to Python's start-up)."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers import looped_stages_text

from jgsmc.app.runs import lock_path, partial_path

ROOT = Path(__file__).resolve().parent.parent
DELAYS = (0.0, 0.05, 0.2, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0)  # s after the handlers
_SIGTERM_BIT = 1 << (signal.SIGTERM - 1)
UNCACHED = ("JAX_COMPILATION_CACHE", "JAX_PERSISTENT_CACHE")

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not Path("/proc/self/status").exists(), reason="needs /proc"),
]


def handlers_installed(pid: int) -> bool:
    """Whether the process catches SIGTERM: jgsmc's handlers are in (Python's own
    start-up catches SIGINT only)."""
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("SigCgt:"):
                    return bool(int(line.split()[1], 16) & _SIGTERM_BIT)
    except FileNotFoundError:
        pass
    return False


def signal_at(argv: list[str], cwd: Path, delay: float, after: str | None = None) -> dict:
    """Start ``jgsmc argv``; ``delay`` s after its handlers are in (and, with
    ``after``, a file matching that glob under ``cwd`` exists), send SIGINT."""
    # Without the suite's compilation cache (tests/conftest.py): every copy compiles.
    env = {k: v for k, v in os.environ.items() if not k.startswith(UNCACHED)}
    env |= {"PYTHONPATH": str(ROOT), "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "jgsmc", *argv],
        cwd=cwd,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    start = time.monotonic()
    while not handlers_installed(proc.pid) and proc.poll() is None:
        if time.monotonic() - start > 120:
            break
        time.sleep(0.005)
    while after and not list(cwd.glob(after)) and proc.poll() is None:
        if time.monotonic() - start > 300:
            break
        time.sleep(0.005)
    time.sleep(delay)
    sent = time.monotonic()
    proc.send_signal(signal.SIGINT)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return {
        "rc": proc.returncode,
        "err": err,
        "latency": time.monotonic() - sent,
        "delay": delay,
        "after": after,
    }


def in_parallel(runs: list) -> list[dict]:
    """signal_at for each (argv, cwd, delay[, after]) at once, in threads."""
    results: list = [None] * len(runs)

    def go(i, args):
        results[i] = signal_at(*args)

    threads = [threading.Thread(target=go, args=(i, a)) for i, a in enumerate(runs)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return results


def check_clean(results: list[dict], command: str) -> None:
    for r in results:  # shown with pytest -s: what each moment met
        last = r["err"].strip().splitlines()[-1:] or [""]
        when = f"{r['after'] or 'start'} +{r['delay']:.2f} s"
        print(f"{command} {when}: exit {r['rc']} in {r['latency']:.2f} s: {last[0]}")
    codes = [r["rc"] for r in results]
    assert codes.count(130) == len(codes), [(r["delay"], r["rc"], r["err"][-500:]) for r in results]
    for r in results:
        err = r["err"]
        assert "Traceback" not in err and "Exception ignored" not in err, err
        last = err.strip().splitlines()[-1]
        assert re.match(rf"jgsmc {command}: (Ctrl-C|SIGTERM): interrupted", last), err
        assert r["latency"] < 5.0, (r["delay"], r["latency"])  # 2 shared cores, 10 copies


def moments(kept: str, after: tuple = (0.0, 0.3, 1.0)) -> list:
    """Moments after the handlers are in (imports, compilation), then ``after`` s
    after the first finished unit of work (a chunk, a checkpoint): 10 in all."""
    return [(d, None) for d in DELAYS[: 10 - len(after)]] + [(d, kept) for d in after]


def folder(tmp_path: Path, i: int) -> Path:
    d = tmp_path / f"try{i}"
    d.mkdir()
    return d


def test_simulate_ctrl_c_exits_130_in_10_of_10_and_writes_nothing(tmp_path):
    text = (
        (ROOT / "configs" / "paper.toml").read_text().replace("horizon = 10.0", "horizon = 100.0")
    )
    runs = []
    for i, delay in enumerate(DELAYS):
        d = folder(tmp_path, i)
        (d / "c.toml").write_text(text)
        runs.append((["simulate", "c.toml", "--out", "out"], d, delay))
    results = in_parallel(runs)
    check_clean(results, "simulate")
    for i, r in enumerate(results):
        assert "nothing was written" in r["err"]
        assert sorted(p.name for p in folder_of(tmp_path, i).iterdir()) == ["c.toml"], r


def folder_of(tmp_path: Path, i: int) -> Path:
    return tmp_path / f"try{i}"


def test_montecarlo_ctrl_c_exits_130_in_10_of_10_keeping_only_whole_chunks(tmp_path):
    text = (ROOT / "configs" / "montecarlo.toml").read_text()
    text = looped_stages_text(text)  # compiles faster
    text = re.sub(r"\nsamples = \d+", "\nsamples = 400", text)
    text = re.sub(r"\nchunk_size = \d+", "\nchunk_size = 10", text)
    runs = []
    for i, (delay, after) in enumerate(moments(".out.partial/chunks/*.npz")):
        d = folder(tmp_path, i)
        (d / "c.toml").write_text(text)
        runs.append((["montecarlo", "c.toml", "--out", "out"], d, delay, after))
    results = in_parallel(runs)
    check_clean(results, "montecarlo")
    for i, r in enumerate(results):
        d = folder_of(tmp_path, i)
        out = d / "out"
        assert not out.exists() and not lock_path(out).exists(), r
        chunks = sorted((partial_path(out) / "chunks").glob("*.npz"))
        m = re.search(r"(\d+) of (\d+) chunks are kept", r["err"])
        if m is None:
            assert re.search("nothing was (kept|written)", r["err"]), r
            assert not partial_path(out).exists(), r
            continue
        assert int(m[1]) == len(chunks) > 0 and "--resume" in r["err"], r
        for c in chunks:  # every kept chunk is whole
            with np.load(c) as z:
                assert z["e_deg"].shape[0] == 10
        assert not [p for p in (partial_path(out) / "chunks").iterdir() if p.name[0] == "."]


def test_tune_ctrl_c_exits_130_in_10_of_10_and_says_what_was_kept(tmp_path):
    text = (ROOT / "configs" / "tune.toml").read_text()
    text = text.replace("horizon = 5.0", "horizon = 0.2").replace(
        "t_window = 2.5", "t_window = 0.1"
    )
    # RK4's stages looped (what is checked does not depend on the solver): each of the
    # 10 copies compiles its gradient in less time.
    text = looped_stages_text(text)
    for key, value in (
        ("checkpoint_every", "1"),
        ("train_batch", "2"),
        ("test_batch", "4"),
        ("validation_batch", "4"),  # the test set's shape: no second forward compiled
        ("remat", "false"),
    ):
        text, count = re.subn(rf"\n{key} = \S+", f"\n{key} = {value}", text)
        assert count == 1, key
    runs = []
    for i, (delay, after) in enumerate(moments(".out.partial/checkpoint.json", (0.0,))):
        d = folder(tmp_path, i)
        (d / "c.toml").write_text(text)
        runs.append((["tune", "c.toml", "--out", "out", "--quiet"], d, delay, after))
    results = in_parallel(runs)
    check_clean(results, "tune")
    for i, r in enumerate(results):
        out = folder_of(tmp_path, i) / "out"
        assert not out.exists() and not lock_path(out).exists(), r
        if re.search("nothing was (kept|written)", r["err"]):
            assert not partial_path(out).exists(), r
        else:
            assert "jgsmc tune --out out --resume" in r["err"], r
            step = json.loads((partial_path(out) / "checkpoint.json").read_text())["step"]
            assert f"after step {step} of" in r["err"], r


def test_sigterm_and_a_second_writer(tmp_path):
    """SIGTERM acts like Ctrl-C; while a run holds its folder, a second
    'jgsmc montecarlo ... --force' on it is refused in one line (the lock)."""
    text = (ROOT / "configs" / "montecarlo.toml").read_text()
    (tmp_path / "c.toml").write_text(text)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "jgsmc", "montecarlo", "c.toml", "--out", "out"]
    first = subprocess.Popen(cmd, cwd=tmp_path, env=env, stderr=subprocess.PIPE, text=True)
    try:
        start = time.monotonic()
        while not lock_path(tmp_path / "out").exists() and time.monotonic() - start < 120:
            time.sleep(0.01)
        second = subprocess.run(
            [*cmd, "--force"], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120
        )
        assert second.returncode == 2, second.stderr
        assert (
            second.stderr.count("\n") == 1 and "in use by another jgsmc montecarlo" in second.stderr
        )
        assert f"pid {first.pid}" in second.stderr
    finally:
        first.send_signal(signal.SIGTERM)
        _, err = first.communicate(timeout=60)
    assert first.returncode == 130 and "SIGTERM: interrupted" in err and "Traceback" not in err
    assert not lock_path(tmp_path / "out").exists()


def test_after_sigkill_resume_takes_over_the_stale_lock_and_gives_the_same_metrics(tmp_path):
    """kill -9 leaves the staging folder and a lock whose process is gone: --resume
    takes the lock over and ends with the metrics.csv of an uninterrupted run."""
    from jgsmc.app import cli

    text = (ROOT / "configs" / "montecarlo.toml").read_text()
    text = looped_stages_text(text)  # compiles faster
    text = re.sub(r"horizon = [0-9.]+", "horizon = 0.2", text, count=1)
    text = re.sub(r"t_window = [0-9.]+", "t_window = 0.1", text, count=1)
    for key, value in (("samples", 40), ("chunk_size", 10), ("save_every", 20)):
        text, n = re.subn(rf"\n{key} = \d+", f"\n{key} = {value}", text)
        assert n >= 1, key  # save_every: [simulation]'s and [montecarlo]'s
    text = text.replace("\n[montecarlo]\n", '\n[montecarlo]\ncontrollers = ["GSMC"]\n', 1)
    (tmp_path / "c.toml").write_text(text)
    # The resumed and reference runs below are in-process, under the suite's XLA
    # flags (tests/conftest.py); fused loops and thunks round differently in the last
    # bit, so the killed run gets the same flags, as a real resume has the setting of
    # the first run. JGSMC_XLA_LOOPS=thunks: the command adds nothing to them (no
    # split into one device per core).
    env = {**os.environ, "PYTHONPATH": str(ROOT), "JGSMC_XLA_LOOPS": "thunks"}
    env["XLA_FLAGS"] = os.environ["JGSMC_TESTS_XLA_FLAGS"]
    cmd = [sys.executable, "-m", "jgsmc", "montecarlo", "c.toml", "--out", "out"]
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stderr=subprocess.DEVNULL)
    chunks = tmp_path / ".out.partial" / "chunks"
    start = time.monotonic()
    while not list(chunks.glob("*.npz")) and time.monotonic() - start < 300:
        time.sleep(0.01)
    proc.kill()
    proc.wait()
    assert lock_path(tmp_path / "out").exists() and not (tmp_path / "out").exists()
    kept = len(list(chunks.glob("*.npz")))
    assert 0 < kept < 4
    assert cli.main(["montecarlo", "--out", str(tmp_path / "out"), "--resume"]) == 0
    assert cli.main(["montecarlo", str(tmp_path / "c.toml"), "--out", str(tmp_path / "ref")]) == 0
    a, b = (tmp_path / "out" / "metrics.csv"), (tmp_path / "ref" / "metrics.csv")
    assert a.read_bytes() == b.read_bytes()
    assert not lock_path(tmp_path / "out").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.toml", "out", "ref"]


def test_ctrl_c_while_python_imports_jax_exits_130(tmp_path):
    text = (ROOT / "configs" / "paper.toml").read_text().replace("horizon = 10.0", "horizon = 0.2")
    (tmp_path / "c.toml").write_text(text.replace("t_window = 5.0", "t_window = 0.1"))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-m", "jgsmc", "simulate", "c.toml", "--out", f"o{i}"],
            cwd=tmp_path,
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        for i in range(3)
    ]
    # Timed from each copy's handlers, not from Popen: on a loaded 2-core CI runner a
    # fixed 0.2 s after Popen once landed in Python's own start-up (before any jgsmc
    # code ran), where Python's default handler applies (killed by SIGINT, rc -2). The
    # command's module, and with it JAX, imports after the handlers, for about 1 s.
    delays = dict(zip(procs, (0.0, 0.1, 0.3), strict=True))
    ready: dict = {}
    start = time.monotonic()
    while delays:
        assert time.monotonic() - start < 120, "the handlers never came in"
        now = time.monotonic()
        for proc in list(delays):
            if proc not in ready and (handlers_installed(proc.pid) or proc.poll() is not None):
                ready[proc] = now
            if proc in ready and now >= ready[proc] + delays[proc]:
                proc.send_signal(signal.SIGINT)
                del delays[proc]
        time.sleep(0.002)
    codes = [proc.wait(timeout=300) for proc in procs]
    assert codes == [130, 130, 130]


def test_worst_ctrl_c_exits_130_in_10_of_10_and_keeps_whole_controllers(tmp_path):
    import tomllib

    from jgsmc.app.config import to_toml

    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["simulation"] |= {"dt": 0.004, "horizon": 0.4, "save_every": 5, "t_window": 0.1}
    pd = {"law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}}
    doc["controller"] = [{"name": "PD", **pd}, {"name": "PD2", **pd}]  # one compile, two units
    doc.pop("tuning")
    doc["worst"] = {
        "starts": 4,
        "steps": 40,
        "distributions": {"mass_offset": {"dist": "uniform", "low": -0.2, "high": 0.2}},
        "baselines": {"methods": ["monte-carlo"], "seeds": 2, "batch": 16},
    }
    text = looped_stages_text(to_toml(doc))
    runs = []
    for i, (delay, after) in enumerate(moments(".out.partial/controllers/*.json")):
        d = folder(tmp_path, i)
        (d / "c.toml").write_text(text)
        runs.append((["worst", "c.toml", "--out", "out"], d, delay, after))
    results = in_parallel(runs)
    check_clean(results, "worst")
    for i, r in enumerate(results):
        out = folder_of(tmp_path, i) / "out"
        assert not out.exists() and not lock_path(out).exists(), r
        kept = sorted((partial_path(out) / "controllers").glob("*.json"))
        m = re.search(r"(\d+) of 2 controllers are kept", r["err"])
        if m is None:
            assert "nothing was kept" in r["err"] and not partial_path(out).exists(), r
            continue
        assert int(m[1]) == len(kept) > 0 and "jgsmc worst --out out --resume" in r["err"], r
        for k in kept:  # each kept record is whole
            assert json.loads(k.read_text())["controller"] in ("PD", "PD2")
