"""jgsmc.worstcase: the search over a sampler's box finds a known worst vertex,
never leaves the box, and its gradient is the finite-difference one."""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DT, SAMPLER, STEPS, rest_base, uniform

import jgsmc as J
from jgsmc import worstcase as W
from jgsmc.distributions import FieldDist, Sampler, support

DEG = 180.0 / np.pi
LOOP = J.Sim(DT, STEPS, solver=J.Solver("rk4-loop"))
HALF_WIDTH = 0.1  # rad: the q0 box of the vertex problem


@functools.cache
def vertex_case():
    base = rest_base()
    sampler = Sampler(base, (uniform(base, "q0", -HALF_WIDTH, 0.5 * HALF_WIDTH),))
    wc = W.search(
        J.TWO_LINK,
        J.ComputedTorquePD(),
        J.default_pd_gains(),
        sampler,
        LOOP,
        W.Objective("max"),
        jax.random.key(3),
        starts=3,
        steps=25,
        learning_rate=0.1,
        max_corners=0,
    )
    return sampler, jax.device_get(wc)


@pytest.mark.slow  # compiles a whole search (a scan of vmapped gradients)
def test_search_climbs_to_the_known_worst_vertex():
    # The worst arm starts as far from the reference as the box allows: q0 at its
    # low end on one joint (-0.1 rad beats +0.05), |e| = 0.1 rad = 5.73 deg.
    sampler, wc = vertex_case()
    best = W.best_so_far(W.Objective("max"), wc.trace)
    assert best[-1] - best[0] > 0.1  # deg: the sampled starts are not already there
    assert best[-1] == pytest.approx(HALF_WIDTH * DEG, rel=1e-12)
    assert float(wc.value) == pytest.approx(HALF_WIDTH * DEG, rel=1e-12)
    assert np.min(wc.u) == 0.0  # projected onto the face, not past it
    assert np.all(np.diff(best) >= 0) and best[-1] > best[0]
    assert list(wc.rollouts[[0, -1]]) == [3, 3 * 26]


@pytest.mark.slow  # compiles a whole search (a scan of vmapped gradients)
def test_search_never_leaves_the_support():
    sampler, wc = vertex_case()
    b = W.box(sampler)
    lo, hi = support(sampler.dists[0], np.asarray(sampler.base.q0))
    q0 = np.asarray(wc.scenario.q0)
    assert np.all(q0 >= lo) and np.all(q0 <= hi)
    assert np.all((wc.u >= 0) & (wc.u <= 1))
    # Unit coordinates and back: the sampler's own draws land inside [0, 1] and map back.
    draws = SAMPLER.sample(jax.random.key(0), 16)
    bb = W.box(SAMPLER)
    u = W.to_unit(bb, draws)
    assert float(u.min()) >= 0.0 and float(u.max()) <= 1.0
    back = W.arm(SAMPLER.base, bb, u[5])
    np.testing.assert_allclose(back.uncertainty.mass_offset, draws.uncertainty.mass_offset[5])
    np.testing.assert_allclose(back.uncertainty.dist_phase, draws.uncertainty.dist_phase[5])
    assert b.low.tolist() == pytest.approx(list(lo)) and b.high.tolist() == pytest.approx(list(hi))


@pytest.mark.slow
def test_corners_are_the_box_vertices():
    b = W.box(SAMPLER)  # mass_offset (2,), dist_phase (2,): 4 free entries
    c = W.corners(b)
    assert c.shape == (16, 4) and len({tuple(r) for r in c}) == 16
    u0 = W.start_points(SAMPLER, b, jax.random.key(0), 20, max_corners=16)
    np.testing.assert_array_equal(np.asarray(u0[:16]), c)


def test_a_normal_field_needs_a_stated_bound():
    base = SAMPLER.base
    z = np.zeros(2)
    normal = FieldDist("q0", "normal", z, z, z, np.full(2, 0.01), z, False)
    sampler = Sampler(base, (normal,))
    with pytest.raises(ValueError, match="distributions.q0: is normal.*k_sigma"):
        W.box(sampler)
    b = W.box(sampler, k_sigma=3.0)
    np.testing.assert_allclose(b.high - np.asarray(base.q0), 0.03)
    np.testing.assert_allclose(np.asarray(base.q0) - b.low, 0.03)


@functools.cache
def gradient_problem(metric: str):
    f = W.evaluator(J.TWO_LINK, J.ComputedTorquePD(), LOOP, W.Objective(metric), W.box(SAMPLER))
    g = J.default_pd_gains()
    value = jax.jit(lambda u: f(g, SAMPLER.base, u)[0])
    return value, jax.jit(jax.grad(value))


@pytest.mark.slow
@pytest.mark.parametrize("metric", ["rms", "max"])
def test_gradient_matches_finite_differences(metric):
    # rms is smooth. max over the steps is differentiable where one step attains it
    # (checked below: it moves with u only through that step's |e|), and then its
    # gradient, that step's, is the derivative finite differences see.
    value, grad = gradient_problem(metric)
    u = jnp.array([0.3, 0.7, 0.4, 0.55])
    g = np.asarray(grad(u))
    h = 1e-6
    fd = [(value(u.at[i].add(h)) - value(u.at[i].add(-h))) / (2 * h) for i in range(u.size)]
    assert np.abs(g).max() > 1e-4  # the objective does move with the arm
    np.testing.assert_allclose(g, np.asarray(fd), rtol=1e-5, atol=1e-8)
