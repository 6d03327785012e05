"""Trace time of a config's tuning loss and gradient, with the scan carries tied and untied.

    python benchmarks/trace_passes.py                              # configs/panda-tune.toml
    python benchmarks/trace_passes.py --config configs/tune-4link.toml --arms 4

Traces (``jax.make_jaxpr``: no XLA compile, nothing run) the config's forward
loss and its loss-and-gradient over ``--arms`` training arms, as ``jgsmc tune``
builds them (``tuning.problem.objective``: mode, checkpoint plan, shared
leaves), once with ``jgsmc.integrators.tied`` as shipped and once with it
switched off (every carry as its constant start). Without the tie,
``lax.scan``'s vmap and jvp rules trace the step body again on a second
fixpoint pass (tests/test_trace_passes.py counts the passes). Each trace
starts from cleared caches; the order alternates over ``--repeats`` and the
medians are printed.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", default=str(ROOT / "configs" / "panda-tune.toml"))
    parser.add_argument("--arms", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    args = parser.parse_args()

    import jax

    jax.config.update("jax_enable_x64", True)
    import jax.numpy as jnp

    from jgsmc import config as C
    from jgsmc import integrators
    from jgsmc import scan as rollout_module
    from tuning.optimize import as_weight
    from tuning.params import unconstrain
    from tuning.problem import datasets, objective

    cfg = C.load_config(args.config)  # precision left as the process has it
    settings = C.parse_tuning(cfg)
    problem = C.build_problem(cfg, settings)
    arms = jax.tree.map(lambda a: a[: args.arms], datasets(problem, settings.data)[0](0))
    theta = jnp.asarray(unconstrain(problem.gm))
    lam = as_weight(settings.loss.effort_weight)
    ck = settings.checkpoint
    programs = {  # what jgsmc tune runs: its forward loss and its loss-and-gradient
        "loss": lambda: objective(problem, settings.loss, ck)[1],
        "gradient": lambda: objective(problem, settings.loss, ck)[0],
    }
    shipped = integrators.tied

    def untied(carry, *inputs):
        return carry

    times: dict[tuple[str, str], list[float]] = {}
    for r in range(args.repeats):
        order = ("tied", "untied") if r % 2 == 0 else ("untied", "tied")
        for variant in order:
            tie = shipped if variant == "tied" else untied
            integrators.tied = rollout_module.tied = tie
            for name, build in programs.items():
                jax.clear_caches()
                start = time.perf_counter()
                jax.make_jaxpr(build())(theta, arms, lam)
                times.setdefault((name, variant), []).append(time.perf_counter() - start)
    integrators.tied = rollout_module.tied = shipped

    print(
        f"{Path(args.config).name}: {args.arms} arms, reverse mode, remat = {ck.segment!r},"
        f" {args.repeats} repeats"
    )
    print("| program | tied [s] | untied [s] | untied / tied |")
    print("|---|---|---|---|")
    for name in programs:
        a = statistics.median(times[(name, "tied")])
        b = statistics.median(times[(name, "untied")])
        print(f"| {name} | {a:.1f} | {b:.1f} | {b / a:.2f} |")


if __name__ == "__main__":
    main()
