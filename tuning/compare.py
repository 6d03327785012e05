"""Gradient tuning against CMA-ES and random search: same loss, samples and budget.

Gradient tuning runs the settings' optimiser on the fixed training batch; its
budget in rollouts is (loss-and-gradient evaluations) x (batch) x (the measured
cost of one gradient in forward rollouts, ``baselines.gradient_cost``). CMA-ES
and random search then get that many rollouts on the same batch. Every method
is compiled before its clock starts, so the wall times compare the searches,
not the compilers. ``run_comparison`` returns the curves and the summary as a
dict; ``jgsmc compare`` (``jgsmc.app.compare``) writes it, its figures and its
report lines.
"""

from __future__ import annotations

import time
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc.errors import invalid
from jgsmc.plants.chain import ChainPlant
from tuning import baselines
from tuning.budgets import (
    Picks,
    at_budget,
    first_reaching,
    gradient_curve,
    seed_spread,
    within_of_best,
)
from tuning.optimize import Batches, as_weight, make_optimizer, tune
from tuning.params import constrain, gains_to_dict, unconstrain
from tuning.problem import (
    Problem,
    TuningSettings,
    datasets,
    forward_loss,
    held_out_draws,
    objective,
    validation_set,
    with_solver,
)


def run_comparison(problem: Problem, settings: TuningSettings, *, log=print) -> dict:
    """Every method on ``problem``; the curves and the summary as a dict.

    With ``[tuning.baselines] budgets``, ``by_budget`` repeats the summary as if
    every method had stopped after N optimiser steps' worth of rollouts: the
    gradient run's first N evaluations, the baselines' generations that fit in N
    of them (neither search depends on its budget except where it stops, so this
    is the run at budget N), each method's best point there judged on the
    held-out arms.

    With ``[tuning.data] validation_batch`` every method's point is picked on
    the validation arms at the same checks: the gradient run's best training
    point after every ``test_every`` evaluations, each baseline's best point
    at the same count of rollouts (``Picks``; ``doc['validation']`` says which). The checks are
    outside every method's budget and clock alike.
    """
    shared = setup(problem, settings, log)
    result, points = _gradient_run(shared, settings, log)
    grad_curve = gradient_curve(result, settings.data.train_batch, shared.cost)
    budget = int(grad_curve[-1]["rollouts"])
    searches = _searches(settings, shared.theta0.size)
    _check_budget(budget, settings, searches[0][2])
    runs, more = _search_runs(shared, settings, searches, budget, log)
    judge = Judge(problem, shared)
    picks = Picks(result, grad_curve, runs, judge.score)
    doc = _summary(result, grad_curve, runs, shared.cost, budget)
    doc["solvers"] = {"gradient": problem.task.sim.solver.method, "searches": shared.solver}
    n_all = len(result.history)
    doc["gradient"] |= judge.judged(picks.theta("gradient", n_all, result.best_theta))
    for name, run in runs.items():
        doc[name] |= judge.judged(picks.theta(name, n_all, run.best_theta))
    doc["start"] = judge.judged(shared.theta0)  # the config's own gains (the paper's)
    rows = [n for n in settings.baselines.budgets if n < n_all] + [n_all]
    batch_size = settings.data.train_batch
    doc["by_budget"] = [
        at_budget(n, result, points, runs, batch_size, shared.cost, judge.at_budget, picks)
        for n in rows
    ]
    if judge.score is not None:
        doc["validation"] = picks.summary(rows)
    if more:
        spread = [(run, Picks(result, grad_curve, {"cma-es": run}, judge.score)) for run in more]
        doc["cma_seeds"] = seed_spread(doc["by_budget"], spread, grad_curve, judge.at_budget)
    return doc


class Setup(NamedTuple):
    """What every method of a comparison shares (``setup``): the gradient ``vg``, the
    forward loss ``evaluate``, the arms (``train``, its first ``batch``, the held-out
    ``draws``, the ``validation`` arms or None), the start ``theta0``, the effort weight
    ``lam``, the searches' loss ``searched`` and ``solver``, and ``cost``: one gradient in
    forward rollouts."""

    vg: Any
    evaluate: Any
    train: Any
    batch: Any
    draws: list
    validation: Any
    theta0: Any
    lam: Any
    searched: Any
    solver: str
    cost: float


def setup(problem: Problem, settings: TuningSettings, log) -> Setup:
    """The comparison's shared parts, each compiled once."""
    vg, evaluate = objective(problem, settings.loss, settings.checkpoint)
    train, test = datasets(problem, settings.data._replace(fresh=False))
    draws = held_out_draws(problem, settings.data, test)  # the first is the test set
    validation = validation_set(problem, settings.data)
    batch, lam = train(0), as_weight(settings.loss.effort_weight)
    theta0 = jnp.asarray(unconstrain(problem.gm))
    # The searches' rollouts, and the unit of the budget, are the faster forward loss.
    search_problem = unrolled(problem)
    searched = forward_loss(search_problem, settings.loss)
    own = search_problem is problem  # then the searches' loss is `evaluate`'s: no second compile
    unit = evaluate if own else jax.jit(searched)
    cost = baselines.gradient_cost(vg, unit, (theta0, batch, lam))
    log(f"one gradient costs {cost:.2f} forward rollouts")
    solver = search_problem.task.sim.solver.method
    if not own:
        log(f"the searches run solver {solver!r}: RK4 unrolled, the faster forward loss")
    return Setup(vg, evaluate, train, batch, draws, validation, theta0, lam, searched, solver, cost)


class Recording:
    """The gradient ``vg``, keeping every point it is evaluated at, in order."""

    def __init__(self, vg):
        self.vg, self.points = vg, []

    def __call__(self, theta, scenarios, lam):
        self.points.append(np.asarray(theta, np.float64))
        return self.vg(theta, scenarios, lam)


def _gradient_run(setup: Setup, settings: TuningSettings, log):
    """The gradient run on the fixed training batch: its result and every point it
    evaluated."""
    recorded = Recording(setup.vg)
    t = time.perf_counter()
    opt = make_optimizer(settings.optim, settings.loop.steps)
    batches = Batches(setup.train, validation=setup.validation)
    result = tune(
        recorded, setup.evaluate, setup.theta0, opt, settings.loop, batches, lam=setup.lam
    )
    log(f"gradient: best {result.best_loss:.6g} in {time.perf_counter() - t:.0f} s")
    return result, recorded.points


def _searches(settings: TuningSettings, dim: int) -> list[tuple]:
    """(name, search, population, options) of CMA-ES and, if asked, random search."""
    bs = settings.baselines
    cma_pop = bs.popsize or _cma_popsize(dim)
    searches = [
        ("cma-es", baselines.cma_es, cma_pop, {"sigma0": bs.sigma0, "popsize": bs.popsize or None})
    ]
    if bs.random_popsize:
        extra = {"scale": bs.random_scale, "popsize": bs.random_popsize}
        searches.append(("random", baselines.random_search, bs.random_popsize, extra))
    return searches


def _search_runs(setup: Setup, settings: TuningSettings, searches, budget: int, log):
    """Each search at ``budget`` rollouts ({name: SearchResult}), and CMA-ES again from
    the next ``cma_seeds - 1`` seeds: one run is one draw of a random search."""
    many = baselines.population_loss(setup.searched)
    args = (many, setup.theta0, setup.batch, setup.lam)
    runs = {}
    for name, fn, pop, extra in searches:
        jax.block_until_ready(many(jnp.tile(setup.theta0, (pop, 1)), setup.batch, setup.lam))
        t = time.perf_counter()  # compiled first: the clock times the search alone
        kw = {"budget": budget, "batch": settings.data.train_batch, "seed": settings.data.seed}
        runs[name] = fn(*args, **kw, **extra)
        log(f"{name}: best {runs[name].best_loss:.6g} in {time.perf_counter() - t:.0f} s")
    more = []
    _, fn, _, extra = searches[0]
    for i in range(1, settings.baselines.cma_seeds):
        seed = settings.data.seed + i
        kw = {"budget": budget, "batch": settings.data.train_batch, "seed": seed, **extra}
        more.append(fn(*args, **kw))
        log(f"cma-es, seed {seed}: best {more[-1].best_loss:.6g}")
    return runs, more


class Judge:
    """A point judged on data no method tuned on: the held-out draws (and its gains),
    and its score on the validation arms (``score`` is None without them)."""

    def __init__(self, problem: Problem, setup: Setup):
        self.gm, self.evaluate, self.lam = problem.gm, setup.evaluate, setup.lam
        self.draws, self.validation = setup.draws, setup.validation
        self.score = None if setup.validation is None else self._score

    def held_out(self, theta, per_arm: bool = False) -> dict:
        """The mean, median and worst arm of the test set (the first draw) at ``theta``:
        one failing arm can set the mean. The mean of the per-arm losses whatever the
        training risk measure. With more draws the worst arm of every draw too: which
        method's worst arm is the lower on one draw of a few hundred arms is partly
        the draw's doing."""
        pers = [
            np.asarray(self.evaluate(jnp.asarray(theta), t, self.lam)[1].per_sample)
            for t in self.draws
        ]
        per = pers[0].astype(np.float64)
        doc = {
            "test": float(np.mean(per)),
            "test_median": float(np.median(per)),
            "test_worst": float(np.max(per)),
        }
        if len(self.draws) > 1:
            worst = [float(np.max(p)) for p in pers]
            doc |= {"test_worst_draws": worst, "test_worst_median": float(np.median(worst))}
        return doc | ({"test_per_arm": per.tolist()} if per_arm else {})

    def gains(self, theta) -> dict:
        return {"gains": gains_to_dict(jax.device_get(constrain(self.gm, jnp.asarray(theta))))}

    def judged(self, theta) -> dict:
        """A method's final point: its held-out arms, one loss each, and its gains."""
        return self.held_out(theta, per_arm=True) | self.gains(theta)

    def at_budget(self, theta) -> dict:
        """A budget's point: its held-out summary, and its gains to judge it again."""
        return self.held_out(theta) | self.gains(theta)

    def _score(self, theta) -> float:
        return float(self.evaluate(jnp.asarray(theta), self.validation, self.lam)[0])


def unrolled(problem):
    """``problem`` with RK4's stages unrolled where its config loops them on a
    planar arm.

    ``solver = "rk4-loop"`` is the same method as ``"rk4"``, equal to rounding;
    on a planar arm the loop compiles the gradient in half the time and the
    unrolled stages run the forward loss faster (the 4-link arm's,
    benchmarks/gradient.py --config configs/tune-4link.toml), so the
    gradient-free searches get the unrolled one. A 3-D chain keeps the loop,
    which it has to cut its compile time (configs/panda-tune.toml)."""
    looped = problem.task.sim.solver.method == "rk4-loop"
    chain = isinstance(problem.task.plant, ChainPlant)
    return with_solver(problem, "rk4") if looped and not chain else problem


def _check_budget(budget: int, settings, cma_popsize: int) -> None:
    """Each baseline must afford one generation of its population on the batch."""
    batch = settings.data.train_batch
    need = max(cma_popsize, settings.baselines.random_popsize) * batch
    if budget < need:
        raise invalid(
            "tuning.optimizer.steps",
            f"the gradient run's budget of {budget} rollouts is less than one population "
            f"of the baselines ({need} rollouts)",
            f"raise steps to at least {settings.loop.steps * need // max(budget, 1) + 1}",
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
        "gradient": {
            "best": result.best_loss,
            "wall": grad_curve[-1]["wall"],
            "curve": grad_curve,
            "evaluations": len(result.history),
            "validations": result.validations,  # the checks its point is picked from
            # Rejected steps: non-finite loss or gradient, or an exploding gradient.
            "rejected": [
                {
                    "step": h["step"],
                    "loss": h["loss"],
                    "grad_norm": h["grad_norm"],
                    "finite": bool(np.isfinite(h["loss"]) and np.isfinite(h["grad_norm"])),
                }
                for h in result.history
                if not h["accepted"]
            ],
        },
        "cma-es": {"best": cma.best_loss, "wall": cma_wall, "curve": cma.history},
        "gradient_reaches_cma_final": None
        if reach is None
        else {
            "wall": reach["wall"],
            "rollouts": reach["rollouts"],
            "fraction_of_cma_wall": reach["wall"] / cma_wall,
        },
        "within_of_best": within_of_best({"gradient": grad_curve, "cma-es": cma.history}),
    }
    if "random" in runs:
        rnd = runs["random"]
        doc["random"] = {
            "best": rnd.best_loss,
            "wall": rnd.history[-1]["wall"],
            "curve": rnd.history,
        }
    return doc


__all__ = [
    "Judge",
    "Recording",
    "Setup",
    "run_comparison",
    "setup",
    "unrolled",
]
