"""The control laws: Udwadia-Kalaba constraint satisfaction and optimality, the
kappa = 0 offset of reading note 6, GSMC's boundary layer, the printed forms."""

import jax.numpy as jnp
import numpy as np
import pytest

import jgsmc as J
from jgsmc import dynamics
from jgsmc.controllers import GSMCState, udwadia_kalaba_force
from jgsmc.controllers.ideal import IdealGains, tracking_torque
from jgsmc.plants import two_link
from jgsmc.scenario import no_uncertainty, true_params

DEG = 180 / np.pi
NOMINAL = J.paper_scenario()._replace(uncertainty=no_uncertainty(2))


def run(ctrl, gains, scn=NOMINAL, steps=10_000, save_every=10, **kw):
    # RK4's stages looped: the same method to rounding (tests/test_rollout.py), and
    # each rollout compiles in about 60 % of the unrolled stages' time.
    sim = J.Sim(1e-3, steps, save=J.SaveAt(save_every), solver=J.Solver("rk4-loop"), **kw)
    return J.rollout(J.TWO_LINK, ctrl, gains, scn, sim)


def c0(scn, gamma):
    """Initial violation of Eq. 6: de(0) + gamma e(0) (reading notes 4, 6)."""
    ref = scn.reference(0.0)
    return (scn.dq0 - ref.dq) + gamma * (scn.q0 - ref.q)


@pytest.mark.parametrize("kappa", [0.0, 5.0])
@pytest.mark.slow
def test_ideal_controller_satisfies_its_constraint_on_the_nominal_arm(kappa):
    # Eq. 7 (+ Baumgarte): c = de + gamma e obeys c' = -kappa c, so c(t) = c0 e^{-kappa t}.
    r = run(J.Ideal(), J.paper_ideal_gains(kappa=kappa))
    expected = c0(NOMINAL, 5.0)[None, :] * np.exp(-kappa * np.asarray(r.traj.t))[:, None]
    assert np.max(np.abs(np.asarray(r.traj.surface) - expected)) < 1e-9


@pytest.mark.slow
def test_kappa_zero_settles_at_the_offset_note_6_predicts():
    offset = DEG * c0(NOMINAL, 5.0) / 5.0  # e -> c0 / gamma = [-12 deg, +10 deg]
    np.testing.assert_allclose(offset, [-12.0, 10.0], atol=1e-12)
    r = run(J.Ideal(), J.paper_ideal_gains(kappa=0.0))
    assert np.max(np.abs(DEG * r.traj.e[-1] - offset)) < 1e-9
    # GSMC with kappa = 0 under the paper's uncertainty keeps that offset too.
    g = run(J.GSMC(), J.paper_gsmc_gains(kappa=0.0), scn=J.paper_scenario())
    late = np.asarray(g.traj.t) >= 5.0
    assert np.max(np.abs(DEG * np.asarray(g.traj.e)[late] - offset)) < 0.2
    # ... and kappa = 5 removes it.
    g5 = run(J.GSMC(), J.paper_gsmc_gains(kappa=5.0), scn=J.paper_scenario(), t_window=5.0)
    assert np.all(np.asarray(g5.metrics.max_window) < 0.1)


@pytest.mark.slow
def test_gsmc_keeps_sigma_inside_the_boundary_layer_under_paper_uncertainty():
    r = run(J.GSMC(), J.paper_gsmc_gains(), scn=J.paper_scenario())
    sigma_norm = np.linalg.norm(np.asarray(r.traj.surface), axis=1)
    assert sigma_norm[0] == 0.0  # eps(0) = deps(0) = 0
    assert np.max(sigma_norm) <= 0.5  # zeta
    assert float(r.metrics.sigma_in_zeta) == 1.0


@pytest.mark.slow
def test_linear_and_sat_smoothing_agree_inside_the_layer():
    a = run(J.GSMC(smoothing="linear"), J.paper_gsmc_gains(), scn=J.paper_scenario())
    b = run(J.GSMC(smoothing="sat"), J.paper_gsmc_gains(), scn=J.paper_scenario())
    assert float(jnp.max(jnp.abs(a.traj.q - b.traj.q))) < 1e-13
    c = run(J.GSMC(smoothing="tanh"), J.paper_gsmc_gains(), scn=J.paper_scenario())
    assert float(jnp.max(jnp.abs(a.traj.q - c.traj.q))) > 1e-9


def test_unknown_smoothing_is_refused():
    with pytest.raises(ValueError, match="smoothing"):
        J.GSMC(smoothing="sign")


@pytest.mark.slow
def test_uk_force_general_form_equals_closed_form_for_identity_constraint():
    p, q, dq = J.paper_arm(), jnp.array([0.3, -0.2]), jnp.array([0.5, 1.0])
    ref = J.paper_reference()(0.7)
    gains = IdealGains(gamma=jnp.array([5.0, 3.0]), kappa=jnp.array([2.0, 4.0]))
    tau, b, _ = tracking_torque(J.TWO_LINK, gains, p, q, dq, ref)
    d, bias = two_link.mass_matrix(p, q), J.TWO_LINK.bias(p, q, dq)
    general = udwadia_kalaba_force(d, jnp.linalg.solve(d, -bias), jnp.eye(2), b)
    assert float(jnp.max(jnp.abs(general - tau))) < 1e-12


@pytest.mark.slow
def test_uk_force_satisfies_a_general_constraint_and_minimises_its_cost():
    p, q, dq = J.paper_arm(), jnp.array([0.3, -0.2]), jnp.array([0.5, 1.0])
    d, bias = two_link.mass_matrix(p, q), J.TWO_LINK.bias(p, q, dq)
    a = jnp.linalg.solve(d, -bias)
    a_mat, b = jnp.array([[1.0, 2.0]]), jnp.array([0.7])  # one constraint, two joints
    tau = udwadia_kalaba_force(d, a, a_mat, b)
    ddq = dynamics.forward_dynamics(J.TWO_LINK, p, q, dq, tau)
    assert abs(float((a_mat @ ddq - b)[0])) < 1e-12
    # Every other admissible force is tau + w with A D^-1 w = 0; none is cheaper.
    w = d @ jnp.array([2.0, -1.0])  # A D^-1 w = A [2, -1] = 0
    assert abs(float((a_mat @ jnp.linalg.solve(d, w))[0])) < 1e-12
    cost = lambda u: u @ jnp.linalg.solve(d, u)  # noqa: E731
    for s in (-1.0, -0.1, 0.1, 1.0):
        assert float(cost(tau + s * w)) > float(cost(tau))


def _sum_constraint(gains, t, q, dq, ref):
    """Keep q1 + q2 on the reference sum: one constraint (A = [1, 1])."""
    e, de = jnp.sum(q - ref.q), jnp.sum(dq - ref.dq)
    b = jnp.sum(ref.ddq) - gains.gamma[0] * de - gains.kappa[0] * (de + gains.gamma[0] * e)
    return jnp.ones((1, 2)), b[None], jnp.stack([de + gains.gamma[0] * e, 0.0])


@pytest.mark.slow
def test_ideal_with_a_general_constraint_in_a_rollout():
    r = run(J.Ideal(constraint=_sum_constraint), J.paper_ideal_gains(kappa=0.0), steps=2000)
    c = np.asarray(r.traj.surface)[:, 0]
    assert np.max(np.abs(c - c[0])) < 1e-9 and abs(c[0]) > 0.1


@pytest.mark.slow
def test_printed_smc_feeds_back_velocity_and_drops_gravity():
    p, q, dq = J.paper_arm(), jnp.array([0.3, -0.2]), jnp.array([0.5, 1.0])
    ref, g = J.paper_reference()(0.4), J.paper_smc_gains()
    printed = J.SMC(form="printed").output(g, (), 0.4, q, dq, ref, p).tau
    text = J.SMC().output(g, (), 0.4, q, dq, ref, p).tau
    d = two_link.mass_matrix(p, q)
    s = g.C * (q - ref.q) + (dq - ref.dq)
    sat = jnp.clip(s, -1, 1)
    np.testing.assert_allclose(printed, d @ (g.C * dq) - d @ (g.K * s) - g.eta * sat, atol=1e-12)
    acc = ref.ddq - g.C * (dq - ref.dq) - g.K * s
    bias = J.TWO_LINK.bias(p, q, dq)
    np.testing.assert_allclose(text, d @ acc + bias - g.eta * sat, atol=1e-12)


@pytest.mark.slow
def test_robust_forms_differ_by_twice_the_reference_velocity_term():
    p, q, dq = J.paper_arm(), jnp.array([0.3, -0.2]), jnp.array([0.5, 1.0])
    ref, g = J.paper_reference()(0.4), J.paper_robust_gains()
    a = J.Robust().output(g, (), 0.4, q, dq, ref, p).tau
    b = J.Robust(form="printed").output(g, (), 0.4, q, dq, ref, p).tau
    v = two_link.coriolis(p, q, dq) @ (ref.dq - g.Gamma * (q - ref.q))
    np.testing.assert_allclose(a - b, 2 * v, atol=1e-12)
    assert float(jnp.max(jnp.abs(v))) > 1e-3


@pytest.mark.slow
def test_torque_limits_are_respected():
    scn = J.paper_scenario()._replace(tau_max=jnp.array([20.0, 2.0]))
    r = run(J.SMC(), J.paper_smc_gains(), scn=scn, steps=2000, save_every=1)
    assert np.all(np.asarray(r.metrics.peak_tau) <= np.array([20.0, 2.0]) + 1e-12)
    free = run(J.SMC(), J.paper_smc_gains(), scn=J.paper_scenario(), steps=2000, save_every=1)
    assert float(free.metrics.peak_tau[0]) > 100.0  # the limit really bit


@pytest.mark.slow
def test_held_control_converges_to_continuous_at_first_order():
    # One program per mode (steps is static, dt is not): compare at t = 0.25 s.
    def traj_q(hold, dt):
        r = J.rollout(
            J.TWO_LINK,
            J.SMC(),
            J.paper_smc_gains(),
            J.paper_scenario(),
            J.Sim(
                dt=dt,
                steps=500,
                save=J.SaveAt(1),
                control=J.Control(mode=("held" if hold else "continuous")),
            ),
        )
        return np.asarray(r.traj.q)

    cont = traj_q(False, 1 / 2000)[500]
    gaps = [np.max(np.abs(traj_q(True, dt)[i] - cont)) for dt, i in ((1e-3, 250), (5e-4, 500))]
    assert 1.7 < gaps[0] / gaps[1] < 2.3 and gaps[1] < 1e-3


@pytest.mark.slow
def test_eq16_margin_matches_a_direct_evaluation_of_eqs_14_to_16():
    scn, gains, ctrl = J.paper_scenario(), J.paper_gsmc_gains(), J.GSMC()
    t, q, dq = 0.8, jnp.array([0.2, 0.1]), jnp.array([0.3, -0.4])
    state = GSMCState(q_a=q - jnp.array([0.01, -0.02]), dq_a=dq + jnp.array([0.05, 0.03]))
    ref, p_true = scn.reference(t), true_params(scn, t)
    out = ctrl.output(gains, state, t, q, dq, ref, scn.nominal)
    f = J.scenario.external_torque(scn, t, dq)
    ddq_true = dynamics.forward_dynamics(J.TWO_LINK, p_true, q, dq, out.tau - f)
    d_true = two_link.mass_matrix(p_true, q)
    inside, margin = ctrl.diagnostics(gains, state, out, dq, ddq_true, d_true)
    u_ideal, _, _ = tracking_torque(
        J.TWO_LINK, IdealGains(gains.gamma, gains.kappa), scn.nominal, q, dq, ref
    )
    delta = dynamics.forward_dynamics(J.TWO_LINK, p_true, q, dq, u_ideal - f) - (
        dynamics.forward_dynamics(J.TWO_LINK, scn.nominal, q, dq, u_ideal)
    )  # Eq. 14
    lam = np.min(np.linalg.eigvalsh(np.linalg.inv(np.asarray(d_true))))  # Eq. 15
    need = np.linalg.norm(delta) + 10.0 * np.linalg.norm(dq - state.dq_a)  # Eq. 16, max(l)
    assert abs(float(margin) - (lam * 10.0 - need)) < 1e-10
    sigma = (dq - state.dq_a) + gains.l * (q - state.q_a)
    assert bool(inside) == bool(np.linalg.norm(sigma) <= 0.5)


@pytest.mark.slow
def test_ctc_pd_equals_ideal_law_with_matching_gains():
    # gamma = kappa = 5 gives e'' + 10 e' + 25 e = 0, i.e. PD with kp = 25, kd = 10.
    a = run(J.Ideal(), J.paper_ideal_gains(kappa=5.0), scn=J.paper_scenario())
    pd = J.PDGains(kp=jnp.full(2, 25.0), kd=jnp.full(2, 10.0))
    b = run(J.ComputedTorquePD(), pd, scn=J.paper_scenario())
    assert float(jnp.max(jnp.abs(a.traj.q - b.traj.q))) < 1e-12


def test_every_law_and_plant_meets_its_protocol():
    from jgsmc.controllers import LAWS, Controller, HasDiagnostics, HasLoopRates
    from jgsmc.plants.base import PlantModel

    for name, (cls, _) in LAWS.items():
        assert isinstance(cls(), Controller), name
    assert {n for n, (c, _) in LAWS.items() if isinstance(c(), HasDiagnostics)} == {"gsmc"}
    assert isinstance(J.GSMC(), HasLoopRates) and not isinstance(J.SMC(), HasLoopRates)
    assert isinstance(J.TWO_LINK, PlantModel) and isinstance(J.PLANAR, PlantModel)
