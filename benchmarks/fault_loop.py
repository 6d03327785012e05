"""Run the fault-injection tests many times, idle and under load (issue #37).

The signal, kill, resume and disk-full tests (tests/test_app_interrupt.py,
tests/test_app_faults.py) land each fault at an exact point of the run, so
their verdict must not depend on the machine's speed or load. This runs them
``--runs`` times in a row, then ``--runs`` times more while ``--busy`` processes
(``python -c "while 1: pass"``, started and stopped here) compete for the
cores, and prints the count of runs and of failures for each, with every failed
test's name. Exit status 0 only if no run failed. Not part of the test suite.

A pytest process is given the files ``--per-process`` times over
(``--keep-duplicates``): every fault still lands in a fresh ``jgsmc``
subprocess, while the in-process resumed and reference runs are compiled once
per pytest process instead of once per run, and the subprocesses share one
XLA cache per series (``--per-process 1`` starts pytest afresh for each run). What
the tests check is where a fault lands, not how long a compile takes.

    python benchmarks/fault_loop.py                      # 20 idle + 20 loaded runs
    python benchmarks/fault_loop.py --runs 2 --busy 2    # a smoke test
"""

from __future__ import annotations

import argparse
import contextlib
import os
import shutil
import subprocess
import sys
import tempfile
import time
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTS = ("tests/test_app_interrupt.py", "tests/test_app_faults.py")


def pytest_once(tests: list[str], repeat: int, cache: str) -> list[tuple[str, bool]]:
    """One pytest process (no xdist, both tiers) on ``tests`` given ``repeat`` times:
    (test id, passed) for each test case in the order run."""
    env = os.environ | {"JGSMC_TESTS_XLA_CACHE": cache}
    with tempfile.TemporaryDirectory() as tmp:
        xml = Path(tmp) / "junit.xml"
        cmd = [sys.executable, "-m", "pytest", "--all", "-n0", "-p", "no:cacheprovider"]
        cmd += ["--keep-duplicates", f"--junitxml={xml}", *(list(tests) * repeat)]
        done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
        if not xml.exists():
            raise SystemExit(
                f"pytest wrote no report (exit {done.returncode}): {done.stdout[-500:]}"
            )
        cases = ET.parse(xml).getroot().iter("testcase")
        return [
            (
                f"{c.get('classname')}::{c.get('name')}",
                not any(c.iter("failure")) and not any(c.iter("error")),
            )
            for c in cases
            if not any(c.iter("skipped"))
        ]


def per_run(results: list[tuple[str, bool]], runs: int) -> list[list[str]]:
    """The failed test ids of each of ``runs`` equal consecutive runs."""
    size, rest = divmod(len(results), runs)
    if rest or not size:
        raise SystemExit(f"{len(results)} test cases do not split into {runs} equal runs")
    return [[t for t, ok in results[i * size : (i + 1) * size] if not ok] for i in range(runs)]


@contextlib.contextmanager
def busy(count: int):
    """``count`` processes spinning on a core each, stopped on the way out."""
    procs = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(count)]
    try:
        yield
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait()


def series(label: str, runs: int, tests: list[str], per_process: int) -> int:
    """``runs`` runs, ``per_process`` to a pytest process, one line each; returns
    the count of failed runs."""
    cache = tempfile.mkdtemp(prefix="jgsmc-fault-loop-cache-")
    start, failed = time.perf_counter(), []
    try:
        while len(failed) < runs:
            n = min(per_process, runs - len(failed))
            for names in per_run(pytest_once(tests, n, cache), n):
                failed.append(names)
                print(f"{label} run {len(failed)}/{runs}: " + ("ok" if not names else "FAILED"))
                for name in names:
                    print(f"  {name}")
            sys.stdout.flush()
    finally:
        shutil.rmtree(cache, ignore_errors=True)
    bad = sum(bool(f) for f in failed)
    wall = time.perf_counter() - start
    print(f"{label}: {runs} runs, {bad} failed ({wall / 60:.1f} min)")
    sys.stdout.flush()
    return bad


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="runs idle, and again under load")
    parser.add_argument("--busy", type=int, default=2, help="busy processes for the loaded runs")
    parser.add_argument(
        "--per-process", type=int, default=5, help="runs to a pytest process (1: a fresh one each)"
    )
    parser.add_argument(
        "--series", choices=("both", "idle", "loaded"), default="both", help="which series to run"
    )
    parser.add_argument("tests", nargs="*", default=list(TESTS), help="test files")
    args = parser.parse_args()
    if args.runs < 1 or args.busy < 0 or args.per_process < 1:
        parser.error("--runs and --per-process must be >= 1, --busy >= 0")
    bad = runs = 0
    if args.series != "loaded":
        bad += series("idle", args.runs, args.tests, args.per_process)
        runs += args.runs
    if args.series != "idle":
        with busy(args.busy):
            label = f"loaded ({args.busy} busy processes)"
            bad += series(label, args.runs, args.tests, args.per_process)
        runs += args.runs
    print(f"total: {runs} runs, {bad} failed")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
