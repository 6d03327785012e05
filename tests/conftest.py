"""The test harness: float64, fused step loops, and one compilation cache per run.

- x64 is switched on here, by the test harness, never by importing jgsmc.
- XLA:CPU runs the in-process tests' step loops fused (jgsmc.xla_cpu), as the
  ``jgsmc`` command runs them. The suite is bound by compile time, and over
  the suite fused loops take less backend compilation than thunks
  (docs/performance.md#design-notes, ``benchmarks/suite_compile.py``). XLA's
  default thunks, what a library caller gets without
  :func:`jgsmc.xla_cpu.enable_fused_loops`, give the same rollouts, studies
  and gradients (tests/test_xla_cpu.py, in fresh processes on each);
  ``JGSMC_XLA_LOOPS=thunks pytest --all`` runs the whole suite on them.
- JAX's backend is started here, so that a test calling the ``jgsmc`` command
  in-process finds it started and leaves XLA's flags as they are
  (jgsmc.config.xla_loops). ``XLA_FLAGS`` is then put back as it was, so
  subprocesses choose their own loops as a user's command would.
- A persistent compilation cache (a temporary folder) is shared by the
  pytest-xdist workers, and another by the commands they start, so a program
  compiled by one process is read by the others. Both are removed at the end
  of the run.
"""

from __future__ import annotations

import os
import shutil
import tempfile

import jax
import pytest

from jgsmc import xla_cpu

_ROOT_ENV = "JGSMC_TESTS_XLA_CACHE"
_OWN_CACHE = _ROOT_ENV not in os.environ  # the first process of the run makes the folder
if _OWN_CACHE:
    os.environ[_ROOT_ENV] = tempfile.mkdtemp(prefix="jgsmc-tests-xla-cache-")
# Two caches. JAX keys an entry on the XLA_FLAGS in the environment when it
# compiles, and the in-process tests compile fused with that variable put back
# (below): their entries would read as a thunks process's. So they have their
# own folder, and the commands the tests start (keyed on their own flags) another.
_root = os.environ[_ROOT_ENV]
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.path.join(_root, "commands")
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"
jax.config.update("jax_compilation_cache_dir", os.path.join(_root, "in-process"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

jax.config.update("jax_enable_x64", True)

_flags = os.environ.get("XLA_FLAGS")
if os.environ.get(xla_cpu.ENV) != "thunks":
    xla_cpu.enable_fused_loops()
jax.devices()
# The flags the in-process tests run under, for a test whose command must compute
# as they do (tests/test_app_interrupt.py's resumed run).
os.environ["JGSMC_TESTS_XLA_FLAGS"] = os.environ.get("XLA_FLAGS", "")
if _flags is None:
    os.environ.pop("XLA_FLAGS", None)
else:
    os.environ["XLA_FLAGS"] = _flags


def pytest_unconfigure(config):
    if _OWN_CACHE:  # the workers inherit the folder's variable, so only its maker
        shutil.rmtree(_root, ignore_errors=True)


# Test tiers (docs/architecture.md#tests). Plain ``pytest`` runs the fast tier, in
# this process: unit tests of small programs. ``pytest --all`` runs every test, the
# slow tier (marked ``slow``: whole commands, big programs, long horizons) included,
# in parallel worker processes; it is what CI runs. ``-m`` still selects as usual.
def pytest_addoption(parser):
    parser.addoption(
        "--all",
        action="store_true",
        dest="all_tiers",
        help="run every test (the fast and the slow tier) in worker processes: what CI runs",
    )


@pytest.hookimpl(tryfirst=True)  # before xdist reads -n (conftest hooks run first)
def pytest_cmdline_main(config):
    if not (config.option.all_tiers and config.pluginmanager.hasplugin("xdist")):
        return  # -p no:xdist: --all in this process
    if config.option.numprocesses is None and not hasattr(config, "workerinput"):
        config.option.numprocesses = "auto"  # (an xdist worker runs as it is told)
        config.option.maxprocesses = config.option.maxprocesses or 4


def pytest_collection_modifyitems(config, items):
    if config.option.all_tiers or config.option.markexpr:
        return
    slow = [item for item in items if item.get_closest_marker("slow")]
    if slow:
        config.hook.pytest_deselected(items=slow)
        items[:] = [item for item in items if not item.get_closest_marker("slow")]


def pytest_report_header(config):
    if not (config.option.all_tiers or config.option.markexpr):
        return "tier: fast (tests marked slow are deselected; pytest --all runs every test)"
