"""What a law written in plain jax.numpy costs against the built-in per-scalar one.

    python benchmarks/plain_arrays.py [--batch 1 1000 10000] [--rounds 5]
    python benchmarks/plain_arrays.py --baseline /path/to/checkout-of-the-commit-before

Default: ``jgsmc.montecarlo.evaluate`` of the paper's loop (Section 4.1
uncertainty, RK4 at dt = 1 ms, float64, XLA:CPU loops fused as the ``jgsmc``
command runs them) with the built-in ``GSMC()`` and with examples/plain_gsmc.py
(the same law in plain jax.numpy, which the rollout hands stacked arrays:
jgsmc.boundary), both on the built-in TWO_LINK; ``--arm`` adds the built-in
GSMC on examples/two_link_arm.py (a plain-array arm). Per batch size the
variants are timed alternately, ``--rounds`` times after a warm-up call, in
this one process; the table gives the median ns per sample-step and the
ratio to the built-in.

``--baseline TREE``: the built-in kernels against another checkout. First
whether the programs are the same: the StableHLO (without debug locations) of
the built-in GSMC's rollout, its ``montecarlo.evaluate`` at B = 1000 and its
gradient, lowered in each tree (a fresh process with PYTHONPATH set to it),
compared by hash. Then the ``jgsmc f64`` row of benchmarks/montecarlo.py (its
worker, in fresh processes), this tree and TREE alternately, ``--rounds``
times each; the median throughput of each and their ratio.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import time
from functools import partial
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DT = 1e-3
STEPS = {1: 2000, 1000: 100, 10_000: 20}  # steps timed per batch size (about 1-2e6 sample-steps)


def _example(name: str):
    """A module of examples/, loaded by its path (no sys.path edit)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "examples" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def variants(arm: bool) -> dict:
    import jgsmc as J

    out = {
        "built-in GSMC": (J.TWO_LINK, J.GSMC()),
        "plain-jnp GSMC": (J.TWO_LINK, _example("plain_gsmc").PlainGSMC()),
    }
    if arm:
        plain_arm = _example("two_link_arm").ARM
        out["built-in GSMC, plain-jnp arm"] = (plain_arm, J.GSMC(plant=plain_arm))
    return out


def compare_laws(batches, rounds: int, arm: bool) -> list[dict]:
    import jax

    jax.config.update("jax_enable_x64", True)
    from jgsmc import xla_cpu

    xla_cpu.enable_fused_loops()
    import jax.numpy as jnp

    import jgsmc as J
    from jgsmc import montecarlo

    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()
    rows = []
    for batch in batches:
        steps = STEPS.get(batch, 100)
        scns = jax.tree.map(lambda a, b=batch: jnp.broadcast_to(a, (b,) + a.shape), scn)
        sim = J.Sim(dt=DT, steps=steps, save=J.SaveAt(None))
        runs = {
            name: partial(montecarlo.evaluate, p, c, gains, scns, sim, chunk_size=1000)
            for name, (p, c) in variants(arm).items()
        }
        for run in runs.values():
            jax.block_until_ready(run())  # compile and warm up
        times = {name: [] for name in runs}
        for _ in range(rounds):
            for name, run in runs.items():
                t = time.perf_counter()
                jax.block_until_ready(run())
                times[name].append(time.perf_counter() - t)
        base = statistics.median(times["built-in GSMC"])
        for name, ts in times.items():
            med = statistics.median(ts)
            ns = 1e9 * med / (batch * steps)
            rows.append({"B": batch, "steps": steps, "law": name, "ns": ns, "ratio": med / base})
    return rows


PROGRAMS = """
import hashlib, jax
jax.config.update("jax_enable_x64", True)
import jax.numpy as jnp
import jgsmc as J
from jgsmc import montecarlo
scn, g = J.paper_scenario(), J.paper_gsmc_gains()
sim = J.Sim(dt=1e-3, steps=100, save=J.SaveAt(None))
b = jax.tree.map(lambda a: jnp.broadcast_to(a, (1000,) + a.shape), scn)
programs = {
    "rollout": (lambda s: J.rollout(J.TWO_LINK, J.GSMC(), g, s, sim), scn),
    "evaluate, B = 1000": (lambda s: montecarlo.evaluate(J.TWO_LINK, J.GSMC(), g, s, sim), b),
    "gradient": (jax.grad(lambda g: J.rollout(J.TWO_LINK, J.GSMC(), g, scn, sim).final.q[0]), g),
}
for name, (f, x) in programs.items():
    text = jax.jit(f).lower(x).as_text(debug_info=False)
    print(name + "|" + hashlib.sha256(text.encode()).hexdigest())
"""


def same_programs(baseline: Path) -> dict:
    """{program: whether this tree and ``baseline`` lower it to the same StableHLO}."""
    hashes = []
    for tree in (ROOT, baseline.resolve()):
        env = dict(os.environ, PYTHONPATH=str(tree), JAX_PLATFORMS="cpu")
        out = subprocess.run(
            [sys.executable, "-c", PROGRAMS], env=env, capture_output=True, text=True, check=True
        )
        hashes.append(dict(ln.split("|") for ln in out.stdout.splitlines() if "|" in ln))
    return {name: h == hashes[1].get(name) for name, h in hashes[0].items()}


def compare_trees(baseline: Path, batches, rounds: int) -> list[dict]:
    cases = [[b, STEPS.get(b, 100)] for b in batches]
    trees = {"this tree": ROOT, "baseline": baseline.resolve()}
    from jgsmc import xla_cpu

    results = {name: [] for name in trees}
    for _ in range(rounds):
        for name, tree in trees.items():
            env = dict(os.environ, PYTHONPATH=str(tree), JAX_PLATFORMS="cpu")
            env["XLA_FLAGS"] = xla_cpu.with_fused_loops("", vector_width=xla_cpu.VECTOR_WIDTH)
            cmd = [sys.executable, str(tree / "benchmarks" / "montecarlo.py"), "--worker", "jax"]
            cmd += ["--cases", json.dumps(cases), "--repeats", "1"]
            out = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
            line = next(ln for ln in out.stdout.splitlines() if ln.startswith("RESULT "))
            results[name].append(json.loads(line.removeprefix("RESULT "))["result"])
    rows = []
    for i, (batch, steps) in enumerate(cases):
        rate = {
            name: statistics.median(batch * steps / r[i]["wall"] for r in runs)
            for name, runs in results.items()
        }
        ratio = rate["this tree"] / rate["baseline"]
        rows.append({"B": batch, "steps": steps, **rate, "ratio": ratio})
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, nargs="+", default=[1, 1000, 10_000])
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--arm", action="store_true", help="also the built-in GSMC on a plain arm")
    p.add_argument("--baseline", type=Path, help="a checkout to compare the built-ins with")
    args = p.parse_args()
    if args.baseline:
        for name, same in same_programs(args.baseline).items():
            print(f"{name}: {'the same' if same else 'a different'} program")
        print("| B | steps | this tree [M sample-steps/s] | baseline | ratio |")
        print("|---:|---:|---:|---:|---:|")
        for r in compare_trees(args.baseline, args.batch, args.rounds):
            print(
                f"| {r['B']:,} | {r['steps']:,} | {r['this tree'] / 1e6:.3g} | "
                f"{r['baseline'] / 1e6:.3g} | {r['ratio']:.3f} |"
            )
        return
    print("| B | law | ns per sample-step | vs built-in |")
    print("|---:|---|---:|---:|")
    for r in compare_laws(args.batch, args.rounds, args.arm):
        print(f"| {r['B']:,} | {r['law']} | {r['ns']:.4g} | {r['ratio']:.3g} |")


if __name__ == "__main__":
    main()
