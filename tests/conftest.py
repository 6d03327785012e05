"""Tests run in float64 (the references are float64) with strict dtype promotion off.

x64 is switched on here, by the test harness, never by importing jgsmc.

JAX's backend is started here too, so that a test calling the ``jgsmc``
command in-process finds it started and leaves XLA's flags as they are
(jgsmc.app.xla_loops): every in-process test runs on XLA's default thunks,
whichever test a worker happens to run first. Tests that need the fused loops
run them in a subprocess (tests/test_xla_cpu.py).
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.devices()
