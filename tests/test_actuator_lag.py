"""The first-order actuator lag (``Scenario.torque_lag``): the augmented ODE
against scipy, its vanishing as T -> 0, its start, and derivatives in T."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import paper_pair
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

import jgsmc as J
from jgsmc.scan import SimState, _vector_field
from jgsmc.scenario import static_true_params

# The slow tier (docs/architecture.md#tests): every test compiles closed-loop rollouts.
pytestmark = pytest.mark.slow

LAW = J.GSMC(smoothing="tanh")
# RK4's stages looped (the same method to rounding, tests/test_rollout.py): each
# rollout compiles in about 60 % of the unrolled stages' time.
LOOP = J.Solver("rk4-loop")
SIM = J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(10), solver=LOOP)


def lagged(lag):
    return J.paper_scenario()._replace(torque_lag=jnp.full(2, lag, dtype=float))


def run(scn, sim=SIM):
    return J.rollout(J.TWO_LINK, LAW, J.paper_gsmc_gains(), scn, sim)


def test_lag_starts_at_the_laws_torque():
    # tau(0) is the law's torque at t = 0, with or without the lag.
    fast, slow = run(J.paper_scenario()), run(lagged(0.02))
    assert np.max(np.abs(np.asarray(fast.traj.tau[0] - slow.traj.tau[0]))) < 1e-12
    assert float(jnp.max(jnp.abs(fast.traj.tau[0]))) > 1.0  # a real torque to hold
    # ... and then lags: the joints' torque differs once the command moves.
    assert float(jnp.max(jnp.abs(fast.traj.tau[10] - slow.traj.tau[10]))) > 0.1


def test_lagged_closed_loop_agrees_with_scipy_dop853():
    # The augmented state (q, dq, controller, integrals, tau) of Eq. 1 plus
    # T dtau/dt = tau_c - tau, integrated by DOP853 at rtol 1e-11.
    scn, gains = lagged(0.01), J.paper_gsmc_gains()
    r = run(scn)
    x0 = SimState(
        scn.q0,
        scn.dq0,
        LAW.init(gains, scn.nominal, 0.0, scn.q0, scn.dq0),
        J.metrics.zero_integrals(2, jnp.float64),
        r.traj.tau[0],
    )
    flat0, unravel = ravel_pytree(x0)
    p_static = static_true_params(scn)

    @jax.jit
    def f(t, y):
        dx, _ = _vector_field(J.TWO_LINK, LAW, gains, scn, p_static, 0.0, None, None, t, unravel(y))
        return ravel_pytree(dx)[0]

    sol = solve_ivp(
        lambda t, y: np.asarray(f(np.float64(t), y)),  # one type of t: one program
        (0, SIM.horizon),
        np.asarray(flat0),
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
        dense_output=True,
    )
    ref = [unravel(jnp.asarray(sol.sol(t))) for t in np.asarray(r.traj.t)]
    q_ref = np.stack([np.asarray(x.q) for x in ref])
    tau_ref = np.stack([np.asarray(x.act) for x in ref])
    assert np.max(np.abs(q_ref - np.asarray(r.traj.q))) < 1e-7
    assert np.max(np.abs(tau_ref - np.asarray(r.traj.tau))) < 1e-5
    # the lag is not a no-op at this scale: T = 10 ms moves q by far more
    assert np.max(np.abs(q_ref - np.asarray(run(J.paper_scenario()).traj.q))) > 1e-4


def test_lag_vanishes_at_first_order():
    # q(1 s) with T -> 0 approaches the unlagged loop linearly in T.
    base = np.asarray(run(J.paper_scenario()).final.q)
    gaps = [np.max(np.abs(np.asarray(run(lagged(T)).final.q) - base)) for T in (8e-3, 4e-3, 2e-3)]
    ratios = [gaps[0] / gaps[1], gaps[1] / gaps[2]]
    assert all(1.7 < r < 2.3 for r in ratios), (gaps, ratios)


def test_derivative_in_the_time_constant_matches_finite_differences():
    # d ISE / dT by forward mode against a central difference (T is traced:
    # one compiled forward program for all three).
    def ise(T):  # SIM as the other tests run it: the differences reuse their program
        return jnp.sum(run(lagged(T)).metrics.ise)

    T, h = 0.01, 1e-5
    _, d_ad = jax.jvp(ise, (T,), (1.0,))
    d_fd = (ise(T + h) - ise(T - h)) / (2 * h)
    assert abs(float(d_ad)) > 1e-6
    assert abs(float(d_ad - d_fd)) < 1e-5 * abs(float(d_fd))


def test_vmap_over_time_constants_equals_single_runs():
    lags = jnp.array([0.005, 0.02])
    batch = jax.vmap(lambda T: run(lagged(T)).final.q)(lags)
    for i, T in enumerate(np.asarray(lags)):
        one = run(lagged(float(T))).final.q
        assert np.max(np.abs(np.asarray(batch[i] - one))) < 1e-12


def test_a_lagged_chain_equals_the_lagged_planar_arm():
    # The lag acts on every plant alike: the paper's arm as a 3-D chain, both lagged.
    from jgsmc.plants.chain import ChainPlant
    from jgsmc.scenario import chain_scenario

    scn, plant, cscn = paper_pair()
    lag = jnp.array([0.004, 0.008])
    built = chain_scenario(plant.model, cscn.nominal, cscn.reference, cscn.q0, torque_lag=lag)
    np.testing.assert_array_equal(np.asarray(built.torque_lag), np.asarray(lag))
    # LAW and SIM, as the other tests run the planar arm: its two rollouts reuse their
    # programs, and only the chain's is compiled here.
    law, gains = J.GSMC(plant=plant, smoothing=LAW.smoothing), J.paper_gsmc_gains()
    ours = J.rollout(plant, law, gains, cscn._replace(torque_lag=lag), SIM)
    ref = run(scn._replace(torque_lag=lag))
    assert isinstance(plant, ChainPlant)
    np.testing.assert_allclose(ours.traj.q, ref.traj.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ours.traj.tau, ref.traj.tau, rtol=1e-9, atol=1e-9)
    unlagged = run(scn)
    assert float(jnp.max(jnp.abs(ref.traj.tau - unlagged.traj.tau))) > 0.1
