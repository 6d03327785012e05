"""tuning.baselines: random search and CMA-ES spend their rollout budget and improve."""

import jax.numpy as jnp
import pytest
from helpers import batch, pd_problem

from tuning import baselines
from tuning.loss import make_loss
from tuning.params import unconstrain


@pytest.fixture(scope="module")
def pd():
    return pd_problem()


@pytest.mark.slow
def test_baselines_spend_the_budget_and_improve(pd):
    gm, sim, spec, _, _ = pd
    many = baselines.population_loss(make_loss(sim, gm, spec))
    theta0, scn, lam = jnp.asarray(unconstrain(gm)), batch(0), jnp.asarray(spec.effort_weight)
    start = float(many(jnp.tile(theta0, (4, 1)), scn, lam)[0])  # the populations' shape
    for run in (
        baselines.random_search(many, theta0, scn, lam, budget=40, batch=2, popsize=4),
        baselines.cma_es(many, theta0, scn, lam, budget=40, batch=2, popsize=4),
    ):
        assert run.history[-1]["rollouts"] == 40 and len(run.history) == 5
        assert run.best_loss <= start
