"""Batched forward dynamics of the Panda (7 axes, float64): jgsmc against Pinocchio.

    python benchmarks/spatial.py [--batch 10000] [--repeats 7] [--no-fences]

jgsmc: ``jit(vmap(spatial.aba))`` and ``jit(vmap(spd_solve(crba, tau - bias)))`` over B
random states, the parameters passed as (unbatched) arguments, not baked in as
constants. Pinocchio (C++): ``pin.aba`` per state in a Python loop; the loop's
Python-call overhead estimated by timing ``pin.integrate(model, q, v)`` (a trivial
call with two vector arguments and a vector result) and subtracted; and its
batched ``pin.abaInParallel`` over a ``ModelPool`` with 1 thread and with every
core. Timings are medians (and minima) over ``--repeats`` rounds, the methods
alternating within each round, all in this one process, as wall time and as this
process's CPU time (XLA may run a batch on several threads); for one core, run
it under ``taskset -c 0``. Compile time is
``lower().compile()`` of each jitted function. ``--no-fences`` traces jgsmc with
``spatial.FENCES = False`` (no materialisation points) to show what they buy.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jgsmc.linalg import spd_solve  # noqa: E402
from jgsmc.plants import library, spatial  # noqa: E402


def _compile(fn, *args):
    t0 = time.perf_counter()
    lowered = jax.jit(fn).lower(*args)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    return compiled, t1 - t0, time.perf_counter() - t1


def _pin_model():
    import pinocchio as pin

    path = library.robots_dir() / "panda_description" / "urdf" / "panda.urdf"
    full = pin.buildModelFromUrdf(str(path))
    locked = [full.getJointId(j) for j in ("panda_finger_joint1", "panda_finger_joint2")]
    return pin, pin.buildReducedModel(full, locked, pin.neutral(full))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--no-fences", action="store_true")
    args = ap.parse_args()
    spatial.FENCES = not args.no_fences
    b = args.batch

    model, params = library.panda()
    rng = np.random.default_rng(0)
    q = rng.uniform(-np.pi, np.pi, (b, model.n))
    dq = rng.normal(0.0, 1.0, (b, model.n))
    tau = rng.normal(0.0, 5.0, (b, model.n))
    qj, dqj, tauj = map(jnp.asarray, (q, dq, tau))

    def aba(p, q, dq, tau):
        return spatial.aba(model, p, q, dq, tau)

    def crba_solve(p, q, dq, tau):
        return spd_solve(spatial.crba(model, p, q), tau - spatial.bias(model, p, q, dq))

    def crba(p, q, dq, tau):
        return spatial.crba(model, p, q)

    jg = {}
    for name, fn in (("aba", aba), ("crba+solve", crba_solve), ("crba", crba)):
        batched = jax.vmap(fn, in_axes=(None, 0, 0, 0))
        compiled, t_lower, t_xla = _compile(batched, params, qj, dqj, tauj)
        jax.block_until_ready(compiled(params, qj, dqj, tauj))
        jg[name] = (compiled, t_lower, t_xla)

    pin, pm = _pin_model()
    pd = pm.createData()
    threads = os.cpu_count() or 1
    pool = pin.ModelPool(pm, threads)
    qt, dqt, taut = (np.asfortranarray(x.T) for x in (q, dq, tau))

    def pin_loop():
        for i in range(b):
            pin.aba(pm, pd, q[i], dq[i], tau[i])

    def pin_trivial():
        for i in range(b):
            pin.integrate(pm, q[i], dq[i])

    timed = {
        f"jgsmc {k}": (lambda c=c: jax.block_until_ready(c(params, qj, dqj, tauj)))
        for k, (c, _, _) in jg.items()
    }
    timed["pinocchio aba, Python loop"] = pin_loop
    timed["pinocchio integrate, Python loop"] = pin_trivial
    timed["pinocchio abaInParallel, 1 thread"] = lambda: pin.abaInParallel(1, pool, qt, dqt, taut)
    timed[f"pinocchio abaInParallel, {threads} threads"] = lambda: pin.abaInParallel(
        threads, pool, qt, dqt, taut
    )
    times = {k: [] for k in timed}
    cpu = {k: [] for k in timed}
    for _ in range(args.repeats):
        for k, f in timed.items():
            t0, c0 = time.perf_counter(), time.process_time()
            f()
            times[k].append(time.perf_counter() - t0)
            cpu[k].append(time.process_time() - c0)

    ref = pin.abaInParallel(1, pool, qt, dqt, taut).T
    err = float(np.abs(np.asarray(jg["aba"][0](params, qj, dqj, tauj)) - ref).max())
    print(f"Panda (7 axes, hand merged), float64, B = {b}, fences={spatial.FENCES}")
    print(
        f"{platform.processor() or platform.machine()}, {threads} cores, jax {jax.__version__},"
        f" pinocchio {pin.__version__}, load average {os.getloadavg()[0]:.1f}"
    )
    print(f"max |ddq_jgsmc - ddq_pinocchio| = {err:.1e}")
    print(
        "compile [s] (trace+lower / XLA):",
        ", ".join(f"{k} {tl:.2f} / {tx:.2f}" for k, (_, tl, tx) in jg.items()),
    )
    print(
        f"{'method':40s} {'median [ms]':>11s} {'min [ms]':>9s} {'M states/s':>10s}"
        f" {'(at min)':>9s} {'M states/CPU-s':>15s}"
    )
    for k, ts in times.items():
        med, cpu_med = float(np.median(ts)), float(np.median(cpu[k]))
        print(
            f"{k:40s} {1e3 * med:11.2f} {1e3 * min(ts):9.2f} {b / med / 1e6:10.3f}"
            f" {b / min(ts) / 1e6:9.3f} {b / cpu_med / 1e6:15.3f}"
        )
    loop, trivial = (
        np.median(times["pinocchio aba, Python loop"]),
        np.median(times["pinocchio integrate, Python loop"]),
    )
    print(
        f"pinocchio aba per state, loop minus trivial-call overhead: "
        f"{1e6 * (loop - trivial) / b:.2f} us ({b / (loop - trivial) / 1e6:.3f} M states/s)"
    )


if __name__ == "__main__":
    main()
