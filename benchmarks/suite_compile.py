"""Where the test suite's time goes: JAX's compile events summed per test.

    python benchmarks/suite_compile.py                      # the whole suite, as CI runs it
    python benchmarks/suite_compile.py -- tests/test_rollout.py -n 0

Needs the test extra as well as the bench one (``pip install -e '.[test,bench]'``).
Runs ``pytest`` with this file as a plugin in every xdist worker (its child gets
``PYTHONPATH`` set to this folder, so that ``-p suite_compile`` finds it). Each
test call appends one JSON line to the log: its wall time and the seconds JAX
spent tracing, lowering and compiling in it, with the compilation cache's hits
and misses. Then it prints the sums and the slowest tests. Subprocesses a test
starts are not seen: their time counts in the test's wall time only.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

LOG_ENV = "JGSMC_SUITE_COMPILE_LOG"
COMPILE = "/jax/core/compile/backend_compile_duration"
TRACE = "/jax/core/compile/jaxpr_trace_duration"
LOWER = "/jax/core/compile/jaxpr_to_mlir_module_duration"
HITS, MISSES = "/jax/compilation_cache/cache_hits", "/jax/compilation_cache/cache_misses"

# ---------------------------------------------------------------------------
# The plugin (imported by pytest in each worker)

_acc: dict = {}

if LOG_ENV in os.environ and __name__ != "__main__":
    import jax
    import pytest

    def _duration(event, duration, **kw):
        _acc[event] = _acc.get(event, 0.0) + duration

    def _count(event, **kw):
        _acc[event] = _acc.get(event, 0) + 1

    jax.monitoring.register_event_duration_secs_listener(_duration)
    jax.monitoring.register_event_listener(_count)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_call(item):
        _acc.clear()
        t0 = time.perf_counter()
        yield
        rec = {"test": item.nodeid, "wall": time.perf_counter() - t0}
        rec |= {k: _acc.get(k, 0) for k in (COMPILE, TRACE, LOWER, HITS, MISSES)}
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
