"""A batched GSMC rollout of the Panda (7 axes, float64): sample-steps per second,
compile time and peak memory.

    python benchmarks/panda_rollout.py [--batch 1000] [--horizon 10] [--repeats 1] [--solver rk4]
                                       [--xla-loops fused|thunks]

The closed loop of configs/panda.toml's GSMC controller (nominal URDF model; the
true arm with the config's payload and friction), RK4 at the config's dt (1 ms), B
arms whose payload mass, link masses and friction are drawn from
configs/panda-montecarlo.toml's distributions, as ``jit(vmap(rollout))`` with no
trajectory saved (metrics only): what ``jgsmc montecarlo`` runs per chunk, with
the config's solver (``--solver`` overrides it: 'rk4-loop' loops over the four
stages, 'rk4' unrolls them). Compile
time is ``lower()`` + ``compile()``; the run is timed after it (wall and this
process's CPU time; XLA may use several threads); peak memory is the process's
maximum resident set size (``ru_maxrss``) at the end, which includes JAX itself
(printed before compiling too). Pinocchio has no closed-loop rollout to set against
it; benchmarks/spatial.py compares the dynamics kernels themselves.
"""

from __future__ import annotations

import argparse
import os
import platform
import resource
import time
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402

from jgsmc import config as C  # noqa: E402
from jgsmc.config.distributions import parse_distributions  # noqa: E402
from jgsmc.scan import rollout  # noqa: E402
from jgsmc.sim import METHODS, SaveAt, Sim, Solver  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def _rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1000)
    ap.add_argument("--horizon", type=float, default=10.0, help="seconds of simulated time")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--config", default=str(ROOT / "configs" / "panda-montecarlo.toml"))
    ap.add_argument("--solver", choices=METHODS, help="default: the config's [simulation] solver")
    ap.add_argument(
        "--xla-loops",
        choices=["fused", "thunks"],
        default="fused",
        help="XLA:CPU's step loops compiled whole, as jgsmc montecarlo runs this config "
        "(jgsmc.xla_cpu), or XLA's default thunks",
    )
    args = ap.parse_args()
    if args.xla_loops == "fused":
        from jgsmc import xla_cpu

        xla_cpu.enable_fused_loops()  # before JAX starts: XLA reads it once

    cfg = C.load_config(args.config)
    C.apply_precision(cfg)
    plant, scenario, specs = C.build_plant(cfg), C.build_scenario(cfg), C.build_controllers(cfg)
    spec = next(s for s in specs if s.law == "gsmc")
    dists = cfg.sections.get("montecarlo", {}).get("distributions", {})
    sampler = parse_distributions(dists, scenario, "montecarlo.distributions")
    batch = sampler.sample(jax.random.key(0), args.batch)
    dt = cfg.simulation.dt
    steps = round(args.horizon / dt)
    solver = Solver(args.solver) if args.solver else cfg.simulation.solver
    window = min(cfg.simulation.t_window, 0.5 * steps * dt)
    sim = Sim(dt, steps, t_window=window, save=SaveAt(None), solver=solver)

    def run(gains, scenarios):
        def one(s):
            return rollout(plant, spec.controller, gains, s, sim).metrics

        return jax.vmap(one)(scenarios)

    print(
        f"host: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs,"
        f" jax {jax.__version__} on {jax.devices()[0].platform}"
    )
    print(
        f"Panda GSMC rollout: B = {args.batch}, {steps} steps of dt = {dt:g} s, "
        f"float64, {solver.method}"
    )
    print(f"peak RSS before compiling: {_rss_mib():.0f} MiB")
    t0 = time.perf_counter()
    lowered = jax.jit(run).lower(spec.gains, batch)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    print(f"compile: {t2 - t0:.1f} s (trace + lower {t1 - t0:.1f} s, XLA {t2 - t1:.1f} s)")
    for k in range(args.repeats):
        c0, w0 = time.process_time(), time.perf_counter()
        metrics = compiled(spec.gains, batch)
        jax.block_until_ready(metrics)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
        rate = args.batch * steps / wall
        bad = int(jnp.sum(metrics.diverged))
        print(
            f"run {k + 1}: {wall:.1f} s wall, {cpu:.1f} s CPU: {rate:,.0f} sample-steps/s"
            f" ({args.batch * steps / cpu:,.0f} per CPU-second); {bad} of {args.batch} diverged"
        )
    print(f"peak RSS: {_rss_mib():.0f} MiB")


if __name__ == "__main__":
    main()
