"""XLA:CPU's fused while loops: a rollout's step loop compiled as one function.

XLA:CPU runs a compiled program as a sequence of thunks, one per fused kernel,
and a ``lax.scan`` as a while thunk that launches every kernel of its body once
per step, so at small batches a step costs its kernels' launches however little
arithmetic it does (docs/performance.md#fused-step-loops). XLA can instead
hoist a while loop whose body accesses fewer than
``xla_cpu_small_while_loop_byte_threshold`` bytes into one call compiled as a
whole, with no launch per kernel. The default threshold is small enough to
leave every rollout of this project on thunks; raised, the same programs give
the same results (tests/test_xla_cpu.py) faster at small batches, with no launch
per kernel (docs/performance.md#fused-step-loops).

The option is process-wide and read once, when JAX starts its CPU backend, so it
cannot be set per ``jit``; importing jgsmc never sets it. Call
:func:`enable_fused_loops` before the first JAX computation, or put
:func:`fused_loops_flag`'s text in ``XLA_FLAGS`` yourself. The ``jgsmc`` command
calls it unless ``JGSMC_XLA_LOOPS=thunks`` or ``XLA_FLAGS`` already chooses.

The same settings ask LLVM for 512-bit vectors (``xla_cpu_prefer_vector_width``,
XLA's default 256): on a CPU with AVX-512 every batched kernel then works on 8
float64 or 16 float32 lanes at a time, the same results bit for bit, for
fewer instructions per batched op (docs/performance.md#how-to-read-it measures
the study and the gradient); on a CPU without it the preference has no effect.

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
WIDTH = "--xla_cpu_prefer_vector_width="
DEVICES = "--xla_force_host_platform_device_count="
VECTOR_WIDTH = 512  # bits; LLVM uses at most what the CPU has


def _whole(name: str, value, low: int) -> None:
    if not isinstance(value, int) or isinstance(value, bool) or value < low:
        raise ValueError(f"{name}: a whole number >= {low}, got {value!r}")


def fused_loops_flag(threshold: int = THRESHOLD, vector_width: int | None = VECTOR_WIDTH) -> str:
    """The ``XLA_FLAGS`` text that hoists loops under ``threshold`` bytes.

    Args:
      threshold: bytes a loop body may access per iteration and still be
        compiled as one function; 0 turns the hoisting off.
      vector_width: the SIMD width [bits] LLVM is asked to prefer; None leaves
        XLA's default (256).
    """
    _whole("threshold", threshold, 0)
    flag = f"{EXTRA}{OPTION}={threshold}"
    if vector_width is None:
        return flag
    _whole("vector_width", vector_width, 64)
    return f"{flag} {WIDTH}{vector_width}"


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


def with_fused_loops(
    xla_flags: str, threshold: int = THRESHOLD, vector_width: int | None = VECTOR_WIDTH
) -> str:
    """``xla_flags`` with the threshold (and vector width) added, other options kept.

    An ``XLA_FLAGS`` that already sets the threshold is returned unchanged, and
    one that sets the vector width keeps its own: an explicit setting is the
    caller's.

    Args:
      xla_flags: an ``XLA_FLAGS`` value (may be empty).
      threshold, vector_width: as in :func:`fused_loops_flag`.
    """
    entry = fused_loops_flag(threshold, None).removeprefix(EXTRA)
    if chosen_threshold(xla_flags) is not None:
        return xla_flags
    tokens = xla_flags.split()
    for i, token in enumerate(tokens):
        if token.startswith(EXTRA):  # one map flag: append to its entries
            tokens[i] = f"{token.rstrip(',')},{entry}"
            break
    else:
        tokens.append(EXTRA + entry)
    if vector_width is not None and WIDTH not in xla_flags:
        _whole("vector_width", vector_width, 64)
        tokens.append(f"{WIDTH}{vector_width}")
    return " ".join(tokens)


def enable_fused_loops(threshold: int = THRESHOLD, vector_width: int | None = VECTOR_WIDTH) -> bool:
    """Set the threshold (and vector width) in ``XLA_FLAGS``, before JAX starts.

    Returns True when this call set it, False when ``XLA_FLAGS`` already chose
    a threshold (the caller's setting stays).

    Args:
      threshold, vector_width: as in :func:`fused_loops_flag`.

    Raises:
      RuntimeError: JAX's backend has started, so XLA has read its flags.
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if chosen_threshold(flags) is not None:
        return False
    _refuse_if_started(fused_loops_flag(threshold, vector_width))
    os.environ["XLA_FLAGS"] = with_fused_loops(flags, threshold, vector_width)
    return True


def _refuse_if_started(flag: str) -> None:
    xb = sys.modules.get("jax._src.xla_bridge")  # not loaded: JAX cannot have started
    if xb is not None and xb.backends_are_initialized():  # no public query of this exists
        raise RuntimeError(
            "JAX's backend has already started, so XLA has read its flags; set them before "
            f"the first JAX computation, or run with XLA_FLAGS='{flag}'"
        )


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def enable_host_devices(count: int | None = None) -> bool:
    """Split the CPU into ``count`` JAX devices (default: one per usable core).

    A fused loop runs on one thread, so a batch sharded over one host device
    per core (``jgsmc.montecarlo.simulate`` shards over ``jax.devices()``) is
    what uses every core on the wall clock. Returns False, changing nothing,
    when ``XLA_FLAGS`` already sets a device count or ``count`` is 1.

    Args:
      count: devices; None: ``usable_cores()``.

    Raises:
      RuntimeError: JAX's backend has started.
    """
    count = usable_cores() if count is None else count
    _whole("count", count, 1)
    flags = os.environ.get("XLA_FLAGS", "")
    if DEVICES in flags or count == 1:
        return False
    _refuse_if_started(f"{DEVICES}{count}")
    os.environ["XLA_FLAGS"] = f"{flags} {DEVICES}{count}".strip()
    return True
