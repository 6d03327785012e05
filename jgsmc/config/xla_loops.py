"""How a ``jgsmc`` command has XLA:CPU run its step loops: fused or on thunks.

XLA reads the choice once, when JAX starts, and loading a config starts JAX; so
this reads the config's TOML itself, before anything else, for
``[simulation] xla_loops``:

- ``"fused"``: every step loop compiled as one function (jgsmc.xla_cpu), faster
  at small batches and for the 2-D tuning gradients
  (docs/performance.md#fused-step-loops);
- ``"thunks"``: XLA's default, a kernel launch per op;
- ``"auto"`` (the default): fused, except where a command differentiates a 3-D
  chain (``tune``, ``compare``, ``pareto`` with ``model`` one of CHAIN_MODELS):
  its gradient's loop body is too large to compile whole in reasonable time
  (docs/performance.md#where-fused-loops-do-not-pay).

Fused loops come with 512-bit vectors (``xla_cpu.VECTOR_WIDTH``), except for
the gradient commands on an arm of more than two joints: the 4-link tuning
gradient with RK4's stages unrolled runs slower with them while its forward
loss runs faster, so those keep XLA's default width. A planar arm whose
stages run as a loop (``solver = "rk4-loop"``, what configs/tune-4link.toml
uses) gets them: that gradient is faster at 512 bits too
(``benchmarks/gradient.py --config configs/tune-4link.toml``,
docs/performance.md#design-notes).

``jgsmc montecarlo`` with fused loops also splits the CPU into one JAX device
per core (``xla_cpu.enable_host_devices``), over which ``simulate`` shards each
chunk: a fused loop runs on one thread, so this is what uses every core
(benchmarks/montecarlo.py's "2 dev" columns). An ``XLA_FLAGS`` that sets
``xla_force_host_platform_device_count`` itself keeps its own.

The environment variable ``JGSMC_XLA_LOOPS=fused|thunks`` overrides the config;
an ``XLA_FLAGS`` that sets the threshold itself overrides both. The results do
not depend on the choice (tests/test_xla_cpu.py), only the time.
"""

from __future__ import annotations

import os
import tomllib
from pathlib import Path

from jgsmc import xla_cpu
from jgsmc.config.errors import ConfigError
from jgsmc.config.schema import CHAIN_MODELS

DIFFERENTIATING = ("tune", "compare", "pareto")
SHARDED = ("montecarlo",)  # commands whose batches are split over one device per core


def choose(command: str, config: Path | None) -> str:
    """'fused' or 'thunks' for ``command`` on ``config``.

    Args:
      command: the subcommand's name.
      config: the config file it will load (None: a built-in 2-D one); an
        unreadable file reads as 'auto' here and gets its one-line error from
        the config loader later.
    """
    env = os.environ.get(xla_cpu.ENV)
    if env is not None:
        if env not in ("fused", "thunks"):
            raise ConfigError(xla_cpu.ENV, f"is '{env}'", "use 'fused' or 'thunks'")
        return env
    raw = _peek(config)
    setting = _table(raw, "simulation").get("xla_loops", "auto")
    if setting in ("fused", "thunks"):
        return setting
    chain = _table(raw, "plant").get("model") in CHAIN_MODELS
    return "thunks" if chain and command in DIFFERENTIATING else "fused"


def apply(command: str, config: Path | None) -> str:
    """Set XLA's loop threshold for this process as :func:`choose` says, if JAX
    has not started yet (a command run inside a process that already computed,
    such as a test or a notebook, keeps that process's setting). Returns the
    choice."""
    how = choose(command, config)
    if how == "fused":
        try:
            xla_cpu.enable_fused_loops(vector_width=vector_width(command, config))
            if command in SHARDED:
                xla_cpu.enable_host_devices()
        except RuntimeError:
            pass
    return how


def vector_width(command: str, config: Path | None) -> int | None:
    """The SIMD width fused loops ask for: ``xla_cpu.VECTOR_WIDTH``, or None (XLA's
    default) for a gradient command on an arm of more than two joints, unless
    it is a planar arm whose RK4 stages run as a loop (``solver = "rk4-loop"``,
    the one such case faster at 512 bits, docs/performance.md#design-notes).

    Args:
      command, config: as in :func:`choose`.
    """
    raw = _peek(config)
    plant, sim = _table(raw, "plant"), _table(raw, "simulation")
    model, mass = plant.get("model", "two_link"), plant.get("mass")
    planar_two = model == "planar" and isinstance(mass, list) and len(mass) <= 2
    small = model == "two_link" or planar_two
    looped = sim.get("solver") == "rk4-loop" and model not in CHAIN_MODELS
    wide = small or looped or command not in DIFFERENTIATING
    return xla_cpu.VECTOR_WIDTH if wide else None


def _table(raw: dict, key: str) -> dict:
    """The TOML table ``key`` of ``raw`` ({} if absent or not a table)."""
    table = raw.get(key)
    return table if isinstance(table, dict) else {}


def _peek(config: Path | None) -> dict:
    if config is None:
        return {}
    from jgsmc.config.limits import read_config_text

    try:  # within the config file's bounds: a FIFO or /dev/zero is not read here either
        return tomllib.loads(read_config_text(Path(config)))
    except (OSError, tomllib.TOMLDecodeError, ValueError, RecursionError):
        return {}
