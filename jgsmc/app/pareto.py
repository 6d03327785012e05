"""Pareto fronts of tracking against effort: one tuning per effort weight lambda.

'vmap' runs every lambda's tuning at once: the loss-and-gradient and the
optimiser's step (``tuning.optimize.make_step``) are vmapped over (theta, lambda),
so each lane follows exactly the rule of a single ``tune`` (no snapshots or
early stopping: a sweep is short). 'sequential' calls ``tune`` once per lambda.
Each tuned point is then judged on the held-out test set: mean tracking term
and mean effort, the two axes of the front.

    python -m jgsmc.app.pareto configs/tune.toml --out runs/pareto

writes pareto.json and pareto.png (every [tuning.pareto] controller on one plot).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from tuning.optimize import Batches, make_optimizer
from tuning.pareto import front, sweep_sequential, sweep_vmap


def front_figure(fronts: dict, starts: dict, tracking_label: str):
    """Every controller's front on one plot (effort on x, tracking on y), start marked."""
    from matplotlib.figure import Figure

    from jgsmc.app.plots import controller_colours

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


def study(config: str | None, out: Path, mode: str | None = None, force: bool = False) -> dict:
    """The sweep of ``[tuning.pareto]`` for each of its controllers; writes out/
    (a run folder: staged, moved into place when complete)."""
    from jgsmc import config as C
    from jgsmc.app import guards, interrupt
    from jgsmc.app.mc_plots import save
    from jgsmc.app.runs import RunFolder, fingerprint
    from jgsmc.app.writes import write_json
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.params import unconstrain
    from tuning.problem import datasets, objective

    folder = RunFolder("pareto", out, force=force, config=config)
    folder.check()
    cfg = C.load_config(config or C.builtin_config_path("tune.toml"))
    settings = parse_tuning(cfg)
    guards.check_tune(cfg, settings)
    C.apply_precision(cfg)
    # The stability margin and the sliding surface's are GSMC's (its loop rates, its
    # boundary layer); the other laws are swept without them (_loss_for).
    marginless = settings._replace(loss=settings.loss._replace(margin_weight=0.0, sigma_weight=0.0))
    problems = {
        label: build_problem(cfg, marginless, label) for label in settings.pareto.controllers
    }
    interrupt.set_message("interrupted; nothing was written")
    with folder.staged({"fingerprint": fingerprint(cfg)}) as work:
        doc = _sweep(settings, problems, mode, objective, datasets, unconstrain)
        interrupt.check()
        fronts, starts = doc.pop("_fronts"), doc.pop("_starts")
        write_json(work / "pareto.json", doc)
        save(front_figure(fronts, starts, _tracking_label(settings)), work / "pareto.png")
    return doc


def _sweep(settings, problems, mode, objective, datasets, unconstrain) -> dict:
    from jgsmc.app import interrupt

    ps = settings.pareto
    steps = ps.steps or settings.loop.steps
    opt, fresh = make_optimizer(settings.optim, steps), settings.data.fresh
    mode = mode or ps.mode
    fronts, starts, doc = {}, {}, {"mode": mode, "lambdas": list(ps.lambdas), "controllers": {}}
    for label in ps.controllers:
        interrupt.check()
        problem = problems[label]
        vg, evaluate = objective(problem, _loss_for(settings.loss, problem), settings.checkpoint)
        train, test = datasets(problem, settings.data)
        theta0 = unconstrain(problem.gm)
        t0 = time.perf_counter()
        if mode == "vmap":
            thetas, losses = sweep_vmap(vg, theta0, ps.lambdas, opt, steps, train)
        else:
            loop, batches = settings.loop._replace(steps=steps), Batches(train, fresh=fresh)
            thetas, losses = sweep_sequential(vg, evaluate, theta0, ps.lambdas, opt, loop, batches)
        wall = time.perf_counter() - t0
        fronts[label] = front(evaluate, thetas, losses, ps.lambdas, test)
        _, aux = evaluate(jnp.asarray(theta0), test, 0.0)
        starts[label] = (float(jnp.mean(aux.tracking)), float(jnp.mean(aux.effort)))
        doc["controllers"][label] = _controller_doc(problem, fronts[label], starts[label], wall)
        print(f"{label}: {len(ps.lambdas)} tunings in {wall:.0f} s", file=sys.stderr)
    return doc | {"_fronts": fronts, "_starts": starts}


def _loss_for(loss, problem):
    """The sweep's loss for this law: without the margin term if it has no loop rates,
    without the sliding surface's if it has no boundary layer zeta."""
    from jgsmc.controllers.base import HasLoopRates

    if not isinstance(problem.spec.controller, HasLoopRates):
        loss = loss._replace(margin_weight=0.0)
    if "zeta" not in problem.spec.gains._fields:
        loss = loss._replace(sigma_weight=0.0)
    return loss


def _controller_doc(problem, points, start, wall) -> dict:
    from jgsmc.config.toml import gains_to_dict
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


def add_arguments(parser) -> None:
    from jgsmc.app.tuning import add_study_arguments

    add_study_arguments(parser, "pareto", "pareto.json and pareto.png")
    parser.add_argument(
        "--mode",
        choices=("vmap", "sequential"),
        help="all effort weights at once, or one after another (default: [tuning.pareto] mode)",
    )


def run(args) -> int:
    out = Path(args.out)
    doc = study(args.config, out, args.mode, args.force)
    print(json.dumps({k: v["points"][0]["tracking"] for k, v in doc["controllers"].items()}))
    return 0


__all__ = ["front_figure", "study"]
