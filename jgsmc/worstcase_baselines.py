"""The worst arm found without gradients, for ``jgsmc.worstcase`` to be judged against.

Three searches of the same box in the same unit coordinates, each charged one
rollout per arm it evaluates, each reporting the worst value found against
rollouts spent:

- Monte-Carlo: the worst of N arms drawn from the sampler (its own law, not
  the box's uniform one);
- CMA-ES (the ``cma`` package, the ``cma`` extra) on the box with its bounds;
- PSY-TaLiRo (``psy-taliro``, imported as ``staliro``; the ``taliro`` extra):
  its generalised simulated annealing (``DualAnnealing``) minimising the
  robustness of one jgsmc rollout, the cost function it calls as a black box
  one sample at a time, as the falsification tools run a Simulink model.

The optional packages are imported only when their search runs.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from jgsmc.distributions import Sampler
from jgsmc.errors import invalid
from jgsmc.worstcase import Box, Objective, badness, box, evaluator, to_unit


class Found(NamedTuple):
    """method, seed; rollouts (k,) and worst (k,): the worst value found by then;
    u: the worst arm's unit coordinates (d,); value: its objective value;
    diverged: arms whose rollout diverged (reported, never ranked)."""

    method: str
    seed: int
    rollouts: np.ndarray
    worst: np.ndarray
    u: np.ndarray
    value: float
    diverged: int


def population(plant, law, gains, sampler: Sampler, sim, objective: Objective, b: Box):
    """jitted ``(u (P, d)) -> (values (P,), bad (P,))``: one rollout per arm."""
    f = evaluator(plant, law, sim, objective, b)
    many = jax.jit(jax.vmap(lambda u: f(gains, sampler.base, u)[1]))
    return lambda u: tuple(np.asarray(a) for a in many(jnp.asarray(u)))


class _Tally:
    """Best-so-far bookkeeping shared by the three searches."""

    def __init__(self, method: str, seed: int, objective: Objective, d: int):
        self.method, self.seed, self.objective = method, seed, objective
        self.spent, self.rollouts, self.worst, self.diverged = 0, [], [], 0
        self.best, self.u, self.value = -np.inf, np.full(d, 0.5), np.nan

    def add(self, u: np.ndarray, values: np.ndarray, bad: np.ndarray) -> None:
        self.spent += len(values)
        self.diverged += int(bad.sum())
        score = np.where(bad | ~np.isfinite(values), -np.inf, badness(self.objective, values))
        i = int(np.argmax(score))
        if score[i] > self.best:
            self.best, self.u, self.value = float(score[i]), np.asarray(u[i]), float(values[i])
        self.rollouts.append(self.spent)
        self.worst.append(self.value)

    def result(self) -> Found:
        rollouts, worst = np.asarray(self.rollouts), np.asarray(self.worst, np.float64)
        return Found(self.method, self.seed, rollouts, worst, self.u, self.value, self.diverged)


def monte_carlo(evaluate, sampler: Sampler, b: Box, objective, *, budget, batch, seed) -> Found:
    """The worst of ``budget`` arms drawn from the sampler, ``batch`` at a time."""
    tally = _Tally("monte-carlo", seed, objective, b.low.size)
    key = jax.random.key(seed)
    for k in range(-(-budget // batch)):
        n = min(batch, budget - k * batch)
        u = np.asarray(to_unit(b, sampler.sample(jax.random.fold_in(key, k), n)))
        tally.add(u, *evaluate(u))
    return tally.result()


def cma_es(evaluate, b: Box, objective, *, budget, seed, sigma0=0.3, popsize=None) -> Found:
    """CMA-ES in unit coordinates from the box's centre, bounded to [0, 1]^d."""
    try:
        import cma
    except ImportError:
        raise invalid(
            "worst.baselines", "CMA-ES needs the 'cma' package", "pip install 'jgsmc[cma]'"
        ) from None
    free = np.flatnonzero(b.free)
    opts = {"seed": seed + 1, "verbose": -9, "bounds": [0.0, 1.0]}
    if popsize:
        opts["popsize"] = popsize
    es = cma.CMAEvolutionStrategy(np.full(free.size, 0.5), sigma0, opts)
    tally = _Tally("cma-es", seed, objective, b.low.size)
    while tally.spent + es.popsize <= budget:
        x = np.asarray(es.ask())
        u = np.full((len(x), b.low.size), 0.5)
        u[:, free] = x
        values, bad = evaluate(u)
        tally.add(u, values, bad)
        score = np.where(bad | ~np.isfinite(values), -np.inf, badness(objective, values))
        finite = np.isfinite(score)
        floor = score[finite].min() - 1.0 if finite.any() else 0.0
        es.tell(list(x), list(-np.where(finite, score, floor)))  # cma minimises
    return tally.result()


def psy_taliro(evaluate, b: Box, objective, *, budget, seed) -> Found:
    """PSY-TaLiRo's simulated annealing over the box, one rollout per sample; its cost
    is the robustness (the value where lower is worse, minus it otherwise)."""
    try:
        import staliro
        from staliro.optimizers import DualAnnealing
    except ImportError:
        raise invalid(
            "worst.baselines", "PSY-TaLiRo needs 'psy-taliro'", "pip install 'jgsmc[taliro]'"
        ) from None
    free = np.flatnonzero(b.free)
    tally = _Tally("psy-taliro", seed, objective, b.low.size)

    @staliro.costfunc
    def cost(inputs):
        u = np.full((1, b.low.size), 0.5)
        u[0, free] = [inputs.static[f"u{i}"] for i in range(free.size)]
        values, bad = evaluate(u)
        tally.add(u, values, bad)
        score = badness(objective, values[0])
        return -float(score) if np.isfinite(score) and not bad[0] else -1e12

    options = staliro.TestOptions(
        static_inputs={f"u{i}": (0.0, 1.0) for i in range(free.size)},
        iterations=budget,
        runs=1,
        seed=seed + 1,  # staliro's seeds start at 1
    )
    staliro.staliro(cost, DualAnnealing(), options)
    found = tally.result()
    keep = found.rollouts <= budget  # scipy's annealing may overrun maxfun by a few
    return found._replace(rollouts=found.rollouts[keep], worst=found.worst[keep])


METHODS = ("monte-carlo", "cma-es", "psy-taliro")


def installed(method: str) -> bool:
    """Whether ``method``'s optional package can be imported."""
    from importlib.util import find_spec

    return {"cma-es": "cma", "psy-taliro": "staliro"}.get(method) is None or bool(
        find_spec({"cma-es": "cma", "psy-taliro": "staliro"}[method])
    )


def baselines(
    plant,
    law,
    gains,
    sampler,
    sim,
    objective,
    *,
    budget,
    seeds,
    methods=METHODS,
    batch=256,
    k_sigma=None,
) -> dict[str, list[Found]]:
    """Each of ``methods`` from each seed in ``seeds`` at ``budget`` rollouts:
    {'monte-carlo': [Found, ...], 'cma-es': [...], 'psy-taliro': [...]}."""
    b = box(sampler, k_sigma)
    evaluate = population(plant, law, gains, sampler, sim, objective, b)
    runs = {
        "monte-carlo": lambda s: monte_carlo(
            evaluate, sampler, b, objective, budget=budget, batch=batch, seed=s
        ),
        "cma-es": lambda s: cma_es(evaluate, b, objective, budget=budget, seed=s),
        "psy-taliro": lambda s: psy_taliro(evaluate, b, objective, budget=budget, seed=s),
    }
    return {m: [runs[m](s) for s in seeds] for m in methods}


__all__ = [
    "METHODS",
    "Found",
    "baselines",
    "installed",
    "cma_es",
    "monte_carlo",
    "population",
    "psy_taliro",
]
