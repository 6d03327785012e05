"""Where the test suite's time goes: JAX's compile events summed per test.

    python benchmarks/suite_compile.py -- --all             # the whole suite, as CI runs it
    python benchmarks/suite_compile.py                      # the fast tier (plain pytest)
    python benchmarks/suite_compile.py -- --all tests/test_rollout.py   # one file, in process

Needs the test extra as well as the bench one (``pip install -e '.[test,bench]'``).
Runs ``pytest`` with this file as a plugin in every xdist worker (its child gets
``PYTHONPATH`` set to this folder, so that ``-p suite_compile`` finds it). Each
test appends one JSON line to the log, over its setup, call and teardown (so a
shared fixture counts in the first test that uses it): its wall time, its CPU time (the
worker's and that of the subprocesses it waited for), the seconds JAX spent
tracing, lowering and compiling in it, with the compilation cache's hits and
misses, and each compile of over half a second with its program's name. Then it
prints the sums, the slowest tests, the tests with the most CPU time and the
programs that took the most compile time. What a test's subprocesses compile
counts in its wall and CPU time only.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

LOG_ENV = "JGSMC_SUITE_COMPILE_LOG"
COMPILE = "/jax/core/compile/backend_compile_duration"
TRACE = "/jax/core/compile/jaxpr_trace_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
HITS, MISSES = "/jax/compilation_cache/cache_hits", "/jax/compilation_cache/cache_misses"
PROGRAM_FLOOR = 0.5  # s: a compile at least this long is logged with its program's name

# ---------------------------------------------------------------------------
# The plugin (imported by pytest in each worker)

_acc: dict = {}

if LOG_ENV in os.environ and __name__ != "__main__":
    import jax
    import pytest

    def _duration(event, duration, **kw):
        _acc[event] = _acc.get(event, 0.0) + duration
        if event == COMPILE and duration >= PROGRAM_FLOOR:  # which program took it
            _acc.setdefault("programs", []).append([kw.get("fun_name", "?"), duration])

    def _count(event, **kw):
        _acc[event] = _acc.get(event, 0) + 1

    jax.monitoring.register_event_duration_secs_listener(_duration)
    jax.monitoring.register_event_listener(_count)

    def _cpu() -> float:  # s of CPU: this worker's and its finished subprocesses'
        own, kids = (
            resource.getrusage(resource.RUSAGE_SELF),
            resource.getrusage(resource.RUSAGE_CHILDREN),
        )
        return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime

    # The whole protocol (setup, call, teardown): a module's shared fixture compiles
    # in its first test's setup, and that cost is the file's too.
    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _acc.clear()
        t0, c0 = time.perf_counter(), _cpu()
        yield
        rec = {"test": item.nodeid, "wall": time.perf_counter() - t0, "cpu": _cpu() - c0}
        rec |= {k: _acc.get(k, 0) for k in (COMPILE, TRACE, LOWER, HITS, MISSES)}
        rec["programs"] = _acc.get("programs", [])
        with open(os.environ[LOG_ENV], "a") as f:
            f.write(json.dumps(rec) + "\n")


# ---------------------------------------------------------------------------
# The script


def summary(records: list[dict], top: int = 15) -> str:
    def total(key, rows=records):
        return sum(r[key] for r in rows)

    lines = [
        f"{len(records)} test calls: {total('wall'):.0f} s of call time over the workers; "
        f"backend compile {total(COMPILE):.0f} s, tracing {total(TRACE):.0f} s, "
        f"lowering {total(LOWER):.0f} s; cache {total(HITS)} hits, {total(MISSES)} misses"
    ]
    for floor in (10.0, 20.0):
        rows = [r for r in records if r["wall"] >= floor]
        lines.append(f"tests over {floor:.0f} s: {len(rows)}, {total('wall', rows):.0f} s")
    lines.append(f"slowest {top}: wall, compile, trace + lowering [s]")
    for r in sorted(records, key=lambda r: -r["wall"])[:top]:
        lines.append(f"{r['wall']:7.1f} {r[COMPILE]:7.1f} {r[TRACE] + r[LOWER]:6.1f}  {r['test']}")
    lines.append(f"CPU time, the test's process and its subprocesses: {total('cpu'):.0f} s")
    lines.append(f"most CPU {top}: cpu, wall [s]")
    for r in sorted(records, key=lambda r: -r["cpu"])[:top]:
        lines.append(f"{r['cpu']:7.1f} {r['wall']:7.1f}  {r['test']}")
    by_name: dict = {}
    for r in records:
        for name, secs in r["programs"]:
            n, t, tests = by_name.get(name, (0, 0.0, set()))
            by_name[name] = (n + 1, t + secs, tests | {r["test"].split("::")[0]})
    lines.append(f"programs by compile time (compiles over {PROGRAM_FLOOR} s): compiles, s, files")
    for name, (n, t, tests) in sorted(by_name.items(), key=lambda kv: -kv[1][1])[:top]:
        lines.append(f"{n:5d} {t:7.1f} {len(tests):3d}  {name}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", type=Path, default=Path("runs/suite-compile.jsonl"))
    ap.add_argument("pytest_args", nargs="*", help="after --: passed to pytest")
    args = ap.parse_args(argv)
    args.log.parent.mkdir(parents=True, exist_ok=True)
    args.log.unlink(missing_ok=True)
    here = str(Path(__file__).resolve().parent)
    env = {**os.environ, LOG_ENV: str(args.log.resolve())}
    env["PYTHONPATH"] = os.pathsep.join(p for p in (here, env.get("PYTHONPATH")) if p)
    t0 = time.perf_counter()
    cmd = [sys.executable, "-m", "pytest", "-p", "suite_compile", *args.pytest_args]
    rc = subprocess.run(cmd, env=env).returncode
    wall = time.perf_counter() - t0
    records = [json.loads(line) for line in args.log.read_text().splitlines()]
    print(f"pytest exit {rc} in {wall:.0f} s")
    print(summary(records))
    return rc


if __name__ == "__main__":
    sys.exit(main())
