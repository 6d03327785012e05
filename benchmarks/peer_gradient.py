"""Gradient over forward for the closed loop written per scalar (docs/performance.md).

    python benchmarks/peer_gradient.py --batch 64 --steps 10000 --remat 100

The Monte-Carlo section's fastest JAX form of the GSMC loop: ``peers.field``
(every joint quantity its own [B] array, sample axis last), RK4 at 1 ms from
the paper's arm, jitted by JAX. Loss: the batch mean of the integrated squared
tracking error (a simpler loss than tune.toml's; what is compared is the
ratio). Its reverse-mode gradient with respect to the 9 GSMC gains, with the
scan in checkpointed segments of ``--remat`` steps (0: none), timed against
the forward loss alternately in one process; medians of ``--repeats``.
"""

from __future__ import annotations

import argparse
import statistics
import time


def make_loss(true, shared, x0, steps: int, dt: float, remat: int):
    import jax
    import jax.numpy as jnp
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    peers.np = jnp  # peers.field is written with np ufuncs: trace them with jax.numpy

    def loss(gains):
        s = jnp.concatenate([shared[:16], gains])  # SHARED[16:25]: the GSMC gains

        def f(t, x):
            return jnp.stack(peers.field(t, x, true, s))

        def step(carry, k):
            x, acc = carry
            t = k * dt
            k1 = f(t, x)
            k2 = f(t + dt / 2, x + dt / 2 * k1)
            k3 = f(t + dt / 2, x + dt / 2 * k2)
            k4 = f(t + dt, x + dt * k3)
            ref = s[14:16, None] + s[8:10, None] * jnp.sin(s[10:12, None] * t + s[12:14, None])
            acc = acc + jnp.sum((x[:2] - ref) ** 2, axis=0) * dt
            return (x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4), acc), None

        carry0, ks = (x0, jnp.zeros(x0.shape[1])), jnp.arange(steps)
        if remat:
            segment = jax.checkpoint(lambda c, kk: jax.lax.scan(step, c, kk))
            carry, _ = jax.lax.scan(segment, carry0, ks.reshape(-1, remat))
        else:
            carry, _ = jax.lax.scan(step, carry0, ks)
        return jnp.mean(carry[1])

    return loss


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--remat", type=int, default=100, help="steps per segment (0: none)")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    if args.remat and args.steps % args.remat:
        raise SystemExit(f"--remat: {args.remat} must divide --steps {args.steps}")

    import jax
    import jax.numpy as jnp

    jax.config.update("jax_enable_x64", True)
    import peers  # benchmarks/peers.py: this script's folder is on sys.path

    import jgsmc as J

    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (args.batch,) + a.shape), scn)
    true, shared, x0 = peers.parameters(jax.device_get(batched), jax.device_get(gains))
    true, shared, x0 = jnp.asarray(true.T), jnp.asarray(shared), jnp.asarray(x0.T)
    g0 = shared[16:]
    forward = make_loss(true, shared, x0, args.steps, 1e-3, 0)
    fwd = jax.jit(forward).lower(g0).compile()
    grad = jax.jit(jax.value_and_grad(make_loss(true, shared, x0, args.steps, 1e-3, args.remat)))
    grad = grad.lower(g0).compile()
    jax.block_until_ready(fwd(g0))
    jax.block_until_ready(grad(g0))
    times = {"grad": [], "fwd": []}
    for _ in range(args.repeats):
        for name, fn in (("grad", grad), ("fwd", fwd)):
            t = time.perf_counter()
            jax.block_until_ready(fn(g0))
            times[name].append(time.perf_counter() - t)
    g, f = statistics.median(times["grad"]), statistics.median(times["fwd"])
    print(
        f"per-scalar GSMC loop, B = {args.batch}, {args.steps} steps, remat {args.remat}: "
        f"forward {f:.3f} s, loss and gradient {g:.3f} s, ratio {g / f:.2f}"
    )


if __name__ == "__main__":
    main()
