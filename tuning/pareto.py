"""Pareto fronts of tracking against effort: one tuning per effort weight lambda.

'vmap' runs every lambda's tuning at once: the loss-and-gradient and the
guarded step (``tuning.optimize.advance``) are vmapped over (theta, lambda), so
each lane follows exactly the rule of a single ``tune`` (no checkpoints or
early stopping: a sweep is short). 'sequential' calls ``tune`` once per lambda.
Each tuned point is then judged on the held-out test set: mean tracking term
and mean effort, the two axes of the front.

    python -m tuning.pareto configs/tune.toml --out runs/pareto

writes pareto.json and pareto.png (every [tuning.pareto] controller on one plot).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc.errors import ConfigError
from tuning.optimize import advance, as_weight, init_state, make_optimizer


class FrontPoint(NamedTuple):
    """One tuned point: its lambda, theta, and test-set mean tracking and effort."""

    lam: float
    theta: np.ndarray
    train_loss: float
    tracking: float
    effort: float


def sweep_vmap(value_and_grad, theta0, lambdas, spec, train) -> tuple[np.ndarray, np.ndarray]:
    """Tune every lambda at once from theta0: (best thetas (L, k), best losses (L,)).

    The best point of a lane is its lowest accepted training loss, as in ``tune``
    with fixed samples."""
    opt = make_optimizer(spec)
    lams = as_weight(lambdas)
    vg = jax.jit(jax.vmap(value_and_grad, in_axes=(0, None, 0)))
    step = jax.jit(
        jax.vmap(lambda s, loss, g: advance(opt, s, loss, g, spec.backoff, spec.spike, spec.regrow))
    )
    thetas = jnp.tile(jnp.asarray(theta0), (len(lambdas), 1))
    state = jax.vmap(lambda th: init_state(opt, th))(thetas)
    best, best_theta = np.full(len(lambdas), np.inf), np.array(thetas, np.float64)
    for k in range(spec.steps):
        evaluated = np.asarray(state.theta, np.float64)
        loss, grad, _ = vg(state.theta, train(k), lams)
        state, ok = step(state, loss, grad)
        loss = np.asarray(loss, np.float64)
        better = np.asarray(ok) & (loss < best)
        best = np.where(better, loss, best)
        best_theta[better] = evaluated[better]
    return best_theta, best


def sweep_sequential(value_and_grad, evaluate, theta0, lambdas, spec, train):
    """One ``tune`` per lambda: (best thetas (L, k), best losses (L,))."""
    from tuning.optimize import tune

    results = [
        tune(value_and_grad, evaluate, theta0, spec, train=train, lam=lam) for lam in lambdas
    ]
    return np.stack([r.best_theta for r in results]), np.array([r.best_loss for r in results])


def front(evaluate, thetas, losses, lambdas, test) -> list[FrontPoint]:
    """Judge each tuned theta on the test set (mean tracking and effort terms)."""
    points = []
    for theta, loss, lam in zip(thetas, losses, lambdas, strict=True):
        _, aux = evaluate(jnp.asarray(theta), test, lam)
        track, effort = float(jnp.mean(aux.tracking)), float(jnp.mean(aux.effort))
        points.append(FrontPoint(float(lam), np.asarray(theta), float(loss), track, effort))
    return points


def front_figure(fronts: dict, starts: dict, tracking_label: str):
    """Every controller's front on one plot (effort on x, tracking on y), start marked."""
    from matplotlib.figure import Figure

    from jgsmc.plots import controller_colours

    fig = Figure(figsize=(6.4, 4.4), layout="constrained")
    ax = fig.add_subplot()
    for (name, pts), c in zip(fronts.items(), controller_colours(len(fronts)), strict=True):
        pts = sorted(pts, key=lambda p: p.effort)
        ax.plot(
            [p.effort for p in pts], [p.tracking for p in pts], "o-", color=c, label=f"{name} tuned"
        )
        for p in pts:
            ax.annotate(
                f"λ={p.lam:g}",
                (p.effort, p.tracking),
                fontsize=6,
                xytext=(3, 3),
                textcoords="offset points",
            )
        s = starts[name]
        ax.plot([s[1]], [s[0]], "*", ms=11, color=c, mec="k", label=f"{name} start (paper)")
    ax.set_xlabel("effort ∫‖τ‖² dt, test-set mean [N² m² s]", fontsize=9)
    ax.set_ylabel(tracking_label, fontsize=9)
    ax.set_yscale("log")
    ax.grid(True, lw=0.4, alpha=0.5, which="both")
    ax.legend(fontsize=7)
    return fig


def study(config: str | None, out: Path, mode: str | None = None) -> dict:
    """The sweep of ``[tuning.pareto]`` for each of its controllers; writes out/."""
    from jgsmc import config as C
    from jgsmc.mc_plots import save
    from jgsmc.runs import write_json
    from tuning.params import unconstrain
    from tuning.problem import build_problem, datasets, objective, parse_tuning

    cfg = C.load_config(config or C.builtin_config_path("tune.toml"))
    settings = parse_tuning(cfg)
    C.apply_precision(cfg)
    ps = settings.pareto
    spec = settings.optim._replace(steps=ps.steps or settings.optim.steps)
    mode = mode or ps.mode
    if mode == "vmap":  # the budget is per traced tuning, and vmap runs them all at once
        spec = spec._replace(remat_memory=spec.remat_memory / len(ps.lambdas))
    fronts, starts, doc = {}, {}, {"mode": mode, "lambdas": list(ps.lambdas), "controllers": {}}
    for label in ps.controllers:
        problem = build_problem(cfg, settings, label)
        vg, evaluate = objective(problem, settings.loss, spec)
        train, test = datasets(problem, settings.data)
        theta0 = unconstrain(problem.gm)
        t0 = time.perf_counter()
        if mode == "vmap":
            thetas, losses = sweep_vmap(vg, theta0, ps.lambdas, spec, train)
        else:
            thetas, losses = sweep_sequential(vg, evaluate, theta0, ps.lambdas, spec, train)
        wall = time.perf_counter() - t0
        fronts[label] = front(evaluate, thetas, losses, ps.lambdas, test)
        _, aux = evaluate(jnp.asarray(theta0), test, 0.0)
        starts[label] = (float(jnp.mean(aux.tracking)), float(jnp.mean(aux.effort)))
        doc["controllers"][label] = _controller_doc(problem, fronts[label], starts[label], wall)
        print(f"{label}: {len(ps.lambdas)} tunings in {wall:.0f} s", file=sys.stderr)
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "pareto.json", doc)
    save(front_figure(fronts, starts, _tracking_label(settings)), out / "pareto.png")
    return doc


def _controller_doc(problem, points, start, wall) -> dict:
    from jgsmc.config import gains_to_dict
    from tuning.params import constrain

    def gains(theta):
        return gains_to_dict(jax.device_get(constrain(problem.gm, theta)))

    rows = [
        {
            "lambda": p.lam,
            "train_loss": p.train_loss,
            "tracking": p.tracking,
            "effort": p.effort,
            "gains": gains(p.theta),
        }
        for p in points
    ]
    return {
        "law": problem.spec.law,
        "wall_s": wall,
        "start": {"tracking": start[0], "effort": start[1]},
        "points": rows,
    }


def _tracking_label(settings) -> str:
    ls = settings.loss
    after = f", t ≥ {ls.t_window:g} s" if ls.t_window else ""
    unit = "RMS error [deg]" if ls.tracking == "rms" else "ISE [deg² s]"
    return f"tracking: test-set mean {unit}{after}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tuning.pareto", description=__doc__)
    parser.add_argument("config", nargs="?")
    parser.add_argument("--out", default="runs/pareto")
    parser.add_argument("--force", action="store_true", help="replace an existing --out")
    parser.add_argument("--mode", choices=("vmap", "sequential"))
    args = parser.parse_args(argv)
    from jgsmc.runs import check_target

    out = Path(args.out)
    try:
        check_target(out, args.force)
        doc = study(args.config, out, args.mode)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps({k: v["points"][0]["tracking"] for k, v in doc["controllers"].items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())


__all__ = ["FrontPoint", "front", "front_figure", "study", "sweep_sequential", "sweep_vmap"]
