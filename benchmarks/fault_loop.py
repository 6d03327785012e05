"""Run the fault-injection tests many times, idle and under load (issue #37).

The signal, kill, resume and disk-full tests (tests/test_app_interrupt.py,
tests/test_app_faults.py) land each fault at an exact point of the run, so
their verdict must not depend on the machine's speed or load. This runs them
``--runs`` times in a row, then ``--runs`` times more while ``--busy`` processes
(``python -c "while 1: pass"``, started and stopped here) compete for the
cores, and prints the count of runs and of failures for each, with every failed
test's name. Exit status 0 only if no run failed. Not part of the test suite.

The runs share one compilation cache (the suite's, kept across runs; pass
``--fresh-cache`` for a new one per run): what the tests check is where a
fault lands, not how long a compile takes.

    python benchmarks/fault_loop.py                 # 20 idle + 20 loaded runs
    python benchmarks/fault_loop.py --runs 2 --busy 2   # a smoke test
"""

from __future__ import annotations

import argparse
import contextlib
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
TESTS = ("tests/test_app_interrupt.py", "tests/test_app_faults.py")


def one_run(tests: list[str], cache: str | None) -> tuple[int, list[str]]:
    """pytest on ``tests`` in one process (no xdist): its exit status and failures."""
    env = {k: v for k, v in os.environ.items() if k != "JGSMC_TESTS_XLA_CACHE"}
    if cache is not None:
        env["JGSMC_TESTS_XLA_CACHE"] = cache
    cmd = [sys.executable, "-m", "pytest", "--all", "-n0", "-p", "no:cacheprovider", *tests]
    done = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    failed = re.findall(r"^(?:FAILED|ERROR) (\S+)", done.stdout, re.M)
    if done.returncode != 0 and not failed:
        failed = [f"pytest exit {done.returncode}: {done.stdout[-300:]!r}"]
    return done.returncode, failed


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


def series(label: str, runs: int, tests: list[str], fresh: bool) -> int:
    """``runs`` runs, one line each; returns the count of failed runs."""
    cache = None if fresh else tempfile.mkdtemp(prefix="jgsmc-fault-loop-cache-")
    bad = 0
    try:
        for i in range(runs):
            code, failed = one_run(tests, cache)
            bad += code != 0
            print(f"{label} run {i + 1}/{runs}: exit {code}" + "".join(f"\n  {f}" for f in failed))
            sys.stdout.flush()
    finally:
        if cache is not None:
            shutil.rmtree(cache, ignore_errors=True)
    print(f"{label}: {runs} runs, {bad} failed")
    return bad


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=20, help="runs idle, and again under load")
    parser.add_argument("--busy", type=int, default=2, help="busy processes for the loaded runs")
    parser.add_argument("--fresh-cache", action="store_true", help="a new XLA cache per run")
    parser.add_argument(
        "--series", choices=("both", "idle", "loaded"), default="both", help="which series to run"
    )
    parser.add_argument("tests", nargs="*", default=list(TESTS), help="test files")
    args = parser.parse_args()
    bad = runs = 0
    if args.series != "loaded":
        bad += series("idle", args.runs, args.tests, args.fresh_cache)
        runs += args.runs
    if args.series != "idle":
        with busy(args.busy):
            label = f"loaded ({args.busy} busy processes)"
            bad += series(label, args.runs, args.tests, args.fresh_cache)
        runs += args.runs
    print(f"total: {runs} runs, {bad} failed")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
