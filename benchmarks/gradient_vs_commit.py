"""Loss and gradient of configs/tune.toml against another commit of jgsmc, in one run.

    python benchmarks/gradient_vs_commit.py [--commit 2cc7d72] [--batch 64] [--repeats 3]
                                           [--modes reverse forward]

The other commit is checked out into a temporary ``git worktree``; each
measurement runs in its own subprocess (this checkout, then the other one,
alternated, so load from other jobs hits both alike), which builds
configs/tune.toml's loss for a training batch of ``--batch`` arms, compiles its
value-and-gradient, and times ``--calls`` calls (median). Prints both medians,
their ratio, and the two losses and gradients (they must agree). float64, the
config's horizon and dt, its checkpointing and memory budget. ``--loops`` sets
how XLA:CPU runs this checkout's step loops (default 'fused', as the ``jgsmc``
command runs them, jgsmc.xla_cpu), ``--other-loops`` the other commit's
(default 'thunks', XLA's default, as that commit ran).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# Runs inside each checkout: its own API (the application moved between commits).
CHILD = r"""
import json, sys, time
import jax, jax.numpy as jnp
jax.config.update("jax_enable_x64", True)
batch, mode, calls = int(sys.argv[1]), sys.argv[2], int(sys.argv[3])
try:  # the checkout's own layout: the config package (issue 35) ...
    from jgsmc import config as C
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.problem import objective
except ImportError:
    try:  # ... or the problem in the library, the config in the application ...
        from jgsmc.app import config as C
        from jgsmc.app.tuning import build_problem, parse_tuning
        from tuning.problem import objective
    except ImportError:
        try:  # ... or the problem in the application ...
            from jgsmc.app import config as C
            from jgsmc.app.tuning import build_problem, parse_tuning, objective
        except ImportError:  # ... or before the application moved to jgsmc.app
            from jgsmc import config as C
            from tuning.problem import build_problem, parse_tuning, objective
from tuning.params import unconstrain
cfg = C.load_config(C.builtin_config_path("tune.toml"))
C.apply_precision(cfg)
settings = parse_tuning(cfg)
problem = build_problem(cfg, settings)
if hasattr(settings, "checkpoint"):  # reverse mode only, its Checkpoint from the config
    vg, _ = objective(problem, settings.loss, settings.checkpoint)
else:  # before the optimiser's options were split
    vg, _ = objective(problem, settings.loss, settings.optim._replace(mode=mode))
arms = problem.sampler.sample(jax.random.key(settings.data.seed), batch)
theta, lam = jnp.asarray(unconstrain(problem.gm)), jnp.asarray(settings.loss.effort_weight)
t = time.perf_counter()
value, grad, _ = jax.block_until_ready(vg(theta, arms, lam))
first = time.perf_counter() - t
times = []
for _ in range(calls):
    t = time.perf_counter()
    jax.block_until_ready(vg(theta, arms, lam))
    times.append(time.perf_counter() - t)
times.sort()
print(json.dumps({"median": times[len(times) // 2], "first": first, "loss": float(value),
                  "grad": [float(g) for g in grad]}))
"""


def measure(checkout: Path, batch: int, mode: str, calls: int, loops: str) -> dict:
    from jgsmc import xla_cpu

    env = {"PYTHONPATH": str(checkout), "PATH": "/usr/bin:/bin", "JAX_PLATFORMS": "cpu"}
    if loops == "fused":
        env["XLA_FLAGS"] = xla_cpu.fused_loops_flag()
    out = subprocess.run(
        [sys.executable, "-c", CHILD, str(batch), mode, str(calls)],
        cwd=tempfile.gettempdir(),  # so that neither checkout is found by the cwd
        env=env,
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--commit", default="2cc7d72", help="the commit to compare with")
    p.add_argument("--batch", type=int, default=64)
    p.add_argument("--repeats", type=int, default=3, help="alternated subprocess pairs")
    p.add_argument("--calls", type=int, default=3, help="timed calls per subprocess")
    p.add_argument("--modes", nargs="+", default=["reverse"], choices=["reverse", "forward"])
    p.add_argument("--loops", choices=["fused", "thunks"], default="fused", help="this checkout")
    p.add_argument("--other-loops", choices=["fused", "thunks"], default="thunks")
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        other = Path(tmp) / "other"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "-q", "--detach", str(other),
                        args.commit], check=True)  # fmt: skip
        try:
            for mode in args.modes:
                runs = {"this checkout": [], args.commit: []}
                for _ in range(args.repeats):
                    runs["this checkout"].append(
                        measure(ROOT, args.batch, mode, args.calls, args.loops)
                    )
                    runs[args.commit].append(
                        measure(other, args.batch, mode, args.calls, args.other_loops)
                    )
                report(mode, args, runs)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(other)])


def report(mode: str, args, runs: dict) -> None:
    med = {k: statistics.median(r["median"] for r in v) for k, v in runs.items()}
    new, old = runs["this checkout"][0], runs[args.commit][0]
    rel = max(
        abs(a - b) / max(abs(b), 1e-30) for a, b in zip(new["grad"], old["grad"], strict=True)
    )
    print(
        f"{mode} mode, B = {args.batch}: loss and gradient of configs/tune.toml "
        f"(loops: this checkout {args.loops}, {args.commit} {args.other_loops})"
    )
    for k, v in runs.items():
        first = statistics.median(r["first"] for r in v)
        print(f"  {k}: {med[k]:.3f} s per call (median of {args.repeats} x {args.calls}), "
              f"first call with compile {first:.1f} s")  # fmt: skip
    print(f"  speed-up: {med[args.commit] / med['this checkout']:.2f}x")
    print(
        f"  loss {new['loss']:.12g} vs {old['loss']:.12g}; gradient max rel. difference {rel:.1e}"
    )


if __name__ == "__main__":
    main()
