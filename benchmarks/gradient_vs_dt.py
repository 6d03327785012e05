"""Is an exploding gradient the arm's or the integrator's? |gradient| against dt and horizon.

    python benchmarks/gradient_vs_dt.py configs/tune-4link.toml \
        --compare runs/compare-4link-2ms/compare.json --method gradient --dt 0.002

The config's tuning loss (its training batch, seed and settings) and its
reverse-mode gradient at one point, the starting gains or a method's final
gains from a ``jgsmc compare`` run, re-evaluated at dt, dt/2 and dt/4 and at
horizons of 1 s, half and all of the configured one. A gradient that grows
with the horizon at dt but not at dt/2, where dt/2 and dt/4 agree, comes from
RK4 at dt being near its stability limit for these gains (the discrete loop,
not the arm's), which is what docs/tuning.md measures for the 4-link arm.
``--rates``: instead, the loop rates x dt (``tuning.loss.start_rates``) at each
arm's start, the largest over the training and the held-out arms, and the
three largest held-out losses with the worst arm's boundary-layer rate, and
those three arms' losses again at dt/2 and dt/4 (RK4's failure or the arm's),
with CMA-ES's gains, their payloads and the worst one's error over time.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def point(problem, compare: str | None, method: str):
    """theta of the starting gains, or of ``method``'s final gains in compare.json."""
    import numpy as np

    from tuning.params import unconstrain

    if compare is None:
        return unconstrain(problem.gm)
    start = problem.gm.unravel(problem.gm.base)
    saved = json.loads(Path(compare).read_text())[method]["gains"]
    gains = type(start)(
        **{
            k: np.asarray(saved[k], np.float64).reshape(np.shape(v))
            for k, v in start._asdict().items()
        }
    )
    return unconstrain(problem.gm, gains)


def gradient_table(cfg, base, args) -> None:
    """Loss and |gradient| on the training arms at dt, dt/2, dt/4 and three horizons."""
    import jax.numpy as jnp
    import numpy as np

    from jgsmc import config as C
    from tuning.optimize import make_gradient
    from tuning.problem import datasets

    dt0 = args.dt or base.dt
    horizon = base.dt * base.steps
    print("| dt [ms] | horizon [s] | loss | abs(gradient) | largest entries |")
    print("|---|---|---|---|---|")
    for dt in (dt0, dt0 / 2, dt0 / 4):
        for t_end in sorted({1.0, horizon / 2, horizon}):
            loss = base.loss._replace(t_window=min(base.loss.t_window, t_end / 2))
            settings = base._replace(dt=dt, steps=int(round(t_end / dt)), loss=loss)
            problem = C.build_problem(cfg, settings)
            theta = jnp.asarray(point(problem, args.compare, args.method))
            train = datasets(problem, settings.data)[0](0)  # the tuning run's first batch
            fn = make_gradient(problem.task, problem.gm, loss)
            value, grad, _ = fn(theta, train, jnp.asarray(loss.effort_weight))
            grad = np.asarray(grad)
            top = np.argsort(-np.abs(grad))[:3]
            names = problem.gm.free_names
            big = ", ".join(f"{names[i]} {grad[i]:.3g}" for i in top)
            norm = np.linalg.norm(grad)
            print(f"| {dt * 1e3:g} | {t_end:g} | {float(value):.5g} | {norm:.3g} | {big} |")


def rates_report(cfg, base, args) -> None:
    """The loop rates x dt at each arm's start (``tuning.loss.start_rates``): the
    largest over the training and the held-out arms, and at the worst held-out arm."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jgsmc import config as C
    from tuning.loss import make_loss, start_rates
    from tuning.params import constrain
    from tuning.problem import datasets

    dt = args.dt or base.dt
    settings = base._replace(dt=dt, steps=int(round(base.dt * base.steps / dt)))
    problem = C.build_problem(cfg, settings)
    theta = jnp.asarray(point(problem, args.compare, args.method))
    gains = constrain(problem.gm, theta)
    train, test = datasets(problem, settings.data)
    rates = {}
    for name, arms in (("training", train(0)), ("held-out", test)):
        r = rates[name] = np.asarray(start_rates(problem.task, gains, arms)) * dt
        print(
            f"{name} arms: boundary layer a dt <= {r[:, -1].max():.3f}, "
            f"gamma, kappa, l a dt <= {r[:, :-1].max():.3f}"
        )
    evaluate = jax.jit(make_loss(problem.task, problem.gm, settings.loss))
    _, aux = evaluate(theta, test, jnp.asarray(settings.loss.effort_weight))
    per = np.asarray(aux.per_sample)
    worst = np.argsort(-per)[:3]
    losses = ", ".join(f"{x:.4g}" for x in per[worst])
    layer = rates["held-out"][worst[0], -1]
    print(f"worst held-out arms: losses {losses}; the worst's boundary layer a dt = {layer:.3f}")
    # The same arms at finer steps: a loss that falls to the others' level there was
    # RK4's at dt (the loop near its stability limit), one that stays is the arm's.
    arms = jax.tree.map(lambda a: a[worst], test)
    for k in (2, 4):
        finer = settings._replace(dt=dt / k, steps=settings.steps * k)
        fine = C.build_problem(cfg, finer)
        _, aux = jax.jit(make_loss(fine.task, fine.gm, finer.loss))(
            theta, arms, jnp.asarray(settings.loss.effort_weight)
        )
        losses = ", ".join(f"{x:.4g}" for x in np.asarray(aux.per_sample))
        print(f"the same arms at dt/{k}: losses {losses}")
    print(f"held-out median: {np.median(per):.4g}")
    if args.compare and args.method != "cma-es":
        other = jnp.asarray(point(problem, args.compare, "cma-es"))
        _, aux = evaluate(other, arms, jnp.asarray(settings.loss.effort_weight))
        print(
            "CMA-ES's gains on the same arms: losses "
            + ", ".join(f"{x:.4g}" for x in np.asarray(aux.per_sample))
        )
    worst_arms(problem, gains, train(0), arms)


def worst_arms(problem, gains, train, arms) -> None:
    """What the worst held-out arms are (payload, disturbance amplitudes, against
    the training arms' range) and how the worst one's error evolves: the
    largest |e| over the joints in each second of its rollout."""
    import jax
    import numpy as np

    import jgsmc

    u, tr = arms.uncertainty, train.uncertainty
    print(
        f"their payloads [kg]: {np.round(np.asarray(u.payload), 3).tolist()} "
        f"(training arms {float(tr.payload.min()):.3f}-{float(tr.payload.max()):.3f}); "
        f"disturbance amplitudes [N m]: {float(u.dist_amp.min()):.2f}-"
        f"{float(u.dist_amp.max()):.2f}"
    )
    task = problem.task
    every = max(1, int(round(0.1 / task.sim.dt)))  # a point every 0.1 s
    steps = task.sim.steps // every * every
    one = jax.tree.map(lambda a: a[0], arms)
    sim = task.sim._replace(steps=steps, save=jgsmc.SaveAt(every))
    r = jgsmc.rollout(task.plant, task.controller, gains, one, sim)
    e = np.degrees(np.abs(np.asarray(r.traj.e))).max(axis=-1)
    t = np.asarray(r.traj.t)
    per_second = [f"{e[(t >= k) & (t < k + 1)].max():.3g}" for k in range(int(np.ceil(t[-1])))]
    print(f"the worst arm's max |e| [deg] in each second: {', '.join(per_second)}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("config")
    parser.add_argument("--compare", help="compare.json whose final gains to use")
    parser.add_argument("--method", default="gradient", help="gradient, cma-es or random")
    parser.add_argument("--dt", type=float, help="the coarsest dt (default: the config's)")
    parser.add_argument(
        "--rates", action="store_true", help="print the start-point loop rates x dt instead"
    )
    args = parser.parse_args()

    from jgsmc import config as C

    cfg = C.load_config(args.config)
    C.apply_precision(cfg)
    base = C.parse_tuning(cfg)
    (rates_report if args.rates else gradient_table)(cfg, base, args)


if __name__ == "__main__":
    main()
