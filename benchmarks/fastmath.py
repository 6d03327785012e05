"""XLA's sin and cos against jgsmc.fastmath.sincos on the CPU, in one run.

    python benchmarks/fastmath.py [--size 1000000] [--repeats 31] [--range 50]

For float64 and float32: ``jit(lambda x: (jnp.sin(x), jnp.cos(x)))`` and
``jit(fastmath.sincos)`` on the same ``--size`` uniform samples in
[-range, range], timed alternately (so both see the same machine load), the
median of ``--repeats`` calls each in ns per element (sin and cos together),
their ratio, and the polynomial's largest error in ulps on those samples:
against NumPy, and for float32 also against the correctly rounded value
(float64 NumPy rounded), since NumPy's own float32 sin is up to 1 ulp off it.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc import fastmath


def ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Distance between a and b in representable numbers (0 and -0 coincide)."""
    bits = np.int64 if a.dtype == np.float64 else np.int32
    lo = np.iinfo(bits).min

    def key(v):
        i = v.view(bits).astype(np.int64)
        return np.where(i < 0, lo - i, i)

    return np.abs(key(a) - key(b))


def seconds(f, x) -> float:
    """Wall time of one call of f on x, until its outputs are ready."""
    start = time.perf_counter()
    jax.block_until_ready(f(x))
    return time.perf_counter() - start


def compare(dtype, size: int, repeats: int, half_range: float) -> None:
    """Time both on one dtype and print the ns/element, ratio and ulp errors."""
    x_np = np.random.default_rng(0).uniform(-half_range, half_range, size).astype(dtype)
    x = jnp.asarray(x_np)
    xla = jax.jit(lambda v: (jnp.sin(v), jnp.cos(v)))
    poly = jax.jit(fastmath.sincos)
    for f in (xla, poly):  # compile and warm up outside the timing
        jax.block_until_ready(f(x))
    times = {"xla": [], "poly": []}
    for _ in range(repeats):
        times["xla"].append(seconds(xla, x))
        times["poly"].append(seconds(poly, x))
    ns = {k: statistics.median(v) / size * 1e9 for k, v in times.items()}
    best = {k: min(v) / size * 1e9 for k, v in times.items()}  # the least disturbed call
    s, c = map(np.asarray, poly(x))
    err_np = max(ulps(s, np.sin(x_np)).max(), ulps(c, np.cos(x_np)).max())
    line = (
        f"{np.dtype(dtype).name}: jnp.sin+jnp.cos {ns['xla']:.2f} ns/elem (min {best['xla']:.2f}), "
        f"fastmath.sincos {ns['poly']:.2f} (min {best['poly']:.2f}), "
        f"ratio {ns['xla'] / ns['poly']:.1f}x (of the minima {best['xla'] / best['poly']:.1f}x); "
        f"max error {err_np} ulp vs NumPy"
    )
    if dtype == np.float32:
        x64 = x_np.astype(np.float64)
        rs, rc = np.sin(x64).astype(dtype), np.cos(x64).astype(dtype)
        line += f", {max(ulps(s, rs).max(), ulps(c, rc).max())} vs correctly rounded"
    print(line, flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--size", type=int, default=1_000_000, help="elements per call")
    parser.add_argument("--repeats", type=int, default=31, help="timed calls of each")
    parser.add_argument("--range", type=float, default=50.0, help="samples in [-range, range]")
    args = parser.parse_args()
    if not 0 < args.range <= fastmath.LIMIT:
        parser.error(f"--range must be in (0, {fastmath.LIMIT:g}], the accurate range")
    jax.config.update("jax_enable_x64", True)  # this script's choice; jgsmc sets no flag
    print(
        f"jax {jax.__version__} on {jax.devices()[0].device_kind}, {os.cpu_count()} cores; "
        f"{args.size} elements in [-{args.range:g}, {args.range:g}], "
        f"median of {args.repeats}",
        flush=True,
    )
    for dtype in (np.float64, np.float32):
        compare(dtype, args.size, args.repeats, args.range)


if __name__ == "__main__":
    main()
