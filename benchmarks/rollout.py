"""Compile time and run time of the paper's 10 s rollout (dt = 1 ms) per controller.

    python benchmarks/rollout.py [--repeats 15] [--steps 10000] [--precision float64]
                                 [--xla-loops fused|thunks]

Each law runs the paper scenario (Section 4.1 uncertainty) through one jitted
rollout. Compile time is the first call (trace + XLA compile); run time is
the median of ``--repeats`` calls after it. The peer measured in the same run
is the same rollout of a zero-torque arm (``passive``): the ratio to it is
what each control law costs on top of integrating the arm itself, and is
stable on a noisy shared machine where absolute times are not.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

import jax


def laws():
    import jgsmc as J
    from jgsmc.controllers import NoGains, Passive

    return {
        "passive (peer)": (Passive(), NoGains()),
        "ideal": (J.Ideal(), J.paper_ideal_gains()),
        "gsmc": (J.GSMC(), J.paper_gsmc_gains()),
        "smc": (J.SMC(), J.paper_smc_gains()),
        "robust": (J.Robust(), J.paper_robust_gains()),
        "ctc_pd": (J.ComputedTorquePD(), J.default_pd_gains()),
    }


def cast(tree, dtype):
    import jax.numpy as jnp

    return jax.tree.map(
        lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, tree
    )


def time_law(ctrl, gains, scn, steps, repeats, save_every):
    import jgsmc as J

    def run():
        r = J.rollout(
            J.TWO_LINK, ctrl, gains, scn, J.Sim(dt=1e-3, steps=steps, save=J.SaveAt(save_every))
        )
        return jax.block_until_ready(r)

    t0 = time.perf_counter()
    run()
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), min(times)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=15)
    ap.add_argument("--steps", type=int, default=10_000)
    ap.add_argument("--save-every", type=int, default=10, help="0: keep no trajectory")
    ap.add_argument("--precision", choices=["float64", "float32"], default="float64")
    ap.add_argument(
        "--xla-loops",
        choices=["fused", "thunks"],
        default="fused",
        help="XLA:CPU's step loops compiled whole, as the jgsmc command runs them "
        "(jgsmc.xla_cpu), or XLA's default thunks",
    )
    args = ap.parse_args(argv)
    if args.xla_loops == "fused":
        from jgsmc import xla_cpu

        xla_cpu.enable_fused_loops()  # before JAX starts: XLA reads it once
    jax.config.update("jax_enable_x64", args.precision == "float64")
    import jax.numpy as jnp

    import jgsmc as J

    dtype = jnp.float64 if args.precision == "float64" else jnp.float32
    scn = cast(J.paper_scenario(), dtype)
    save_every = args.save_every or None
    print(
        f"# rollout benchmark: {args.steps} steps of 1 ms, {args.precision}, "
        f"save_every={save_every}, {args.repeats} repeats, XLA:CPU loops {args.xla_loops}"
    )
    cpu = platform.processor() or platform.machine()
    print(f"# jax {jax.__version__}, {jax.devices()[0].platform}, {cpu}")
    print("| law | compile [s] | median run [ms] | min run [ms] | us / step | x passive |")
    print("|---|---:|---:|---:|---:|---:|")
    peer = None
    for name, (ctrl, gains) in laws().items():
        c, med, best = time_law(ctrl, cast(gains, dtype), scn, args.steps, args.repeats, save_every)
        peer = med if peer is None else peer
        print(
            f"| {name} | {c:.2f} | {1e3 * med:.1f} | {1e3 * best:.1f} | "
            f"{1e6 * med / args.steps:.2f} | {med / peer:.2f} |",
            flush=True,
        )


if __name__ == "__main__":
    main()
