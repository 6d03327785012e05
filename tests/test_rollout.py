"""The RK4 rollout: convergence order, agreement with scipy, energy, jit/vmap/grad."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

import jgsmc as J
from jgsmc import dynamics
from jgsmc.controllers import Passive
from jgsmc.scan import SimState, _vector_field
from jgsmc.scenario import no_uncertainty, static_true_params

GSMC_TANH = J.GSMC(smoothing="tanh")
# RK4's stages as a loop, for the tests whose check does not depend on the solver
# (segments, saving, divergence, vmap, sampling, gradients): the same method to
# rounding (test_looped_rk4_stages_give_the_unrolled_trajectory), and a 2-link
# rollout compiles in about 60 % of the unrolled stages' time.
LOOP = J.Solver("rk4-loop")


def paper_gsmc_rollout(sim):
    """The paper's GSMC closed loop (Section 4.1) under ``sim``."""
    return J.rollout(J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario(), sim)


def q_at_one_second(n, method="rk4"):
    """q(1 s) with dt = 1/n, from one compiled program (3200 saved steps, dt traced)."""
    r = J.rollout(
        J.TWO_LINK,
        GSMC_TANH,
        J.paper_gsmc_gains(),
        J.paper_scenario(),
        J.Sim(dt=1.0 / n, steps=3200, save=J.SaveAt(1), solver=J.Solver(method=method)),
    )
    assert abs(float(r.traj.t[n]) - 1.0) < 1e-12
    return np.asarray(r.traj.q[n])


@pytest.mark.slow
def test_rk4_global_error_is_fourth_order():
    # Paper closed loop over 1 s; successive differences q(h) - q(h/2) shrink by
    # 2^4 per halving. Steps coarser than 1/400 s are pre-asymptotic (the
    # sliding term is stiff: rho / zeta over D22 ~ 170 1/s).
    q = [q_at_one_second(n) for n in (400, 800, 1600, 3200)]
    diffs = [np.max(np.abs(a - b)) for a, b in zip(q, q[1:], strict=False)]
    ratios = [diffs[0] / diffs[1], diffs[1] / diffs[2]]
    assert all(14.0 < r < 19.0 for r in ratios), (diffs, ratios)


@pytest.mark.slow
def test_euler_is_first_order():
    q = [q_at_one_second(n, "euler") for n in (800, 1600, 3200)]
    diffs = [np.max(np.abs(a - b)) for a, b in zip(q, q[1:], strict=False)]
    assert 1.7 < diffs[0] / diffs[1] < 2.3


def _scipy_reference(scn, controller, gains, t_end):
    x0 = SimState(
        scn.q0,
        scn.dq0,
        controller.init(gains, scn.nominal, 0.0, scn.q0, scn.dq0),
        J.metrics.zero_integrals(2, jnp.float64),
    )
    flat0, unravel = ravel_pytree(x0)
    p_static = static_true_params(scn)

    @jax.jit
    def f(t, y):
        dx, _ = _vector_field(
            J.TWO_LINK, controller, gains, scn, p_static, 0.0, None, None, t, unravel(y)
        )
        return ravel_pytree(dx)[0]

    sol = solve_ivp(
        lambda t, y: np.asarray(f(np.float64(t), y)),  # one type of t: one program
        (0, t_end),
        np.asarray(flat0),
        method="DOP853",
        rtol=1e-11,
        atol=1e-12,
        dense_output=True,
    )
    return sol, unravel


@pytest.mark.slow
def test_agrees_with_scipy_dop853_on_closed_loop():
    scn, gains, t_end = J.paper_scenario(), J.paper_gsmc_gains(), 2.0
    sol, unravel = _scipy_reference(scn, J.GSMC(), gains, t_end)
    r = J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(dt=1e-3, steps=2000, save=J.SaveAt(10)))
    q_ref = np.stack([np.asarray(unravel(jnp.asarray(sol.sol(t))).q) for t in np.asarray(r.traj.t)])
    assert np.max(np.abs(q_ref - np.asarray(r.traj.q))) < 1e-7
    # The metric integrals ride in the same state and agree too.
    ise_ref = np.asarray(unravel(jnp.asarray(sol.y[:, -1])).cost.ise)
    assert np.max(np.abs(ise_ref - np.asarray(r.final.cost.ise))) < 1e-9


@pytest.mark.slow
def test_energy_conserved_without_input():
    scn = J.paper_scenario()._replace(uncertainty=no_uncertainty(2), q0=jnp.array([0.3, 0.5]))
    r = J.rollout(J.TWO_LINK, Passive(), (), scn, J.Sim(dt=1e-3, steps=10_000, save=J.SaveAt(10)))
    p = scn.nominal
    energy = jax.vmap(partial(dynamics.total_energy, J.TWO_LINK, p))(r.traj.q, r.traj.dq)
    scale = float(jnp.max(jnp.abs(energy)))
    drift = float(jnp.max(jnp.abs(energy - energy[0]))) / scale
    assert drift < 1e-8
    assert float(jnp.max(jnp.abs(r.traj.dq))) > 1.0  # it really moved


@pytest.mark.slow
def test_save_every_decimates_the_same_trajectory():
    kw = dict(dt=1e-3, steps=400, solver=LOOP)
    gains, scn = J.paper_gsmc_gains(), J.paper_scenario()
    full = J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(save=J.SaveAt(1), **kw))
    dec = J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(save=J.SaveAt(20), **kw))
    none = J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(save=J.SaveAt(None), **kw))
    assert full.traj.t.shape == (401,) and dec.traj.t.shape == (21,) and none.traj is None
    for a, b in zip(jax.tree.leaves(full.traj), jax.tree.leaves(dec.traj), strict=True):
        assert np.max(np.abs(np.asarray(a)[::20] - np.asarray(b))) < 1e-15
    assert float(jnp.max(jnp.abs(full.final.q - none.final.q))) == 0.0
    assert abs(float(dec.traj.t[-1]) - 0.4) < 1e-15


def test_save_every_must_divide_steps():
    with pytest.raises(ValueError, match="SaveAt.every: 7 must be >= 1 and divide steps=100"):
        J.rollout(
            J.TWO_LINK,
            J.GSMC(),
            J.paper_gsmc_gains(),
            J.paper_scenario(),
            J.Sim(dt=1e-3, steps=100, save=J.SaveAt(7)),
        )


@pytest.mark.slow
def test_metrics_integrals_match_trajectory_quadrature():
    r = J.rollout(
        J.TWO_LINK,
        J.SMC(),
        J.paper_smc_gains(),
        J.paper_scenario(),
        J.Sim(dt=1e-3, steps=2000, t_window=1.0, save=J.SaveAt(1)),
    )
    e, tau, t = np.asarray(r.traj.e), np.asarray(r.traj.tau), np.asarray(r.traj.t)
    deg = 180 / np.pi
    rms = deg * np.sqrt(np.trapezoid(e**2, t, axis=0) / 2.0)
    np.testing.assert_allclose(r.metrics.rms, rms, rtol=1e-4)
    effort = np.trapezoid(np.sum(tau**2, axis=1), t)
    np.testing.assert_allclose(r.metrics.effort, effort, rtol=1e-3)
    np.testing.assert_allclose(r.metrics.max, deg * np.max(np.abs(e), axis=0), rtol=1e-12)
    np.testing.assert_allclose(r.metrics.final, deg * np.abs(e[-1]), rtol=1e-12)
    tv = np.sum(np.abs(np.diff(tau[:-1], axis=0)), axis=0) / 2.0
    np.testing.assert_allclose(r.metrics.chattering, tv, rtol=1e-12)
    w = t >= 1.0
    np.testing.assert_allclose(r.metrics.max_window, deg * np.max(np.abs(e[w]), axis=0), rtol=1e-12)


@pytest.mark.slow
def test_divergence_is_flagged_not_hidden():
    # A destabilising gain: negative rho pushes sigma away; the state blows up.
    gains = J.paper_gsmc_gains()._replace(rho=jnp.array([-5e4, -5e3]))
    r = J.rollout(
        J.TWO_LINK,
        J.GSMC(smoothing="linear"),
        gains,
        J.paper_scenario(),
        J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(None), solver=LOOP),
    )
    assert bool(r.diverged) and bool(r.metrics.diverged)
    assert 0.0 < float(r.diverged_time) < 1.0
    # The stable loop over the same second: the program the vmap test's single runs use.
    ok = J.rollout(
        J.TWO_LINK,
        J.GSMC(),
        J.paper_gsmc_gains(),
        J.paper_scenario(),
        J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(None), solver=LOOP),
    )
    assert not bool(ok.diverged) and np.isnan(float(ok.diverged_time))


def _loss(gains, scn, steps=1000):
    r = J.rollout(
        J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(1e-3, steps, save=J.SaveAt(None), solver=LOOP)
    )
    return jnp.sum(r.final.cost.ise) + 1e-5 * r.final.cost.effort


@pytest.mark.slow
def test_grad_matches_central_differences():
    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()
    g = jax.jit(jax.grad(_loss))(gains, scn)
    loss = jax.jit(_loss)
    flat, unravel = ravel_pytree(gains)
    flat_g = ravel_pytree(g)[0]
    for i in range(flat.shape[0]):
        h = 1e-4 * max(1.0, abs(float(flat[i])))
        up, dn = flat.at[i].add(h), flat.at[i].add(-h)
        fd = (loss(unravel(up), scn) - loss(unravel(dn), scn)) / (2 * h)
        assert abs(float(flat_g[i] - fd)) <= 1e-6 * max(abs(float(fd)), 1e-8), (i, flat_g[i], fd)


@pytest.mark.slow
def test_every_checkpoint_plan_gives_the_same_gradient():
    # Each step checkpointed, and segments of 10: both against no checkpointing,
    # computed once. The plans wrap
    # whichever step the solver takes; RK4's stages looped compile in half the
    # time of the unrolled ones (18 s against 35 s for the three gradients).
    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()

    def loss(gains, segment):
        sim = J.Sim(
            dt=1e-3,
            steps=100,
            save=J.SaveAt(None),
            checkpoint=J.Checkpoint(segment=segment),
            solver=J.Solver("rk4-loop"),
        )
        return jnp.sum(J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, sim).final.cost.ise)

    # One program per plan: a gradient taken eagerly compiles the rollout's forward
    # and backward apart. This test alone took 31.5 and 22.8 s so, 18.2 and 21.7 s
    # jitted (python benchmarks/suite_compile.py -- -n 0
    # tests/test_rollout.py::test_every_checkpoint_plan_gives_the_same_gradient).
    grad = jax.jit(jax.grad(loss), static_argnums=1)
    g0 = ravel_pytree(grad(gains, 0))[0]
    for segment in (1, 10):
        g1 = ravel_pytree(grad(gains, segment))[0]
        err = float(jnp.max(jnp.abs(g0 - g1)))
        assert err <= 1e-12 * float(jnp.max(jnp.abs(g0))), (segment, err)


@pytest.mark.slow
def test_segmented_rollout_keeps_the_same_trajectory():
    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()

    def run(segment):
        sim = J.Sim(1e-3, 100, save=J.SaveAt(5), checkpoint=J.Checkpoint(segment), solver=LOOP)
        return J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, sim)

    plain = run(0)
    for segmented in (run(1), run(20)):
        assert segmented.traj.q.shape == plain.traj.q.shape == (21, 2)
        np.testing.assert_array_equal(np.asarray(segmented.traj.q), np.asarray(plain.traj.q))
        np.testing.assert_array_equal(np.asarray(segmented.traj.tau), np.asarray(plain.traj.tau))


@pytest.mark.parametrize(
    "remat, save_every, match",
    [
        (30, None, "Checkpoint.segment: 30 must be 0, 1 or a divisor of 100"),
        (-1, None, "divisor"),
        (10, 4, "multiple of SaveAt.every=4"),
    ],
)
def test_bad_remat_segment_is_refused(remat, save_every, match):
    plan = J.Checkpoint(segment=remat)
    with pytest.raises(ValueError, match=match):
        paper_gsmc_rollout(J.Sim(dt=1e-3, steps=100, save=J.SaveAt(save_every), checkpoint=plan))


@pytest.mark.slow
def test_vmap_over_uncertainty_samples_matches_loop():
    base = J.paper_scenario()
    amps = jnp.array([0.0, 0.2, 0.5, 1.0])
    batch = jax.vmap(
        lambda a: base._replace(uncertainty=base.uncertainty._replace(dist_amp=jnp.full(2, a)))
    )(amps)
    run = jax.vmap(
        lambda s: (
            J.rollout(
                J.TWO_LINK,
                J.GSMC(),
                J.paper_gsmc_gains(),
                s,
                J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(None), solver=LOOP),
            ).metrics.rms
        )
    )
    rms = np.asarray(run(batch))
    assert rms.shape == (4, 2) and np.all(np.isfinite(rms))
    for i, a in enumerate(amps):
        s = base._replace(uncertainty=base.uncertainty._replace(dist_amp=jnp.full(2, a)))
        one = J.rollout(
            J.TWO_LINK,
            J.GSMC(),
            J.paper_gsmc_gains(),
            s,
            J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(None), solver=LOOP),
        ).metrics.rms
        np.testing.assert_allclose(rms[i], one, rtol=1e-12)
    assert np.ptp(rms[:, 1]) > 1e-3  # the samples really differ


@pytest.mark.slow
def test_float32_rollout_runs_and_is_close_to_float64():
    scn64 = J.paper_scenario()
    scn32 = jax.tree.map(lambda x: x.astype(jnp.float32) if x.dtype == jnp.float64 else x, scn64)
    g32 = jax.tree.map(lambda x: x.astype(jnp.float32), J.paper_gsmc_gains())
    r32 = J.rollout(
        J.TWO_LINK, J.GSMC(), g32, scn32, J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(None))
    )
    r64 = J.rollout(
        J.TWO_LINK,
        J.GSMC(),
        J.paper_gsmc_gains(),
        scn64,
        J.Sim(dt=1e-3, steps=1000, save=J.SaveAt(None)),
    )
    assert r32.final.q.dtype == jnp.float32
    assert float(jnp.max(jnp.abs(r32.final.q - r64.final.q))) < 1e-4


@pytest.mark.slow
def test_planar_plant_reproduces_the_closed_form_rollout():
    kw = dict(dt=1e-3, steps=1000, save=J.SaveAt(None))
    a = J.rollout(J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario(), J.Sim(**kw))
    b = J.rollout(
        J.PLANAR, J.GSMC(plant=J.PLANAR), J.paper_gsmc_gains(), J.paper_scenario(), J.Sim(**kw)
    )
    assert float(jnp.max(jnp.abs(a.final.q - b.final.q))) < 1e-12


@pytest.mark.slow
def test_three_link_arm_tracks_with_gsmc():
    n = 3
    arm = J.ArmParams(
        mass=jnp.array([3.0, 2.0, 1.0]),
        length=jnp.array([0.4, 0.3, 0.2]),
        com=jnp.array([0.2, 0.15, 0.1]),
        inertia=jnp.array([0.05, 0.02, 0.01]),
        gravity=jnp.asarray(9.81),
    )
    unc = no_uncertainty(n)._replace(
        mod_amp=jnp.full(n, 0.1),
        mod_freq=jnp.full(n, jnp.pi),
        dist_amp=jnp.full(n, 0.2),
        dist_freq=jnp.full(n, 5.0),
    )
    ref = J.Quintic(
        start=jnp.zeros(n),
        goal=jnp.array([0.5, -0.3, 0.2]),
        t_start=jnp.asarray(0.5),
        duration=jnp.asarray(2.0),
    )
    scn = J.paper_scenario()._replace(
        nominal=arm,
        uncertainty=unc,
        reference=ref,
        q0=jnp.zeros(n),
        dq0=jnp.zeros(n),
        tau_max=jnp.full(n, jnp.inf),
    )
    gains = J.GSMCGains(
        gamma=jnp.full(n, 5.0),
        kappa=jnp.full(n, 5.0),
        l=jnp.full(n, 5.0),
        rho=jnp.full(n, 10.0),
        zeta=jnp.asarray(0.5),
    )
    r = J.rollout(
        J.PLANAR,
        J.GSMC(plant=J.PLANAR),
        gains,
        scn,
        J.Sim(dt=1e-3, steps=4000, t_window=3.0, save=J.SaveAt(None)),
    )
    assert not bool(r.diverged)
    assert float(jnp.max(r.metrics.max_window)) < 0.5  # degrees, after the move


@pytest.mark.slow
def test_looped_rk4_stages_give_the_unrolled_trajectory():
    """Solver('rk4-loop') runs the four stages as a loop over one copy of the
    field (a quarter of the compile for big arms): the same method, so the
    trajectory and the metrics equal 'rk4''s to rounding."""
    scn, gains = J.paper_scenario(), J.paper_gsmc_gains()
    runs = [
        J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, J.Sim(1e-3, 400, 0.2, solver=J.Solver(m)))
        for m in ("rk4", "rk4-loop")
    ]
    np.testing.assert_allclose(runs[1].traj.q, runs[0].traj.q, rtol=0, atol=1e-13)
    np.testing.assert_allclose(runs[1].traj.tau, runs[0].traj.tau, rtol=1e-12, atol=1e-12)
    for a, b in zip(runs[0].metrics, runs[1].metrics, strict=True):
        np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), rtol=1e-11)


@pytest.mark.slow
def test_rollout_in_segments_equals_one_call():
    # 600 steps as 250 + 250 + 100 (two compiled segment lengths): the same
    # step function from the same carry, so metrics, final state, divergence
    # and trajectory equal one rollout call to rounding; the step index is
    # int64 under x64.
    sim = J.Sim(dt=2e-3, steps=600, t_window=0.5, save=J.SaveAt(5), solver=LOOP)
    args = (J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario(), sim)
    whole = J.rollout(*args)
    seg = J.segments(*args)
    state, saved = seg.init(), []
    assert state.k.dtype == jnp.int64
    for length in (250, 250, 100):
        state, part = seg.update(state, length)
        saved.append(part)
    parts = seg.finish(state, saved)
    for a, b in zip(jax.tree.leaves(whole), jax.tree.leaves(parts), strict=True):
        np.testing.assert_allclose(np.asarray(a, float), np.asarray(b, float), rtol=0, atol=1e-12)
    assert parts.traj.q.shape == (600 // 5 + 1, 2)


@pytest.mark.slow
def test_rollout_segments_refuse_a_wrong_count():
    sim = J.Sim(dt=1e-3, steps=100, save=J.SaveAt(10))
    args = (J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario(), sim)
    seg = J.segments(*args)
    state = seg.init()
    with pytest.raises(ValueError, match="multiple of 10"):
        seg.update(state, 15)
    with pytest.raises(ValueError, match="would pass Sim.steps=100"):
        seg.update(state, 110)
    state, part = seg.update(state, 50)
    with pytest.raises(ValueError, match="50 of Sim.steps=100"):
        seg.finish(state, [part])
    with pytest.raises(ValueError, match="int32 step index"):
        J.rollout(*args[:-1], sim._replace(steps=2**31, save=J.SaveAt(None)))


@pytest.mark.slow
def test_a_control_period_and_delay_hold_and_delay_the_laws_torque():
    # A stateless law (computed torque) sampled every 3 steps, its torque
    # applied 2 samples late: over step k the arm gets the law's output at
    # the last sample j <= k minus 2 samples, from the state saved there;
    # the first 2 samples get the output at t = 0.
    law, gains, scn = J.ComputedTorquePD(), J.default_pd_gains(), J.paper_scenario()
    period, delay, dt = 3, 2, 2e-3
    control = J.Control(mode="held", period=period, delay=delay)
    r = J.rollout(
        J.TWO_LINK, law, gains, scn, J.Sim(dt, 60, save=J.SaveAt(1), control=control, solver=LOOP)
    )
    t, q, dq, tau = (np.asarray(a) for a in (r.traj.t, r.traj.q, r.traj.dq, r.traj.tau))

    def fresh(k):
        out = law.output(gains, (), t[k], q[k], dq[k], scn.reference(t[k]), scn.nominal)
        return np.asarray(out.tau)

    for k in range(60):
        sample = k - k % period - delay * period
        want = fresh(max(sample, 0))
        np.testing.assert_allclose(tau[k], want, rtol=1e-13, atol=1e-12)
    # Not the undelayed loop: the delay moved the arm.
    plain = J.rollout(
        J.TWO_LINK, law, gains, scn, J.Sim(dt, 60, control=J.Control(mode="held"), solver=LOOP)
    )
    assert np.max(np.abs(np.asarray(plain.traj.q)[-1] - q[-1])) > 1e-6


@pytest.mark.parametrize(
    "control, match",
    [
        (J.Control(period=2), "needs mode='held'"),
        (J.Control(mode="held", period=0), "Control.period"),
        (J.Control(mode="held", delay=-1), "Control.delay"),
    ],
)
def test_bad_control_period_or_delay_is_refused(control, match):
    with pytest.raises(ValueError, match=match):
        paper_gsmc_rollout(J.Sim(1e-3, 10, control=control))
