"""Where a batched GSMC RK4 step's time goes, against numba in the same process.

    python benchmarks/hotpath.py [--batch 1000 10000] [--steps 200] [--rounds 5]
                                 [--precision float64]

For each B, timed alternately in this one process (so all see the same load),
the median of --rounds calls each, in sample-steps per CPU-second and per
wall-second:

- ``evaluate``: ``jgsmc.montecarlo.evaluate`` on the paper scenario with every
  leaf batched (what benchmarks/montecarlo.py times);
- ``evaluate, varying mass``: the same with ``varying`` marking only
  ``uncertainty.mass_offset`` as sampled, so the reference, the nominal model
  and the time-varying disturbance are computed once per step, not per sample;
- ``numba``: benchmarks/peers.numba_rk4 (float64, prange over the samples);
- ``peer under jax``: benchmarks/peers.field traced by JAX per scalar with
  ``jgsmc.fastmath`` sin/cos (the form the kernels aim at).

And, from the optimised HLO of the ``evaluate`` program's loop body
(``jgsmc.hlo``): kernels per RK4 step and the elementwise ops they execute
per sample (fusion bodies included, so an op XLA copied into several loops
counts once per copy). The step's cost follows the ops, not the kernels.
"""

from __future__ import annotations

import argparse
import statistics
import time
from functools import partial


def _timed(fn) -> tuple[float, float]:
    """(CPU seconds, wall seconds) of one call."""
    c, w = time.process_time(), time.perf_counter()
    fn()
    return time.process_time() - c, time.perf_counter() - w


def _programs(batch, steps, precision):
    """name -> (jitted callable, its arguments) for one batch size."""
    import jax
    import jax.numpy as jnp
    import numpy as np
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    import jgsmc as J
    from jgsmc import fastmath
    from jgsmc import montecarlo as mc

    dtype = jnp.dtype(precision)
    cast = lambda a: a.astype(dtype) if jnp.issubdtype(a.dtype, jnp.floating) else a  # noqa: E731
    scn, gains = jax.tree.map(cast, J.paper_scenario()), jax.tree.map(cast, J.paper_gsmc_gains())
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), scn)
    sim = J.Sim(dt=1e-3, steps=steps)
    mass_only = jax.tree.map(lambda _: False, scn)
    mass_only = mass_only._replace(uncertainty=mass_only.uncertainty._replace(mass_offset=True))

    def evaluate(varying):
        return lambda s: mc.evaluate(J.TWO_LINK, J.GSMC(), gains, s, sim, varying=varying)

    true, shared, x0 = peers.parameters(jax.device_get(batched), jax.device_get(gains))
    T, S, X0 = (jnp.asarray(a, dtype) for a in (true.T, shared, x0.T))

    class _Math:  # peers.field's np: jax.numpy with the polynomial sin/cos
        sin, cos = staticmethod(fastmath.sin), staticmethod(fastmath.cos)

        def __getattr__(self, name):
            return getattr(jnp, name)

    def peer(T, S, X0):
        dt = 1e-3

        def f(t, x):
            peers.np = _Math()  # traced with jax.numpy; numba's copy keeps NumPy
            try:
                return jnp.stack(peers.field(t, x, T, S))
            finally:
                peers.np = np

        return peers.rk4_scan(f, X0, steps, dt)

    return {
        "evaluate": (evaluate(None), (batched,)),
        "evaluate, varying mass": (evaluate(mass_only), (batched,)),
        "peer under jax": (jax.jit(peer), (T, S, X0)),
    }, peers.parameters(jax.device_get(batched), jax.device_get(gains))


def _one_arm():
    import jax
    import jax.numpy as jnp

    import jgsmc as J

    scn = jax.tree.map(lambda a: jnp.asarray(a)[None], J.paper_scenario())
    return jax.device_get(scn), jax.device_get(J.paper_gsmc_gains())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[1000, 10000])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--precision", choices=("float64", "float32"), default="float64")
    args = p.parse_args()
    import jax

    jax.config.update("jax_enable_x64", True)
    import peers

    from jgsmc.hlo import loop_body_kernels, loop_body_ops

    kernel = peers.numba_rk4_kernel()
    peers.numba_rk4(kernel, *peers.parameters(*_one_arm()), 1e-3, 1)  # compile it now
    print(f"jax {jax.__version__}, {args.precision}, {args.steps} steps, median of {args.rounds}")
    for batch in args.batch:
        progs, (true, shared, x0) = _programs(batch, args.steps, args.precision)
        runs = {}
        for name, (fn, fargs) in progs.items():
            compiled = jax.jit(fn).lower(*fargs).compile()
            hlo = compiled.as_text()
            kernels, ops = sum(loop_body_kernels(hlo).values()), sum(loop_body_ops(hlo).values())
            print(f"B = {batch} {name}: {kernels} kernels, {ops} ops per RK4 step")
            runs[name] = lambda c=compiled, a=fargs: jax.block_until_ready(c(*a))
        runs["numba"] = partial(peers.numba_rk4, kernel, true, shared, x0, 1e-3, args.steps)
        times = {name: [] for name in runs}
        for fn in runs.values():
            fn()
        for _ in range(args.rounds):  # alternated, so every program sees the same load
            for name, fn in runs.items():
                times[name].append(_timed(fn))
        work = batch * args.steps
        base = statistics.median(c for c, _ in times["numba"])
        base_wall = statistics.median(w for _, w in times["numba"])
        for name, ts in times.items():
            cpu, wall = statistics.median(c for c, _ in ts), statistics.median(w for _, w in ts)
            print(
                f"B = {batch} {name:24s} {work / cpu / 1e6:7.2f} M/CPU-s"
                f" ({base / cpu:4.2f} x numba)  {work / wall / 1e6:7.2f} M/s wall"
                f" ({base_wall / wall:4.2f} x numba)"
            )


if __name__ == "__main__":
    main()
