"""Gradient tuning against CMA-ES and random search: same loss, samples and budget.

    python -m jgsmc.app.compare configs/tune.toml --out runs/compare

Gradient tuning runs ``[tuning.optimizer]`` on the fixed training batch; its
budget in rollouts is (loss-and-gradient evaluations) x (batch) x (the measured
cost of one gradient in forward rollouts, ``baselines.gradient_cost``). CMA-ES
and random search then get that many rollouts on the same batch. Every method
is compiled before its clock starts, so the wall times compare the searches,
not the compilers. Writes compare.json (curves and the summary) and
compare.png (best training loss so far against rollouts and against wall time).
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc.app.errors import ConfigError


def gradient_curve(result, batch: int, cost: float) -> list[dict]:
    """Best training loss so far per step, against rollouts and wall time."""
    best, out = np.inf, []
    for h in result.history:
        if h["accepted"]:
            best = min(best, h["loss"])
        out.append({"rollouts": h["evals"] * batch * cost, "wall": h["wall"], "best": best})
    return out


def first_reaching(curve: list[dict], target: float):
    """The first point of a curve at or below target (None if never)."""
    return next((p for p in curve if p["best"] <= target), None)


def run_comparison(problem, settings, *, log=print) -> dict:
    """All three methods on ``problem``; the curves and the summary as a dict."""
    from jgsmc.app.config import gains_to_dict
    from jgsmc.app.tuning import datasets, objective
    from tuning import baselines
    from tuning.loss import make_loss
    from tuning.optimize import as_weight, tune
    from tuning.params import constrain, unconstrain

    vg, evaluate = objective(problem, settings.loss, settings.optim)
    train, test = datasets(problem, settings.data._replace(fresh=False))
    batch, lam = train(0), as_weight(settings.loss.effort_weight)
    theta0 = jnp.asarray(unconstrain(problem.gm))
    cost = baselines.gradient_cost(vg, evaluate, (theta0, batch, lam))
    log(f"one gradient costs {cost:.2f} forward rollouts")
    result = tune(
        vg, evaluate, theta0, settings.optim._replace(fresh_samples=False), train=train, lam=lam
    )
    grad_curve = gradient_curve(result, settings.data.train_batch, cost)
    budget = int(grad_curve[-1]["rollouts"])
    bs = settings.baselines
    cma_pop = bs.popsize or _cma_popsize(theta0.size)
    _check_budget(budget, settings, cma_pop)
    many = baselines.population_loss(make_loss(problem.task, problem.gm, settings.loss))
    runs = {}
    for name, fn, pop, extra in (
        (
            "cma-es",
            baselines.cma_es,
            cma_pop,
            {"sigma0": bs.sigma0, "popsize": bs.popsize or None},
        ),
        (
            "random",
            baselines.random_search,
            bs.random_popsize,
            {"scale": bs.random_scale, "popsize": bs.random_popsize},
        ),
    ):
        jax.block_until_ready(many(jnp.tile(theta0, (pop, 1)), batch, lam))  # compile first
        t = time.perf_counter()
        runs[name] = fn(
            many,
            theta0,
            batch,
            lam,
            budget=budget,
            batch=settings.data.train_batch,
            seed=settings.data.seed,
            **extra,
        )
        log(f"{name}: best {runs[name].best_loss:.6g} in {time.perf_counter() - t:.0f} s")
    doc = _summary(result, grad_curve, runs, cost, budget)
    for name, theta in (
        ("gradient", result.best_theta),
        ("cma-es", runs["cma-es"].best_theta),
        ("random", runs["random"].best_theta),
    ):
        doc[name]["gains"] = gains_to_dict(jax.device_get(constrain(problem.gm, theta)))
        # The held-out arms: each method's best point on data none of them tuned on;
        # the median and the worst arm too, since one failing arm can set the mean.
        value, aux = evaluate(jnp.asarray(theta), test, lam)
        per = np.asarray(aux.per_sample)
        doc[name]["test"] = float(value)
        doc[name]["test_median"] = float(np.median(per))
        doc[name]["test_worst"] = float(np.max(per))
    return doc


def _check_budget(budget: int, settings, cma_popsize: int) -> None:
    """Each baseline must afford one generation of its population on the batch."""
    batch = settings.data.train_batch
    need = max(cma_popsize, settings.baselines.random_popsize) * batch
    if budget < need:
        raise ConfigError(
            "tuning.optimizer.steps",
            f"the gradient run's budget of {budget} rollouts is less than one population "
            f"of the baselines ({need} rollouts)",
            f"raise steps to at least {settings.optim.steps * need // max(budget, 1) + 1}",
        )


def _cma_popsize(dim: int) -> int:
    return 4 + int(3 * np.log(dim))  # cma's default


def _summary(result, grad_curve, runs, cost, budget) -> dict:
    cma = runs["cma-es"]
    cma_wall = cma.history[-1]["wall"]
    reach = first_reaching(grad_curve, cma.best_loss)
    doc = {
        "gradient_cost_rollouts": cost,
        "budget_rollouts": budget,
        "gradient": {"best": result.best_loss, "wall": grad_curve[-1]["wall"], "curve": grad_curve},
        "cma-es": {"best": cma.best_loss, "wall": cma_wall, "curve": cma.history},
        "random": {
            "best": runs["random"].best_loss,
            "wall": runs["random"].history[-1]["wall"],
            "curve": runs["random"].history,
        },
        "gradient_reaches_cma_final": None
        if reach is None
        else {
            "wall": reach["wall"],
            "rollouts": reach["rollouts"],
            "fraction_of_cma_wall": reach["wall"] / cma_wall,
        },
        "within_of_best": within_of_best({"gradient": grad_curve, "cma-es": cma.history}),
    }
    return doc


def within_of_best(curves: dict, tolerances=(0.01, 0.001)) -> dict:
    """For each tolerance, when each method first came within it of the lowest
    loss any of them found: {tol: {method: {"wall", "rollouts"} or None}}. Unlike
    "reaches CMA-ES's final", this does not move with CMA-ES's budget once both
    have found the same minimum."""
    best = min(p["best"] for curve in curves.values() for p in curve)
    out = {}
    for tol in tolerances:
        out[str(tol)] = {}
        for name, curve in curves.items():
            hit = first_reaching(curve, best * (1 + tol))
            out[str(tol)][name] = (
                None if hit is None else {"wall": hit["wall"], "rollouts": hit["rollouts"]}
            )
    return out


def comparison_figure(doc: dict):
    """Best training loss so far against rollouts (left) and wall time (right)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for name, style in (("gradient", "-"), ("cma-es", "--"), ("random", ":")):
        curve = doc[name]["curve"]
        best = [p["best"] for p in curve]
        axes[0].plot([p["rollouts"] for p in curve], best, style, label=name)
        axes[1].plot([p["wall"] for p in curve], best, style, label=name)
    axes[0].set_xlabel("rollouts spent (a gradient counted at its measured cost)", fontsize=9)
    axes[1].set_xlabel("wall time [s] (compiled before the clock starts)", fontsize=9)
    axes[0].set_ylabel("best training loss so far", fontsize=9)
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(True, lw=0.4, alpha=0.5, which="both")
    axes[0].legend(fontsize=8)
    return fig


def add_arguments(parser) -> None:
    from jgsmc.app.tuning import add_study_arguments

    add_study_arguments(parser, "compare", "compare.json and compare.png")


def run(args) -> int:
    from jgsmc.app import config as C
    from jgsmc.app import guards, interrupt
    from jgsmc.app.mc_plots import save
    from jgsmc.app.runs import RunFolder, fingerprint, write_json
    from jgsmc.app.tuning import build_problem, parse_tuning

    out = Path(args.out)
    folder = RunFolder("compare", out, force=args.force, config=args.config)
    folder.check()
    cfg = C.load_config(args.config or C.builtin_config_path("tune.toml"))
    settings = parse_tuning(cfg)
    guards.check_tune(cfg, settings)
    C.apply_precision(cfg)
    problem = build_problem(cfg, settings)
    interrupt.set_message("interrupted; nothing was written")
    with folder.staged({"fingerprint": fingerprint(cfg)}) as work:
        doc = run_comparison(problem, settings, log=lambda s: print(s, file=sys.stderr))
        interrupt.check()
        write_json(work / "compare.json", doc)
        save(comparison_figure(doc), work / "compare.png")
    for k in ("gradient", "cma-es", "random"):
        print(
            f"{k}: training loss {doc[k]['best']:.7g}, test loss {doc[k]['test']:.7g} "
            f"(median {doc[k]['test_median']:.7g}, worst arm {doc[k]['test_worst']:.4g}), "
            f"{doc[k]['wall']:.1f} s"
        )
    print(f"gradient reaches CMA-ES's final loss: {doc['gradient_reaches_cma_final']}")
    print(f"within a tolerance of the best loss found: {doc['within_of_best']}")
    print(f"results in {out}")
    return 0


__all__ = [
    "comparison_figure",
    "first_reaching",
    "gradient_curve",
    "run_comparison",
    "within_of_best",
]
