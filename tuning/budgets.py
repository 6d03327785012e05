"""A comparison read at a budget: each method's best loss so far against rollouts, the
point it returns within a budget (on validation arms: ``Picks``), when it came within
a tolerance of the best loss found, and the spread of CMA-ES's results over seeds.

Functions of the gradient run's history and the searches' results
(``tuning.compare.run_comparison`` builds its ``by_budget``, ``validation`` and
``cma_seeds`` with them); nothing here runs a rollout.
"""

from __future__ import annotations

import numpy as np

from tuning.optimize import best_check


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
        entries = [with_all(first)] if first else []
        for run, picks in runs:
            k = generations_within(run, grad[-1]["rollouts"])
            if not k:
                continue
            curves = {"gradient": grad, "cma-es": run.history[:k]}
            within = within_of_best(curves, (0.001,))["0.001"]
            entry = search_at(run, "cma-es", n, k, held_out, picks) | {"within": within}
            entries.append(with_all(entry))
        g = with_all(row["gradient"])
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


def with_all(entry: dict) -> dict:
    """``entry`` with ``test_worst_all``, its worst arm over every held-out draw."""
    if "test_worst_draws" not in entry:
        return entry
    return entry | {"test_worst_all": max(entry["test_worst_draws"])}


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


def at_budget(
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
        k = generations_within(run, budget)
        if name == "cma-es" and k:  # within_of_best: of the gradient and CMA-ES, as at the end
            curves[name] = run.history[:k]
        row[name] = search_at(run, name, n, k, held_out, picks)
    row["within_of_best"] = within_of_best(curves)
    return row


def generations_within(run, budget: float) -> int:
    """How many of a search's generations fit in ``budget`` rollouts."""
    return sum(1 for p in run.history if p["rollouts"] <= budget)


def search_at(run, name: str, n: int, k: int, held_out, picks) -> dict | None:
    """Search ``name``'s result after its first k generations (the budget of n
    gradient steps): its best loss, wall time and held-out results at its point
    there (``picks``); None where no generation fits."""
    if not k:
        return None
    last = run.history[k - 1]
    return {"best": last["best"], "wall": last["wall"]} | held_out(
        picks.theta(name, n, run.thetas[k - 1])
    )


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
    "SPREAD",
    "Picks",
    "at_budget",
    "best_prefix",
    "first_reaching",
    "generations_within",
    "gradient_curve",
    "search_at",
    "seed_spread",
    "with_all",
    "within_of_best",
]
