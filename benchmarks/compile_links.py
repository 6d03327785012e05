"""Compile time of a planar n-link GSMC rollout, n = 2-7, and its run time at B = 1.

    python benchmarks/compile_links.py [--links 2 3 4 5 6 7] [--solvers rk4 rk4-loop]
                                       [--xla-loops fused thunks]

Each arm is configs/tune-4link.toml's setting grown to n links: model "planar",
the paper's two links, then links of 0.5 kg and 0.2 m (I = m l^2 / 12 + 0.02), the
Section 4.1 uncertainty at every joint, a sinusoid reference a quarter period
apart per joint, GSMC with the config's starting gains, float64, 1 ms steps,
metrics only. Each (n, solver, loops) runs in a fresh process (no compile cache
shared): trace = ``jit(...).lower()``, XLA = ``.compile()``, then the median of
5 runs of a 10 s rollout. 'fused' runs XLA:CPU's step loops compiled whole, as
the jgsmc command does (jgsmc.xla_cpu); 'thunks' is XLA's default.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
STEPS = 10_000


def config_text(n: int, solver: str) -> str:
    mass = [4.8152, 0.7134] + [0.5] * (n - 2)
    length = [0.300, 0.268] + [0.2] * (n - 2)
    com = [x / 2 for x in length]
    inertia = [7.462, 0.106] + [
        m * ell**2 / 12 + 0.02 for m, ell in zip(mass[2:], length[2:], strict=True)
    ]
    phase = [k * 1.5707963267948966 for k in range(n)]
    return f"""
precision = "float64"
[simulation]
dt = 0.001
horizon = {STEPS / 1000}
solver = "{solver}"
[plant]
model = "planar"
mass = {mass}
length = {length}
com = {com}
inertia = {inertia}
[scenario]
q0 = {[0.1] * n}
[scenario.reference]
kind = "sinusoid"
amplitude = 0.17453292519943295
frequency = 1.0
phase = {phase}
[scenario.uncertainty]
mod_amp = 0.1
mod_freq = 3.141592653589793
dist_amp = 0.5
dist_freq = 5.0
[[controller]]
name = "GSMC"
law = "gsmc"
gains = {{ gamma = 5.0, kappa = 5.0, l = 5.0, rho = 5.0, zeta = 0.5 }}
"""


def child(n: int, solver: str) -> dict:
    import jax

    from jgsmc import config as C
    from jgsmc import rollout
    from jgsmc.sim import SaveAt

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / f"arm{n}.toml"
        path.write_text(config_text(n, solver))
        cfg = C.load_config(path)
        C.apply_precision(cfg)
    plant, scn, specs = C.build_plant(cfg), C.build_scenario(cfg), C.build_controllers(cfg)
    spec = specs[0]
    sim = cfg.simulation._replace(save=SaveAt(None))
    fn = jax.jit(lambda g, s: rollout(plant, spec.controller, g, s, sim))
    t0 = time.perf_counter()
    lowered = fn.lower(spec.gains, scn)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    runs = []
    for _ in range(5):
        t = time.perf_counter()
        out = jax.block_until_ready(compiled(spec.gains, scn))
        runs.append(time.perf_counter() - t)
    ise = float(out.metrics.ise.sum())
    return {"trace_s": t1 - t0, "xla_s": t2 - t1, "run_s": statistics.median(runs), "ise": ise}


def spawn(n: int, solver: str, loops: str) -> dict:
    from jgsmc import xla_cpu

    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    env["JAX_PLATFORMS"] = "cpu"
    if loops in ("fused", "fused-256"):  # fused-256: at XLA's default vector width
        width = None if loops == "fused-256" else xla_cpu.VECTOR_WIDTH
        env["XLA_FLAGS"] = xla_cpu.fused_loops_flag(vector_width=width)
    cmd = [sys.executable, __file__, "--child", str(n), solver]
    out = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=ROOT)
    if out.returncode:
        raise SystemExit(f"n={n} {solver} {loops}: {out.stderr.strip().splitlines()[-1:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--links", type=int, nargs="+", default=[2, 3, 4, 5, 6, 7])
    p.add_argument("--solvers", nargs="+", default=["rk4", "rk4-loop"])
    p.add_argument(
        "--xla-loops",
        nargs="+",
        choices=["fused", "fused-256", "thunks"],
        default=["fused", "thunks"],
        help="fused (512-bit vectors, as the jgsmc command), fused-256, thunks",
    )
    p.add_argument("--child", nargs=2, help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.child:
        print(json.dumps(child(int(args.child[0]), args.child[1])))
        return
    print("| n | solver | XLA:CPU loops | trace [s] | XLA compile [s] | total [s] "
          "| 10 s rollout, B = 1 [ms] | µs / step |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|")
    for n in args.links:
        for solver in args.solvers:
            for loops in args.xla_loops:
                r = spawn(n, solver, loops)
                total = r["trace_s"] + r["xla_s"]
                print(
                    f"| {n} | {solver} | {loops} | {r['trace_s']:.1f} | {r['xla_s']:.1f} | "
                    f"{total:.1f} | {1e3 * r['run_s']:.1f} | {1e6 * r['run_s'] / STEPS:.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()
