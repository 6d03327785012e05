"""Counting what XLA compiled: the fused kernels of each loop body in optimised HLO.

Used by the kernel-count test (tests/test_kernel_census.py) and the census of
benchmarks/kernels.py: the per-scalar hot path is judged by how few loops an
RK4 step becomes, which this reads from ``jax.jit(f).lower(...).compile().as_text()``.
"""

from __future__ import annotations

import collections
import re

_NOT_KERNELS = ("get-tuple-element", "constant", "tuple", "parameter")


def while_bodies(hlo: str) -> list[collections.Counter]:
    """Kernels of each while loop's body, in the order of the HLO text.

    Args:
        hlo: optimised HLO text (``Compiled.as_text()``).

    Returns:
        One ``Counter`` per while loop: {(instruction name without its number,
        result shape): count}.
    """
    comps, current = {}, None
    for line in hlo.splitlines():
        m = re.match(r"^(?:ENTRY )?%?([\w.\-]+) .*\{$", line)
        if m and not line.startswith(" "):
            current = comps.setdefault(m.group(1), [])
        elif current is not None:
            current.append(line)
    out = []
    for body in re.findall(r"while\(.*?body=%?([\w.\-]+)", hlo):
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


__all__ = ["loop_body_kernels", "while_bodies"]
