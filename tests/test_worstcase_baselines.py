"""jgsmc.worstcase_baselines: Monte-Carlo, CMA-ES and PSY-TaLiRo on the box with a
known worst vertex, each within its budget, in the box, and honest about its best."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from helpers import DT, STEPS, rest_base, uniform

import jgsmc as J
from jgsmc import worstcase as W
from jgsmc import worstcase_baselines as B
from jgsmc.distributions import Sampler

DEG = 180.0 / np.pi
OBJ = W.Objective("max")
SIM = J.Sim(DT, STEPS, solver=J.Solver("rk4-loop"))


@functools.cache
def problem():
    base = rest_base()
    sampler = Sampler(base, (uniform(base, "q0", -0.1, 0.05),))
    b = W.box(sampler)
    pd = (J.TWO_LINK, J.ComputedTorquePD(), J.default_pd_gains())
    return sampler, b, B.population(*pd, sampler, SIM, OBJ, b)


def _check(found: B.Found, budget: int, evaluate):
    assert found.rollouts[-1] <= budget and np.all(np.diff(found.rollouts) > 0)
    assert np.all(np.diff(found.worst) >= 0)  # best so far never gets better
    assert np.all((found.u >= 0) & (found.u <= 1))
    # The reported value is the rollout of the reported arm.
    value, bad = evaluate(found.u[None])
    assert not bad[0] and float(value[0]) == pytest.approx(found.value, rel=1e-12)
    assert found.worst[-1] == found.value <= 0.1 * DEG * (1 + 1e-12)


@pytest.mark.slow
def test_monte_carlo_is_the_worst_of_its_draws():
    sampler, b, evaluate = problem()
    found = B.monte_carlo(evaluate, sampler, b, OBJ, budget=40, batch=16, seed=0)
    assert list(found.rollouts) == [16, 32, 40]
    _check(found, 40, evaluate)
    # Every draw's |e(0)| is below the vertex's 0.1 rad; the worst of 40 is near it.
    assert 0.08 * DEG < found.value < 0.1 * DEG


@pytest.mark.slow
def test_cma_es_approaches_the_vertex_within_its_budget():
    pytest.importorskip("cma")
    _, b, evaluate = problem()
    found = B.cma_es(evaluate, b, OBJ, budget=120, seed=0)
    _check(found, 120, evaluate)
    assert found.value > 0.99 * 0.1 * DEG


@pytest.mark.slow
def test_psy_taliro_drives_the_rollout_as_a_black_box():
    try:
        import staliro  # noqa: F401  (the taliro extra; skipped without it)
    except ImportError:
        pytest.skip("psy-taliro is not installed")
    _, b, evaluate = problem()
    found = B.psy_taliro(evaluate, b, OBJ, budget=60, seed=1)
    _check(found, 60, evaluate)
    assert found.rollouts[-1] == 60  # one rollout per sample, the whole budget spent
    assert found.value > 0.9 * 0.1 * DEG
