"""tuning.loss: the risk measures, the loss's gradients against finite differences,
the checkpointed RK4 stages, the stability-margin penalty (GSMC's
loop rates inside RK4's limit) and the sliding surface's penalty (sigma inside a
fraction of the boundary layer)."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import DT, SAMPLER, STEPS, batch

import jgsmc as J
from jgsmc.distributions import varying
from jgsmc.hlo import while_bodies
from tuning.loss import (
    LossSpec,
    Task,
    cvar,
    margin_penalty,
    sigma_penalty,
    smooth_max,
)
from tuning.optimize import make_gradient
from tuning.params import gain_map, unconstrain

# ---------------------------------------------------------------------------
# Risk measures


@pytest.mark.slow
def test_cvar_and_smooth_max_bracket_mean_and_max():
    x = jnp.array([1.0, 2.0, 3.0, 10.0])
    assert float(cvar(x, 0.75)) == pytest.approx(10.0)  # the worst quarter
    assert float(cvar(x, 0.5)) == pytest.approx(6.5)
    assert float(cvar(x, 0.0)) == pytest.approx(4.0)  # the mean
    assert float(cvar(x, 0.625)) == pytest.approx((10.0 + 0.5 * 3.0) / 1.5)  # fractional sample
    assert 4.0 < float(smooth_max(x, 1.0)) < 10.0
    assert float(smooth_max(x, 1e-3)) == pytest.approx(10.0 - 1e-3 * math.log(4), abs=1e-6)
    assert float(smooth_max(x, 1e4)) == pytest.approx(4.0, rel=1e-3)


# ---------------------------------------------------------------------------
# Gradients against central finite differences (GSMC, float64)


@pytest.fixture(scope="module")
def gsmc_problem():
    gm = gain_map(J.paper_gsmc_gains(), bounds={"zeta": (0.05, 5.0)})
    sim = Task(J.TWO_LINK, J.GSMC(), J.Sim(DT, STEPS, solver=J.Solver("rk4-loop")))
    # margin 0.1 at 4 ms: the boundary layer's loop (about 160/s here) is over it, so
    # the margin penalty is active and its gradient checked too.
    spec = LossSpec(
        effort="uk",
        effort_weight=1e-2,
        risk="smoothmax",
        temperature=0.5,
        margin_weight=1e-2,
        margin=0.1,
    )
    return gm, sim, spec, batch(7, 3)


def central_differences(vg, theta, scn, lam, h=1e-5):
    """d loss / d theta by central differences of the loss value ``vg(...)[0]``."""
    fd = np.zeros(theta.size)
    for i in range(theta.size):
        e = jnp.zeros(theta.size).at[i].set(h)
        fd[i] = (float(vg(theta + e, scn, lam)[0]) - float(vg(theta - e, scn, lam)[0])) / (2 * h)
    return fd


@pytest.mark.slow
def test_gradient_matches_central_differences(gsmc_problem):
    gm, sim, spec, scn = gsmc_problem
    vg = make_gradient(sim, gm, spec)
    theta = jnp.asarray(unconstrain(gm)) + 0.05  # off the round starting values
    lam = jnp.asarray(spec.effort_weight)
    value, grad, _ = vg(theta, scn, lam)
    fd = central_differences(vg, theta, scn, lam)
    rel = np.linalg.norm(np.asarray(grad) - fd) / np.linalg.norm(fd)
    assert np.isfinite(float(value)) and rel < 1e-5, (rel, np.asarray(grad), fd)
    per_entry = np.abs(np.asarray(grad) - fd) / np.maximum(np.abs(fd), 1e-3 * np.abs(fd).max())
    assert per_entry.max() < 1e-5


@pytest.mark.slow
def test_sigma_penalty_gradient_matches_central_differences():
    # sigma_margin 0.01: in 0.2 s the surface reaches 2-5 % of the layer on these two
    # arms (the auxiliary error grows from 0), so the penalty is active on both.
    gm = gain_map(J.paper_gsmc_gains(), bounds={"zeta": (0.05, 5.0)})
    task = Task(J.TWO_LINK, J.GSMC(), J.Sim(DT, STEPS, solver=J.Solver("rk4-loop")))
    spec = LossSpec(effort_weight=1e-5, sigma_weight=1.0, sigma_every=10, sigma_margin=0.01)
    vg = make_gradient(task, gm, spec)
    theta, scn, lam = jnp.asarray(unconstrain(gm)) + 0.05, batch(7, 2), jnp.asarray(1e-5)
    value, grad, _ = vg(theta, scn, lam)
    quiet = make_gradient(task, gm, spec._replace(sigma_weight=0.0))
    penalty = float(value) - float(quiet(theta, scn, lam)[0])
    assert penalty > 0.1 * float(value)  # a share of the loss that the check would see
    fd = central_differences(vg, theta, scn, lam)
    rel = np.linalg.norm(np.asarray(grad) - fd) / np.linalg.norm(fd)
    assert rel < 1e-5, (rel, np.asarray(grad), fd)


# ---------------------------------------------------------------------------
# The stability-margin penalty (GSMC's loop rates inside RK4's limit)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_real_axis_limits_are_where_the_stability_polynomial_reaches_one(method):
    from jgsmc.integrators import REAL_AXIS_LIMIT

    def amplification(z):  # one step of dx/dt = lambda x, z = lambda dt
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24 if method == "rk4" else 1 + z

    x = REAL_AXIS_LIMIT[method]
    assert abs(abs(amplification(-x)) - 1) < 1e-12
    assert abs(amplification(-0.999 * x)) < 1 < abs(amplification(-1.001 * x))


@pytest.mark.slow
def test_gsmc_loop_rates_are_its_gains_and_the_boundary_layers_fastest_mode():
    gains = J.paper_gsmc_gains()._replace(rho=jnp.array([100.0, 10.0]), zeta=jnp.asarray(0.5))
    d = jnp.array([[8.0, 0.3], [0.3, 0.2]])
    rates = np.asarray(J.GSMC().loop_rates(gains, d))
    layer = np.max(np.linalg.eigvals(np.linalg.inv(np.asarray(d)) @ np.diag([100.0, 10.0])).real)
    np.testing.assert_allclose(rates[:6], np.concatenate([gains.gamma, gains.kappa, gains.l]))
    np.testing.assert_allclose(rates[6], layer / 0.5, rtol=1e-12)
    diag = np.asarray(J.GSMC().loop_rates(gains, jnp.diag(jnp.array([8.0, 0.2]))))
    assert diag[6] == pytest.approx(max(100.0 / 8.0, 10.0 / 0.2) / 0.5, rel=1e-12)


@pytest.mark.slow
def test_margin_penalty_is_zero_inside_the_margin_and_grows_outside():
    limit = 2.785293563405282
    dt, margin = 0.002, 0.5
    inside = jnp.array([[0.99 * margin * limit / dt, 1.0]])
    assert float(margin_penalty(inside, dt, margin)[0]) == 0.0
    out = [
        float(margin_penalty(jnp.array([[f * margin * limit / dt]]), dt, margin)[0])
        for f in (1.1, 1.5)
    ]
    np.testing.assert_allclose(out, [0.1**2, 0.5**2], rtol=1e-12)


@pytest.mark.slow
def test_sigma_penalty_counts_the_surface_past_its_margin_of_the_layer_in_widths():
    # ||sigma|| at the saved points: 0.2, 0.6 and 1.0 against a layer zeta = 0.5 and a
    # margin 0.8, so past 0.4 by 0, 0.5 and 1.5 of 0.4; the mean of their squares.
    surface = jnp.array([[[0.2, 0.0], [0.36, 0.48], [0.6, 0.8]]])  # (B=1, 3 points, n=2)
    result = J.Result(*([None] * len(J.Result._fields)))._replace(
        traj=J.Trajectory(*([None] * len(J.Trajectory._fields)))._replace(surface=surface)
    )
    gains = J.paper_gsmc_gains()._replace(zeta=jnp.asarray(0.5))
    value = float(sigma_penalty(result, gains, 0.8)[0])
    assert value == pytest.approx((0.0 + 0.5**2 + 1.5**2) / 3, rel=1e-12)
    assert float(sigma_penalty(result, gains._replace(zeta=jnp.asarray(2.5)), 0.8)[0]) == 0.0


@pytest.mark.slow
def test_shared_leaves_passed_once_give_the_same_loss_and_gradient(gsmc_problem):
    # The sampler draws 2 of the scenario's fields; the rest (reference, nominal
    # arm, the unsampled uncertainty) go into the vmap once (in_axes None).
    gm, task, spec, scn = gsmc_problem
    # The leaves are batched or not whichever the solver; RK4's stages looped
    # compile in about half the time of the unrolled ones.
    sim = task._replace(sim=task.sim._replace(solver=J.Solver("rk4-loop")))
    mask = varying(SAMPLER)
    assert 0 < sum(jax.tree.leaves(mask)) < len(jax.tree.leaves(mask))
    theta = jnp.asarray(unconstrain(gm)) + 0.05
    lam = jnp.asarray(spec.effort_weight)
    v_all, g_all, _ = make_gradient(sim, gm, spec)(theta, scn, lam)
    v_once, g_once, _ = make_gradient(sim, gm, spec, varying=mask)(theta, scn, lam)
    assert abs(float(v_once - v_all)) <= 1e-13 * abs(float(v_all))
    np.testing.assert_allclose(np.asarray(g_once), np.asarray(g_all), rtol=1e-11, atol=0)


# ---------------------------------------------------------------------------
# Checkpointed RK4 stages (Checkpoint.stages, solver 'rk4-loop')


def _stacked_stage_buffers(fn, *args) -> int:
    """Kernels of the compiled program's loop bodies that write a [4, ...] buffer
    (one row per RK4 stage): the stage loop's stored intermediates."""
    hlo = fn.lower(*args).compile().as_text()
    return sum(
        n
        for body in while_bodies(hlo)
        for (name, shape), n in body.items()
        if shape.startswith("f64[4,") and "fusion" in name
    )


@pytest.mark.slow
def test_checkpointed_stages_give_the_same_gradient_from_their_inputs_alone(gsmc_problem):
    # Each stage under jax.checkpoint: the same loss and gradient (the same
    # arithmetic, recomputed), with and without a checkpoint per step, and the
    # stage loop's transpose no longer reads stacked intermediates: without it the
    # stage loop writes dozens of [4, B] buffers per step, with it only the stage's
    # inputs are kept.
    gm, task, spec, scn = gsmc_problem
    task = task._replace(sim=task.sim._replace(solver=J.Solver("rk4-loop")))
    theta = jnp.asarray(unconstrain(gm)) + 0.05
    lam = jnp.asarray(spec.effort_weight)
    runs = {
        (remat, stages): make_gradient(task, gm, spec, J.Checkpoint(remat, stages))
        for remat, stages in ((1, False), (1, True), (0, True))
    }
    v_ref, g_ref, _ = runs[1, False](theta, scn, lam)
    for key in ((1, True), (0, True)):
        v, g, _ = runs[key](theta, scn, lam)
        assert abs(float(v - v_ref)) <= 1e-13 * abs(float(v_ref)), key
        np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-11, atol=0)
    stacked = _stacked_stage_buffers(runs[1, False], theta, scn, lam)
    kept = _stacked_stage_buffers(runs[1, True], theta, scn, lam)
    assert stacked >= 40 and kept <= stacked // 4, (stacked, kept)


def test_checkpointed_stages_need_the_looped_solver():
    sim = J.Sim(DT, STEPS, checkpoint=J.Checkpoint(1, stages=True))
    with pytest.raises(ValueError, match=r"Checkpoint.stages: .*'rk4-loop'.*not 'rk4'"):
        J.rollout(J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario(), sim)
