"""Gradient tuning against CMA-ES and random search: same loss, samples and budget.

    python -m jgsmc.app.compare configs/tune.toml --out runs/compare

Gradient tuning runs ``[tuning.optimizer]`` on the fixed training batch; its
budget in rollouts is (loss-and-gradient evaluations) x (batch) x (the measured
cost of one gradient in forward rollouts, ``baselines.gradient_cost``). CMA-ES
and random search then get that many rollouts on the same batch. Every method
is compiled before its clock starts, so the wall times compare the searches,
not the compilers. Writes compare.json (curves and the summary), compare.png (best training loss so
far against rollouts and against wall time) and ecdf.png (the held-out per-arm
losses of each method's gains and of the starting gains).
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
    from jgsmc.app.tuning import (
        datasets,
        forward_loss,
        held_out_draws,
        objective,
        validation_set,
    )
    from tuning import baselines
    from tuning.optimize import as_weight, tune
    from tuning.params import unconstrain

    vg, evaluate = objective(problem, settings.loss, settings.optim)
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
    search_solver = search_problem.task.sim.solver.method
    if not own:
        log(f"the searches run solver {search_solver!r}: RK4 unrolled, the faster forward loss")
    points = []  # every point the gradient run evaluated, in order

    def recorded(theta, scenarios, lam):
        points.append(np.asarray(theta, np.float64))
        return vg(theta, scenarios, lam)

    t = time.perf_counter()
    result = tune(
        recorded,
        evaluate,
        theta0,
        settings.optim._replace(fresh_samples=False),
        train=train,
        validation=validation,
        lam=lam,
    )
    log(f"gradient: best {result.best_loss:.6g} in {time.perf_counter() - t:.0f} s")
    grad_curve = gradient_curve(result, settings.data.train_batch, cost)
    budget = int(grad_curve[-1]["rollouts"])
    bs = settings.baselines
    cma_pop = bs.popsize or _cma_popsize(theta0.size)
    _check_budget(budget, settings, cma_pop)
    many = baselines.population_loss(searched)
    searches = [
        ("cma-es", baselines.cma_es, cma_pop, {"sigma0": bs.sigma0, "popsize": bs.popsize or None})
    ]
    if bs.random_popsize:
        searches.append(
            (
                "random",
                baselines.random_search,
                bs.random_popsize,
                {"scale": bs.random_scale, "popsize": bs.random_popsize},
            )
        )
    runs = {}
    for name, fn, pop, extra in searches:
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
    more = []  # CMA-ES again from the next seeds: one run is one draw of a random search
    _, fn, _, extra = searches[0]
    for i in range(1, bs.cma_seeds):
        seed = settings.data.seed + i
        kw = {"budget": budget, "batch": settings.data.train_batch, "seed": seed, **extra}
        more.append(fn(many, theta0, batch, lam, **kw))
        log(f"cma-es, seed {seed}: best {more[-1].best_loss:.6g}")

    def held_out(theta, per_arm: bool = False) -> dict:
        # The held-out arms: each method's best point on data none of them tuned on;
        # the median and the worst arm too, since one failing arm can set the mean.
        # The mean of the per-arm losses whatever the training risk measure.
        # With test_draws > 1 the worst arm of every draw too: which method's worst arm
        # is the lower on one draw of a few hundred arms is partly the draw's doing.
        pers = [np.asarray(evaluate(jnp.asarray(theta), t, lam)[1].per_sample) for t in draws]
        per = pers[0].astype(np.float64)
        doc = {
            "test": float(np.mean(per)),
            "test_median": float(np.median(per)),
            "test_worst": float(np.max(per)),
        }
        if len(draws) > 1:
            worst = [float(np.max(p)) for p in pers]
            doc |= {"test_worst_draws": worst, "test_worst_median": float(np.median(worst))}
        return doc | ({"test_per_arm": per.tolist()} if per_arm else {})

    def gains(theta) -> dict:
        from jgsmc.app.config import gains_to_dict
        from tuning.params import constrain

        return {"gains": gains_to_dict(jax.device_get(constrain(problem.gm, jnp.asarray(theta))))}

    def judged(theta) -> dict:  # a method's final point: its held-out arms and its gains
        return held_out(theta, per_arm=True) | gains(theta)

    def at_budget(theta) -> dict:  # a budget's point: held out, and its gains to judge again
        return held_out(theta) | gains(theta)

    score = None
    if validation is not None:

        def score(theta) -> float:
            return float(evaluate(jnp.asarray(theta), validation, lam)[0])

    picks = Picks(result, grad_curve, runs, score)
    doc = _summary(result, grad_curve, runs, cost, budget)
    doc["solvers"] = {"gradient": problem.task.sim.solver.method, "searches": search_solver}
    n_all = len(result.history)
    doc["gradient"] |= judged(picks.theta("gradient", n_all, result.best_theta))
    for name, run in runs.items():
        doc[name] |= judged(picks.theta(name, n_all, run.best_theta))
    doc["start"] = judged(theta0)  # the config's own gains (the paper's)
    rows = [n for n in bs.budgets if n < n_all] + [n_all]
    batch_size = settings.data.train_batch
    doc["by_budget"] = [
        _at_budget(n, result, points, runs, batch_size, cost, at_budget, picks) for n in rows
    ]
    if score is not None:
        doc["validation"] = picks.summary(rows)
    if more:
        spread = [(run, Picks(result, grad_curve, {"cma-es": run}, score)) for run in more]
        doc["cma_seeds"] = seed_spread(doc["by_budget"], spread, grad_curve, at_budget)
    return doc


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
    from jgsmc.app.tuning import with_solver
    from jgsmc.plants.chain import ChainPlant

    looped = problem.task.sim.solver.method == "rk4-loop"
    chain = isinstance(problem.task.plant, ChainPlant)
    return with_solver(problem, "rk4") if looped and not chain else problem


def _best_prefix(result, points, n: int):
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
        from tuning.optimize import best_check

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
    best, theta = _best_prefix(result, points, n)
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


def comparison_figure(doc: dict):
    """Best training loss so far against rollouts (left) and wall time (right)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for name, style in (("gradient", "-"), ("cma-es", "--"), ("random", ":")):
        if name not in doc:
            continue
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


ECDF_LABELS = {
    "start": "start (the config's gains)",
    "gradient": "gradient",
    "cma-es": "CMA-ES",
    "random": "random search",
}


def ecdf_figure(doc: dict, title: str = ""):
    """The empirical CDF of the held-out per-arm loss of each method's best point
    and of the starting gains: the fraction of held-out arms at or below a loss.
    The right end of each curve is its worst arm."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.add_subplot()
    for name, style in (("start", ":"), ("gradient", "-"), ("cma-es", "--"), ("random", "-.")):
        if name not in doc or "test_per_arm" not in doc[name]:
            continue
        x = np.sort(np.asarray(doc[name]["test_per_arm"], np.float64))
        y = np.arange(1, x.size + 1) / x.size
        label = f"{ECDF_LABELS[name]}: mean {np.mean(x):.4g}, worst {x[-1]:.4g}"
        ax.step(x, y, style, where="post", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("held-out per-arm loss (log scale)", fontsize=9)
    ax.set_ylabel("fraction of held-out arms ≤ loss", fontsize=9)
    ax.grid(True, lw=0.4, alpha=0.5, which="both")
    ax.legend(fontsize=7, loc="lower right")
    if title:
        ax.set_title(title, fontsize=9)
    return fig


def budget_lines(doc: dict) -> list[str]:
    """One line per budget of ``by_budget``: each method's lowest training loss, its
    time to within 1 % and 0.1 % of the best either found, its held-out mean and
    worst arm, and with validation arms the check its point was picked at."""

    def when(hit):
        return "never" if hit is None else f"{hit['wall']:.1f} s"

    lines = []
    picks = doc.get("validation", {}).get("by_budget", [])
    for i, row in enumerate(doc["by_budget"]):
        parts = [f"{row['steps']} steps ({row['budget_rollouts']} rollouts):"]
        for name in ("gradient", "cma-es"):
            r = row.get(name)
            if r is None:
                parts.append(f"{name} not one generation")
                continue
            w = row["within_of_best"]
            pick = picks[i].get(name) if i < len(picks) else None
            at = "" if pick is None else f"; its point the check after {pick['evals']}"
            parts.append(
                f"{name} {r['best']:.7g} (1 % {when(w['0.01'].get(name))}, "
                f"0.1 % {when(w['0.001'].get(name))}; held out mean {r['test']:.5g}, "
                f"worst {r['test_worst']:.4g}{_draws_text(r)}{at})"
            )
        lower = worst_lower(row)
        if lower:
            parts.append(f"the gradient's worst arm the lower on {lower[0]} of {lower[1]} draws")
        lines.append(" ".join(parts))
        if i < len(doc.get("cma_seeds", [])):
            lines.append("  " + spread_text(doc["cma_seeds"][i]["summary"]))
    return lines


def spread_text(summary: dict) -> str:
    """One line of ``seed_spread``'s summary of a budget row."""
    names = {"test_worst": "test-set worst arm", "test_worst_median": "median worst arm"}
    parts = []
    for key, name in names.items():
        s = summary.get(key)
        if s:
            parts.append(
                f"{name} {s['median']:.6g} [{s['min']:.6g}, {s['max']:.6g}], "
                f"below the gradient's on {s['below_gradient']}"
            )
    runs = max((s["runs"] for s in summary.values()), default=0)
    return f"CMA-ES over {runs} seeds, median [least, most]: " + "; ".join(parts)


def _draws_text(r: dict) -> str:
    draws = r.get("test_worst_draws")
    if not draws:
        return ""
    return (
        f", median over {len(draws)} draws {r['test_worst_median']:.6g}, "
        f"worst of all {max(draws):.6g}"
    )


def worst_lower(row: dict):
    """(k, n): on k of the n held-out draws the gradient's worst arm is below
    CMA-ES's (strictly); None with one draw or without both methods."""
    g, c = row.get("gradient"), row.get("cma-es")
    if not (g and c and "test_worst_draws" in g):
        return None
    pairs = list(zip(g["test_worst_draws"], c["test_worst_draws"], strict=True))
    return sum(a < b for a, b in pairs), len(pairs)


def add_arguments(parser) -> None:
    from jgsmc.app.tuning import add_study_arguments

    add_study_arguments(parser, "compare", "compare.json, compare.png and ecdf.png")


def run(args) -> int:
    from jgsmc.app import config as C
    from jgsmc.app import guards, interrupt
    from jgsmc.app.mc_plots import save
    from jgsmc.app.runs import RunFolder, fingerprint, write_json
    from jgsmc.app.tuning import build_problem, parse_tuning, say_diagonal_start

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
        say_diagonal_start(problem)
        doc = run_comparison(problem, settings, log=lambda s: print(s, file=sys.stderr))
        interrupt.check()
        write_json(work / "compare.json", doc)
        save(comparison_figure(doc), work / "compare.png")
        save(ecdf_figure(doc, Path(args.config or "configs/tune.toml").name), work / "ecdf.png")
    for k in ("start", "gradient", "cma-es", "random"):
        if k not in doc:
            continue
        if k == "start":
            d = doc[k]
            print(
                f"start: test loss {d['test']:.7g} (median {d['test_median']:.7g}, "
                f"worst arm {d['test_worst']:.4g})"
            )
            continue
        print(
            f"{k}: training loss {doc[k]['best']:.7g}, test loss {doc[k]['test']:.7g} "
            f"(median {doc[k]['test_median']:.7g}, worst arm {doc[k]['test_worst']:.4g}"
            f"{_draws_text(doc[k])}), {doc[k]['wall']:.1f} s"
        )
    rej = doc["gradient"]["rejected"]
    nonfinite = sum(1 for r in rej if not r["finite"])
    print(
        f"gradient: {len(rej)} of {doc['gradient']['evaluations']} steps rejected "
        f"({nonfinite} for a non-finite loss or gradient)"
    )
    print(f"gradient reaches CMA-ES's final loss: {doc['gradient_reaches_cma_final']}")
    print(f"within a tolerance of the best loss found: {doc['within_of_best']}")
    for line in budget_lines(doc):
        print(line)
    print(f"results in {out}")
    return 0


__all__ = [
    "budget_lines",
    "comparison_figure",
    "ecdf_figure",
    "first_reaching",
    "gradient_curve",
    "run_comparison",
    "seed_spread",
    "spread_text",
    "within_of_best",
    "worst_lower",
]
