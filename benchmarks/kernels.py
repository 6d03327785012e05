"""What limits Monte-Carlo throughput on the CPU: kernels per RK4 step (docs/performance.md).

    python benchmarks/kernels.py [--batch 1000] [--steps 1000] [--rounds 3]
    python benchmarks/kernels.py --gradient --batch 64 --steps 1000 [--shared-leaves]
    python benchmarks/kernels.py --gradient --config configs/tune-4link.toml --batch 32 \
        --steps 2500 --dt 0.002 --remats forward 1

1. The census: the fused kernels XLA makes of one RK4 step of
   ``vmap(rollout)`` (GSMC, paper scenario, float64), read from the optimised
   HLO of the scan's loop body, grouped by what each kernel's root does, and
   the elementwise ops they execute per sample (``jgsmc.hlo.loop_body_ops``:
   an op XLA copied into several kernels counts once per copy). The step's
   cost follows the ops; the kernels cost ~0.1-0.2 us each per step.
2. The peer: the same closed loop written as one [B] array per scalar
   (``benchmarks/peers.field``, jitted by JAX with the sample axis last), its
   kernel count, and both throughputs in sample-steps per CPU-second, timed
   alternately in this one process.
3. ``--gradient``: the kernels and elementwise ops of each loop body of
   configs/tune.toml's loss (or --config's) and of its reverse-mode gradient
   without checkpointing, with a checkpoint per step and with segments
   (benchmarks/gradient.py's programs; --remats picks some).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from jgsmc.hlo import loop_body_kernels, loop_body_ops, while_bodies, while_body_ops

ROOT = Path(__file__).resolve().parents[1]
REMATS = ("forward", "none", "1", "segments")


def gradient_census(
    batch: int,
    steps: int,
    dt=1e-3,
    config=None,
    remats=REMATS,
    shared=False,
    solver=None,
    stages="config",
    sigma_weight=None,
) -> None:
    """Kernels and ops per loop body of a tuning config's loss and of its gradient
    under each checkpointing in ``remats`` (benchmarks/gradient.py's programs;
    ``shared``: the unsampled leaves passed once, as ``jgsmc tune`` does; ``solver``:
    'rk4' or 'rk4-loop' in place of the config's; ``stages``: with 'rk4-loop',
    each stage checkpointed as the config's remat_stages says, or 'on'/'off')."""
    import jax
    import jax.numpy as jnp

    from jgsmc import config as C
    from jgsmc.sim import Checkpoint
    from tuning.loss import make_loss
    from tuning.params import unconstrain
    from tuning.problem import varying, with_solver

    cfg = C.load_config(config or ROOT / "configs" / "tune.toml")
    C.apply_precision(cfg)
    st = C.parse_tuning(cfg)
    st = st._replace(dt=dt, steps=steps, loss=st.loss._replace(t_window=0.5 * dt * steps))
    if sigma_weight is not None:  # the sliding surface's penalty on or off (--sigma-weight)
        st = st._replace(loss=st.loss._replace(sigma_weight=sigma_weight))
    problem = C.build_problem(cfg, st)
    if solver:  # the config's RK4 with its stages unrolled ('rk4') or looped ('rk4-loop')
        problem = with_solver(problem, solver)
    args = (
        jnp.asarray(unconstrain(problem.gm)),
        problem.sampler.sample(jax.random.key(0), batch),
        jnp.asarray(st.loss.effort_weight),
    )
    every = st.loss.sigma_every if st.loss.sigma_weight else 1
    segment = _segment_near_sqrt(steps, every)
    looped = problem.task.sim.solver.method == "rk4-loop"
    by_stage = looped and {"config": st.checkpoint.stages, "on": True, "off": False}[stages]
    programs = {
        "forward": ("forward loss", None),
        "none": ("reverse, no checkpoint", False),
        "1": ("reverse, a checkpoint per step", 1),
        "segments": (f"reverse, segments of {segment} steps", segment),
    }
    for label, remat in (programs[k] for k in remats):
        mask = varying(problem) if shared else None
        loss = make_loss(
            problem.task,
            problem.gm,
            st.loss,
            checkpoint=Checkpoint(remat or 0, bool(by_stage and remat is not None)),
            varying=mask,
        )
        fn = jax.jit(loss if remat is None else jax.value_and_grad(loss, has_aux=True))
        hlo = fn.lower(*args).compile().as_text()
        bodies = while_bodies(hlo)
        kernels = " / ".join(str(sum(b.values())) for b in bodies)
        ops = " / ".join(str(sum(b.values())) for b in while_body_ops(hlo))
        print(f"{label}: {kernels} kernels and {ops} ops (per sample) per loop body")
        copies = " / ".join(str(_count(b, lambda name, shape: name == "copy")) for b in bodies)
        stacked = " / ".join(str(_count(b, _stage_rows)) for b in bodies)
        print(
            f"  of which copies: {copies}; writing a [4, ...] buffer (a stage per row): {stacked}"
        )


def _segment_near_sqrt(steps: int, multiple: int) -> int:
    """benchmarks/gradient.py's reverse-recompute segment: the divisor of ``steps``
    nearest sqrt(steps) that is a multiple of ``multiple`` (ties to the smaller)."""
    fits = [k for k in range(multiple, steps + 1, multiple) if steps % k == 0]
    return min(fits, key=lambda k: (max(k * k, steps) / min(k * k, steps), k))


def _count(body, keep) -> int:
    return sum(n for (name, shape), n in body.items() if keep(name, shape))


def _stage_rows(name: str, shape: str) -> bool:
    # A kernel whose result has a leading axis of 4: one row per RK4 stage (the
    # stage loop's stored intermediates, or their copies).
    return name != "copy" and shape.split("[", 1)[-1].startswith("4,")


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--batch", type=int, default=1000)
    p.add_argument("--steps", type=int, default=1000)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument(
        "--gradient", action="store_true", help="the tuning loss's gradient programs instead"
    )
    p.add_argument("--config", type=Path, help="--gradient: the tuning config (tune.toml)")
    p.add_argument("--dt", type=float, default=1e-3, help="--gradient: the step [s]")
    p.add_argument("--remats", nargs="+", choices=REMATS, default=list(REMATS))
    p.add_argument(
        "--shared-leaves",
        action="store_true",
        help="--gradient: the unsampled leaves passed once (what jgsmc tune does)",
    )
    p.add_argument(
        "--solver", choices=["rk4", "rk4-loop"], help="--gradient: in place of the config's"
    )
    p.add_argument(
        "--stages",
        choices=["config", "on", "off"],
        default="config",
        help="--gradient with rk4-loop: each RK4 stage checkpointed (the config's remat_stages)",
    )
    p.add_argument(
        "--sigma-weight",
        type=float,
        help="--gradient: in place of the config's [tuning.loss] sigma_weight (0: no penalty)",
    )
    args = p.parse_args()
    if args.gradient:
        return gradient_census(
            args.batch,
            args.steps,
            args.dt,
            args.config,
            args.remats,
            args.shared_leaves,
            args.solver,
            args.stages,
            args.sigma_weight,
        )
    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    import jgsmc as J

    B, steps, dt = args.batch, args.steps, 1e-3
    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), scn)

    def one(s):
        return J.rollout(
            J.TWO_LINK, J.GSMC(), gains, s, J.Sim(dt=dt, steps=steps, save=J.SaveAt(None))
        )

    ours = jax.jit(lambda s: jax.vmap(one)(s).metrics)
    true, shared, x0 = peers.parameters(jax.device_get(batched), jax.device_get(gains))
    T, S, X0 = jnp.asarray(true.T), jnp.asarray(shared), jnp.asarray(x0.T)
    peers.np = jnp  # peers.field is written with np ufuncs: trace them with jax.numpy

    @jax.jit
    def peer(T, S, X0):
        def f(t, x):
            return jnp.stack(peers.field(t, x, T, S))

        return peers.rk4_scan(f, X0, steps, dt)

    hlo, peer_hlo = (
        ours.lower(batched).compile().as_text(),
        peer.lower(T, S, X0).compile().as_text(),
    )
    census, ops = loop_body_kernels(hlo), loop_body_ops(hlo)
    print(
        f"vmap(rollout), B = {B}: {sum(census.values())} kernels and {sum(ops.values())}"
        " ops per RK4 step (per sample, fused copies counted)"
    )
    for (name, shape), count in census.most_common(12):
        print(f"  {count:3d} x {name} {shape}")
    print("  ops: " + ", ".join(f"{n} {op}" for op, n in ops.most_common(12)))
    n_peer, peer_ops = sum(loop_body_kernels(peer_hlo).values()), loop_body_ops(peer_hlo)
    print(
        f"per-scalar peer (sample axis last): {n_peer} kernels and"
        f" {sum(peer_ops.values())} ops per RK4 step"
    )
    runs = {"vmap(rollout)": lambda: ours(batched), "per-scalar peer": lambda: peer(T, S, X0)}
    cpu = {k: [] for k in runs}
    for fn in runs.values():
        jax.block_until_ready(fn())
    for _ in range(args.rounds):
        for name, fn in runs.items():
            c = time.process_time()
            jax.block_until_ready(fn())
            cpu[name].append(time.process_time() - c)
    for name, times in cpu.items():
        best = sorted(times)[len(times) // 2]
        print(f"{name}: {B * steps / best / 1e6:.3f} M sample-steps per CPU-second (median)")


if __name__ == "__main__":
    main()
