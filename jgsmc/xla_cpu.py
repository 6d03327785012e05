"""XLA:CPU's fused while loops: a rollout's step loop compiled as one function.

XLA:CPU runs a compiled program as a sequence of thunks, one per fused kernel,
and a ``lax.scan`` as a while thunk that launches every kernel of its body once
per step: about 0.1 µs each, so a GSMC step of 150 kernels costs some 12 µs at
B = 1 however little arithmetic it does (docs/performance.md). XLA can instead
hoist a while loop whose body accesses fewer than
``xla_cpu_small_while_loop_byte_threshold`` bytes into one call compiled as a
whole, with no launch per kernel. The default threshold is small enough to
leave every rollout of this project on thunks; raised, the same programs give
the same results (tests/test_xla_cpu.py) several times faster at small batches
(docs/performance.md).

The option is process-wide and read once, when JAX starts its CPU backend, so it
cannot be set per ``jit``; importing jgsmc never sets it. Call
:func:`enable_fused_loops` before the first JAX computation, or put
:func:`fused_loops_flag`'s text in ``XLA_FLAGS`` yourself. The ``jgsmc`` command
calls it unless ``JGSMC_XLA_LOOPS=thunks`` or ``XLA_FLAGS`` already chooses.

Hoisted loops run on one thread each: at B = 10 000 a study on one device is
slower on the wall clock than on thunks (which spread a kernel over cores), and
faster per CPU-second; shard it over one device per core
(``--xla_force_host_platform_device_count``) to use every core.
"""

from __future__ import annotations

import os
import sys

OPTION = "xla_cpu_small_while_loop_byte_threshold"
EXTRA = "--xla_backend_extra_options="
# Larger than any loop body's bytes here (B = 10 000 of the 2-link arm: ~130 MB).
THRESHOLD = 10**9
ENV = "JGSMC_XLA_LOOPS"  # 'thunks': the jgsmc command leaves XLA's default


def fused_loops_flag(threshold: int = THRESHOLD) -> str:
    """The ``XLA_FLAGS`` entry that hoists loops under ``threshold`` bytes.

    Args:
      threshold: bytes a loop body may access per iteration and still be
        compiled as one function; 0 turns the hoisting off.
    """
    if not isinstance(threshold, int) or isinstance(threshold, bool) or threshold < 0:
        raise ValueError(f"threshold: a whole number of bytes >= 0, got {threshold!r}")
    return f"{EXTRA}{OPTION}={threshold}"


def chosen_threshold(xla_flags: str | None = None) -> int | None:
    """The threshold ``XLA_FLAGS`` sets (default: this process's), or None.

    Args:
      xla_flags: the text to read; None reads ``os.environ["XLA_FLAGS"]``.
    """
    flags = os.environ.get("XLA_FLAGS", "") if xla_flags is None else xla_flags
    for token in flags.split():
        if token.startswith(EXTRA):
            for entry in token.removeprefix(EXTRA).split(","):
                key, _, value = entry.partition("=")
                if key == OPTION and value.strip().isdigit():
                    return int(value)
    return None


def with_fused_loops(xla_flags: str, threshold: int = THRESHOLD) -> str:
    """``xla_flags`` with the threshold added, other backend options kept.

    An ``XLA_FLAGS`` that already sets the threshold is returned unchanged: an
    explicit setting is the caller's.

    Args:
      xla_flags: an ``XLA_FLAGS`` value (may be empty).
      threshold: as in :func:`fused_loops_flag`.
    """
    entry = fused_loops_flag(threshold).removeprefix(EXTRA)
    if chosen_threshold(xla_flags) is not None:
        return xla_flags
    tokens = xla_flags.split()
    for i, token in enumerate(tokens):
        if token.startswith(EXTRA):  # one map flag: append to its entries
            tokens[i] = f"{token.rstrip(',')},{entry}"
            return " ".join(tokens)
    return " ".join(tokens + [EXTRA + entry])


def enable_fused_loops(threshold: int = THRESHOLD) -> bool:
    """Set the threshold in ``XLA_FLAGS`` for this process, before JAX starts.

    Returns True when this call set it, False when ``XLA_FLAGS`` already chose
    a threshold (the caller's setting stays).

    Args:
      threshold: as in :func:`fused_loops_flag`.

    Raises:
      RuntimeError: JAX's backend has started, so XLA has read its flags.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if chosen_threshold(flags) is not None:
        return False
    xb = sys.modules.get("jax._src.xla_bridge")  # not loaded: JAX cannot have started
    if xb is not None and xb.backends_are_initialized():  # no public query of this exists
        raise RuntimeError(
            "enable_fused_loops: JAX's backend has already started; call it before the "
            f"first JAX computation, or run with XLA_FLAGS='{fused_loops_flag(threshold)}'"
        )
    os.environ["XLA_FLAGS"] = with_fused_loops(flags, threshold)
    return True
