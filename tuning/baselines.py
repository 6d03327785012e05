"""Gradient-free baselines on the same loss, the same samples and the same budget.

The budget is counted in rollouts: a candidate evaluated on a batch of B
scenarios costs B; one loss-and-gradient evaluation costs B times its measured
cost relative to the forward loss (``gradient_cost``), so gradient tuning is
charged for what its gradients really take. Candidates are evaluated a whole
population at a time (one vmapped call), which is the fastest these methods
can run here: the wall-time comparison does not handicap them.
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc.errors import invalid


class SearchResult(NamedTuple):
    """history: one dict per generation: rollouts spent, wall time [s], best loss so far;
    thetas: the best point so far after each generation (so a shorter budget's result
    is a prefix of a longer one's: the search does not depend on its budget)."""

    method: str
    best_theta: np.ndarray
    best_loss: float
    history: list
    thetas: tuple = ()


def population_loss(loss: Callable) -> Callable:
    """jitted ``(thetas (P, k), scenarios, lam) -> losses (P,)`` from a ``make_loss`` loss."""
    return jax.jit(jax.vmap(lambda th, scn, lam: loss(th, scn, lam)[0], in_axes=(0, None, None)))


def gradient_cost(value_and_grad, evaluate, args, repeats: int = 7) -> float:
    """Median time of one loss-and-gradient call over the median forward-only time
    (both compiled first, their calls alternated so that load from other jobs on
    a shared machine hits both alike): what one gradient is worth in rollouts."""
    fns, times = (value_and_grad, evaluate), ([], [])
    for f in fns:
        jax.block_until_ready(f(*args))
    for _ in range(repeats):
        for f, out in zip(fns, times, strict=True):
            t = time.perf_counter()
            jax.block_until_ready(f(*args))
            out.append(time.perf_counter() - t)
    return statistics.median(times[0]) / statistics.median(times[1])


def _finite_or_worst(f: np.ndarray) -> np.ndarray:
    # CMA-ES ranks candidates: a diverged one must rank last, not poison the update.
    finite = np.isfinite(f)
    worst = np.max(f[finite]) if finite.any() else 1.0
    return np.where(finite, f, 10 * abs(worst) + 1e6)


def _search(method, propose, tell, evaluate_many, scenarios, lam, budget, batch, popsize):
    """The shared loop: propose a population, evaluate it, record best-so-far."""
    best_theta, best, spent, history, thetas = None, math.inf, 0, [], []
    t0 = time.perf_counter()
    while spent + popsize * batch <= budget:
        x = propose()
        f = np.asarray(evaluate_many(jnp.asarray(x), scenarios, lam), np.float64)
        spent += len(x) * batch
        tell(x, _finite_or_worst(f))
        i = int(np.nanargmin(np.where(np.isfinite(f), f, np.inf))) if np.isfinite(f).any() else -1
        if i >= 0 and f[i] < best:
            best, best_theta = float(f[i]), np.asarray(x[i], np.float64)
        history.append({"rollouts": spent, "wall": time.perf_counter() - t0, "best": best})
        thetas.append(best_theta)
    return SearchResult(method, best_theta, best, history, tuple(thetas))


def cma_es(
    evaluate_many,
    theta0,
    scenarios,
    lam,
    *,
    budget: int,
    batch: int,
    sigma0: float = 0.5,
    popsize: int | None = None,
    seed: int = 0,
) -> SearchResult:
    """CMA-ES (the ``cma`` package) from theta0 with step size sigma0 in theta space."""
    try:
        import cma
    except ImportError:
        raise invalid(
            "tuning.baseline",
            "CMA-ES needs the 'cma' package",
            "pip install 'jgsmc[cma]' (or pip install cma)",
        ) from None
    opts = {"seed": seed + 1, "verbose": -9}
    if popsize:
        opts["popsize"] = popsize
    es = cma.CMAEvolutionStrategy(np.asarray(theta0, np.float64), sigma0, opts)
    return _search(
        "cma-es",
        lambda: np.asarray(es.ask()),
        lambda x, f: es.tell(list(x), list(f)),
        evaluate_many,
        scenarios,
        lam,
        budget,
        batch,
        es.popsize,
    )


def random_search(
    evaluate_many,
    theta0,
    scenarios,
    lam,
    *,
    budget: int,
    batch: int,
    scale: float = 1.0,
    popsize: int = 16,
    seed: int = 0,
) -> SearchResult:
    """Gaussian samples theta0 + scale N(0, I) (log-normal gains for the 'log' map);
    the first population includes theta0 itself."""
    rng = np.random.default_rng(seed)
    theta0 = np.asarray(theta0, np.float64)
    first = [True]

    def propose():
        x = theta0 + scale * rng.standard_normal((popsize, theta0.size))
        if first[0]:
            x[0], first[0] = theta0, False
        return x

    return _search(
        "random", propose, lambda x, f: None, evaluate_many, scenarios, lam, budget, batch, popsize
    )


__all__ = ["SearchResult", "cma_es", "gradient_cost", "population_loss", "random_search"]
