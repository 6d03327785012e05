"""Counting what XLA compiled: the fused kernels of each loop body in optimised HLO.

Used by the kernel-count test (tests/test_kernel_census.py) and the census of
benchmarks/kernels.py: the per-scalar hot path is judged by how few loops an
RK4 step becomes, which this reads from ``jax.jit(f).lower(...).compile().as_text()``.
"""

from __future__ import annotations

import collections
import re

_NOT_KERNELS = ("get-tuple-element", "constant", "tuple", "parameter")


def _computations(hlo: str) -> dict[str, list[str]]:
    """The instruction lines of each computation of the HLO text, by name."""
    comps, current = {}, None
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m and not line.startswith(" "):
            current = comps.setdefault(m.group(1), [])
        elif current is not None:
            current.append(line)
    return comps


_INSTRUCTION = re.compile(r"\s*(?:ROOT )?%?([\w.\-]+) = (\S+) (\w[\w\-]*)\((.*)")
_NOT_OPS = _NOT_KERNELS + ("bitcast", "broadcast", "reshape")
_BODY = re.compile(r"while\(.*?body=%?([\w.\-]+)")  # each while loop's body computation


def _ops(comps: dict[str, list[str]], name: str) -> collections.Counter:
    """Ops of a computation, with those of the fusions it calls (transitively)."""
    ops = collections.Counter()
    for line in comps[name]:
        m = _INSTRUCTION.match(line)
        if not m:
            continue
        if m.group(3) == "fusion":
            ops += _ops(comps, re.search(r"calls=%?([\w.\-]+)", line).group(1))
        elif m.group(3) not in _NOT_OPS:
            ops[m.group(3)] += 1
    return ops


def loop_body_ops(hlo: str) -> collections.Counter:
    """The ops the first while loop's body executes per element: {op: count}.

    Every kernel's fused computation is counted in full, so an op that XLA
    copied into several kernels counts once per copy: with the kernel count,
    this says whether a step's cost is its loops or the work inside them.
    Layout ops (bitcast, broadcast, reshape) are left out, and so are the
    kernels with a scalar result where others are batched (they run once per
    step, not per sample: the leaves a study does not vary)."""
    comps = _computations(hlo)
    kernels = _kernels(comps, _BODY.findall(hlo)[0])
    batched = [m for m in kernels if not re.match(r"\w+\[\]", m.group(2))]
    return _kernel_ops(comps, batched or kernels)  # scalar kernels: once per step


def _kernels(comps: dict[str, list[str]], body: str) -> list[re.Match]:
    return [m for m in map(_INSTRUCTION.match, comps[body]) if m]


def _kernel_ops(comps: dict[str, list[str]], kernels: list[re.Match]) -> collections.Counter:
    """The ops of these kernels, each fusion's computation counted in full."""
    ops = collections.Counter()
    for m in kernels:
        if m.group(3) == "fusion":
            ops += _ops(comps, re.search(r"calls=%?([\w.\-]+)", m.group(4)).group(1))
        elif m.group(3) not in _NOT_OPS:
            ops[m.group(3)] += 1
    return ops


def while_body_ops(hlo: str) -> list[collections.Counter]:
    """The elementwise ops of each while loop's body, counted as ``loop_body_ops``
    counts the first one (fused copies included), in the order of the HLO text."""
    comps = _computations(hlo)
    return [_kernel_ops(comps, _kernels(comps, body)) for body in _BODY.findall(hlo)]


def while_bodies(hlo: str) -> list[collections.Counter]:
    """Kernels of each while loop's body, in the order of the HLO text.

    Args:
        hlo: optimised HLO text (``Compiled.as_text()``).

    Returns:
        One ``Counter`` per while loop: {(instruction name without its number,
        result shape): count}.
    """
    comps = _computations(hlo)
    out = []
    for body in _BODY.findall(hlo):
        kernels = collections.Counter()
        for line in comps[body]:
            m = re.match(r"\s*%?([\w.\-]+) = (\S+) (\w[\w\-]*)\(", line)
            if m and m.group(3) not in _NOT_KERNELS:
                kernels[(re.sub(r"[.\d]+$", "", m.group(1)), m.group(2).split("{")[0])] += 1
        out.append(kernels)
    return out


def loop_body_kernels(hlo: str) -> collections.Counter:
    """Kernels of the first while loop's body (a rollout's scan over RK4 steps)."""
    return while_bodies(hlo)[0]


__all__ = ["loop_body_kernels", "loop_body_ops", "while_bodies", "while_body_ops"]
