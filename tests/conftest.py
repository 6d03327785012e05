"""Tests run in float64 (the references are float64) with strict dtype promotion off.

x64 is switched on here, by the test harness, never by importing jgsmc.
"""

import jax

jax.config.update("jax_enable_x64", True)
