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

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc.errors import invalid
from jgsmc.plants.chain import ChainPlant
from tuning import baselines
from tuning.optimize import as_weight, best_check, tune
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
    setup = Setup.build(problem, settings, log)
    result, points = _gradient_run(setup, settings, log)
    grad_curve = gradient_curve(result, settings.data.train_batch, setup.cost)
    budget = int(grad_curve[-1]["rollouts"])
    searches = _searches(settings, setup.theta0.size)
    _check_budget(budget, settings, searches[0][2])
    runs, more = _search_runs(setup, settings, searches, budget, log)
    judge = Judge(problem, setup, settings)
    picks = Picks(result, grad_curve, runs, judge.score)
    doc = _summary(result, grad_curve, runs, setup.cost, budget)
    doc["solvers"] = {"gradient": problem.task.sim.solver.method, "searches": setup.solver}
    n_all = len(result.history)
    doc["gradient"] |= judge.judged(picks.theta("gradient", n_all, result.best_theta))
    for name, run in runs.items():
        doc[name] |= judge.judged(picks.theta(name, n_all, run.best_theta))
    doc["start"] = judge.judged(setup.theta0)  # the config's own gains (the paper's)
    rows = [n for n in settings.baselines.budgets if n < n_all] + [n_all]
    batch_size = settings.data.train_batch
    doc["by_budget"] = [
        _at_budget(n, result, points, runs, batch_size, setup.cost, judge.at_budget, picks)
        for n in rows
    ]
    if judge.score is not None:
        doc["validation"] = picks.summary(rows)
    if more:
        spread = [(run, Picks(result, grad_curve, {"cma-es": run}, judge.score)) for run in more]
        doc["cma_seeds"] = seed_spread(doc["by_budget"], spread, grad_curve, judge.at_budget)
    return doc


class Setup:
    """What every method of a comparison shares: the gradient, the forward loss, the
    arms (training batch, held-out draws, validation), the start, the effort weight,
    the searches' loss and solver, and the gradient's cost in forward rollouts."""

    @classmethod
    def build(cls, problem: Problem, settings: TuningSettings, log) -> Setup:
        self = cls()
        self.vg, self.evaluate = objective(problem, settings.loss, settings.optim)
        self.train, test = datasets(problem, settings.data._replace(fresh=False))
        self.draws = held_out_draws(problem, settings.data, test)  # the first is the test set
        self.validation = validation_set(problem, settings.data)
        self.batch, self.lam = self.train(0), as_weight(settings.loss.effort_weight)
        self.theta0 = jnp.asarray(unconstrain(problem.gm))
        # The searches' rollouts, and the unit of the budget, are the faster forward loss.
        search_problem = unrolled(problem)
        self.searched = forward_loss(search_problem, settings.loss)
        own = search_problem is problem  # then the searches' loss is `evaluate`'s: no 2nd compile
        unit = self.evaluate if own else jax.jit(self.searched)
        self.cost = baselines.gradient_cost(self.vg, unit, (self.theta0, self.batch, self.lam))
        log(f"one gradient costs {self.cost:.2f} forward rollouts")
        self.solver = search_problem.task.sim.solver.method
        if not own:
            log(f"the searches run solver {self.solver!r}: RK4 unrolled, the faster forward loss")
        return self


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
    result = tune(
        recorded,
        setup.evaluate,
        setup.theta0,
        settings.optim._replace(fresh_samples=False),
        train=setup.train,
        validation=setup.validation,
        lam=setup.lam,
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

    def __init__(self, problem: Problem, setup: Setup, settings: TuningSettings):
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


# The held-out measures ``seed_spread`` summarises over CMA-ES's runs.
SPREAD = ("best", "test", "test_worst", "test_worst_median", "test_worst_all")


def seed_spread(rows: list, runs: list, grad_curve: list, held_out) -> list[dict]:
    """Per budget row of ``by_budget``: every CMA-ES run's result there (the row's
    own first, then ``runs``' (SearchResult, Picks) pairs, seeds data.seed + 1,
    ...), and per measure of SPREAD their median, least and most, and on how
    many runs it is below the gradient's. Each run's ``within`` is when it and
    the gradient came within 0.1 % of the lower of their two best losses."""
    out = []
    for row in rows:
        n, grad = row["steps"], grad_curve[: row["steps"]]
        # Seed 0 is the row's own CMA-ES (None where one generation did not fit).
        first = row["cma-es"] and row["cma-es"] | {"within": row["within_of_best"]["0.001"]}
        entries = [_with_all(first)] if first else []
        for run, picks in runs:
            k = _generations_within(run, grad[-1]["rollouts"])
            if not k:
                continue
            curves = {"gradient": grad, "cma-es": run.history[:k]}
            within = within_of_best(curves, (0.001,))["0.001"]
            entry = _search_at(run, "cma-es", n, k, held_out, picks) | {"within": within}
            entries.append(_with_all(entry))
        g = _with_all(row["gradient"])
        summary = {}
        for key in SPREAD:
            values = [e[key] for e in entries if key in e]
            if values and key in g:
                summary[key] = {
                    "median": float(np.median(values)),
                    "min": min(values),
                    "max": max(values),
                    "below_gradient": sum(v < g[key] for v in values),
                    "runs": len(values),
                }
        out.append({"steps": n, "runs": entries, "summary": summary})
    return out


def _with_all(entry: dict) -> dict:
    """``entry`` with ``test_worst_all``, its worst arm over every held-out draw."""
    if "test_worst_draws" not in entry:
        return entry
    return entry | {"test_worst_all": max(entry["test_worst_draws"])}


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


def best_prefix(result, points, n: int):
    """The gradient run's best accepted point among its first n evaluations (as
    ``tuning.optimize`` picks it: the lowest loss, the first of equals)."""
    best, theta = np.inf, None
    for h, p in zip(result.history[:n], points[:n], strict=True):
        if h["accepted"] and h["loss"] < best:
            best, theta = h["loss"], p
    return best, theta


class Picks:
    """Each method's point on the validation arms, at the gradient run's checks.

    A check after the gradient run's e-th evaluation scores its best training
    point so far (``tuning.optimize.tune``'s ``validations``) and each
    baseline's best point after as many rollouts (``gradient_curve``'s at e).
    A method's point at a budget is its lowest score among the checks within
    it, the first of equals. Without validation arms (``score`` None) it is
    the lowest training loss's."""

    def __init__(self, result, grad_curve: list, runs: dict, score):
        self.checks = list(result.validations) if score is not None else []
        self.rollouts = [grad_curve[c["evals"] - 1]["rollouts"] for c in self.checks]
        self.runs, self.score, self.cache = runs, score, {}

    def _pick(self, name: str, n: int) -> dict | None:
        """Method ``name``'s lowest finite check within n evaluations (evals, loss,
        theta; ``tuning.optimize.best_check``'s rule), or None."""
        scored = []
        for c, r in zip(self.checks, self.rollouts, strict=True):
            if c["evals"] > n:
                break
            if name == "gradient":
                scored.append(c | {"theta": np.asarray(c["theta"], np.float64)})
                continue
            run = self.runs[name]
            k = sum(1 for p in run.history if p["rollouts"] <= r)
            if not k:
                continue
            if (name, k) not in self.cache:
                self.cache[name, k] = self.score(run.thetas[k - 1])
            scored.append(
                {"evals": c["evals"], "loss": self.cache[name, k], "theta": run.thetas[k - 1]}
            )
        return best_check(scored)

    def theta(self, name: str, n: int, fallback):
        """Method ``name``'s point within n evaluations (``fallback`` without checks)."""
        pick = self._pick(name, n)
        return fallback if pick is None else pick["theta"]

    def summary(self, rows: list) -> dict:
        """Per budget row and method: the picked check's evaluations and score."""
        doc = {"checks": len(self.checks), "by_budget": []}
        for n in rows:
            row = {"steps": n}
            for name in ["gradient", *self.runs]:
                pick = self._pick(name, n)
                if pick is not None:
                    row[name] = {"evals": pick["evals"], "validation": pick["loss"]}
            doc["by_budget"].append(row)
        return doc


def _at_budget(
    n: int, result, points, runs, batch: int, cost: float, held_out, picks: Picks
) -> dict:
    """The comparison as if the gradient run had stopped after n evaluations and
    every baseline at that budget: final losses, times to within 1 % and 0.1 %
    of the best either found, and held-out results (``held_out(theta)``: the
    held-out summary and the point's gains) of each method's point there
    (``picks``)."""
    grad = gradient_curve(result, batch, cost)[:n]
    budget = grad[-1]["rollouts"]
    best, theta = best_prefix(result, points, n)
    theta = picks.theta("gradient", n, theta)
    row = {
        "steps": n,
        "budget_rollouts": int(budget),
        "gradient": {"best": best, "wall": grad[-1]["wall"]} | held_out(theta),
    }
    curves = {"gradient": grad}
    for name, run in runs.items():
        k = _generations_within(run, budget)
        if name == "cma-es" and k:  # within_of_best: of the gradient and CMA-ES, as at the end
            curves[name] = run.history[:k]
        row[name] = _search_at(run, name, n, k, held_out, picks)
    row["within_of_best"] = within_of_best(curves)
    return row


def _generations_within(run, budget: float) -> int:
    """How many of a search's generations fit in ``budget`` rollouts."""
    return sum(1 for p in run.history if p["rollouts"] <= budget)


def _search_at(run, name: str, n: int, k: int, held_out, picks) -> dict | None:
    """Search ``name``'s result after its first k generations (the budget of n
    gradient steps): its best loss, wall time and held-out results at its point
    there (``picks``); None where no generation fits."""
    if not k:
        return None
    last = run.history[k - 1]
    return {"best": last["best"], "wall": last["wall"]} | held_out(
        picks.theta(name, n, run.thetas[k - 1])
    )


def _check_budget(budget: int, settings, cma_popsize: int) -> None:
    """Each baseline must afford one generation of its population on the batch."""
    batch = settings.data.train_batch
    need = max(cma_popsize, settings.baselines.random_popsize) * batch
    if budget < need:
        raise invalid(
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


__all__ = [
    "Judge",
    "Picks",
    "Recording",
    "Setup",
    "best_prefix",
    "first_reaching",
    "gradient_curve",
    "run_comparison",
    "seed_spread",
    "unrolled",
    "within_of_best",
]
