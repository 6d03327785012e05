"""Scenarios on 3-D chains: the true arm (offsets, flange payload, friction), every law
and ``rollout``/``montecarlo`` on a ``ChainPlant``, gradients through it.

No Pinocchio here: the references are the planar two-link arm (the chain in the x-z
plane is the same arm), closed-form friction, and finite differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import paper_pair

import jgsmc as J
from jgsmc import montecarlo
from jgsmc.controllers import (
    default_pd_gains,
    paper_gsmc_gains,
    paper_ideal_gains,
    paper_robust_gains,
    paper_smc_gains,
)
from jgsmc.plants import TWO_LINK
from jgsmc.plants.chain import IDENTITY, ChainModel, ChainPlant, chain_params
from jgsmc.plants.params import add_payload
from jgsmc.reference import Sinusoid
from jgsmc.scenario import chain_scenario, external_torque, static_true_params, true_params
from jgsmc.uncertainty import disturbance, joint_friction, no_chain_uncertainty, perturbed_params

# The slow tier (docs/architecture.md#tests): every test compiles a chain's programs.
pytestmark = pytest.mark.slow

LAWS = {
    "gsmc": (J.GSMC, paper_gsmc_gains),
    "ideal": (J.Ideal, paper_ideal_gains),
    "smc": (J.SMC, paper_smc_gains),
    "robust": (J.Robust, paper_robust_gains),
    "ctc_pd": (J.ComputedTorquePD, default_pd_gains),
}
# RK4's stages looped on both sides: the comparison does not depend on the solver,
# and each rollout compiles in about 60 % of the unrolled stages' time.
SIM = J.Sim(dt=0.002, steps=100, t_window=0.1, save=J.SaveAt(10), solver=J.Solver("rk4-loop"))


@pytest.mark.parametrize("law", list(LAWS))
def test_every_law_runs_unchanged_on_a_chain_and_equals_the_planar_arm(law):
    scn, plant, cscn = paper_pair()
    cls, gains = LAWS[law]
    ours = J.rollout(plant, cls(plant=plant), gains(), cscn, SIM)
    ref = J.rollout(TWO_LINK, cls(plant=TWO_LINK), gains(), scn, SIM)
    np.testing.assert_allclose(ours.traj.q, ref.traj.q, rtol=0, atol=1e-10)
    np.testing.assert_allclose(ours.traj.tau, ref.traj.tau, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(ours.metrics.ise, ref.metrics.ise, rtol=1e-9)
    assert not bool(ours.diverged)


def test_true_arm_of_the_planar_special_case_is_the_planar_true_arm():
    scn, plant, cscn = paper_pair()
    q, dq, t = jnp.array([0.3, -0.7]), jnp.array([1.1, -0.4]), jnp.array(0.37)
    # mass modulation and disturbance from the paper's scenario
    pc, pp = true_params(cscn, t), true_params(scn, t)
    np.testing.assert_allclose(
        plant.mass_matrix(pc, q), TWO_LINK.mass_matrix(pp, q), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(
        plant.bias(pc, q, dq), TWO_LINK.bias(pp, q, dq), rtol=1e-12, atol=1e-12
    )
    np.testing.assert_allclose(
        external_torque(cscn, t, dq), external_torque(scn, t, dq), rtol=1e-14
    )
    # the chain's f(t) plus friction, taken apart
    np.testing.assert_allclose(
        disturbance(cscn.uncertainty, t) + joint_friction(cscn.uncertainty, dq),
        external_torque(scn, t, dq),
        rtol=1e-14,
    )


# --- a 3-D arm with every kind of uncertainty ---------------------------------------------


def spatial_arm():
    """A 3-joint arm with twisted axes, a tool flange off the last axis, and gravity -z."""
    rz90 = (0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0)
    rx90 = (1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0)
    model = ChainModel(
        ("revolute", "revolute", "prismatic"),
        ((0.0, 0.0, 1.0), (0.0, 0.0, 1.0), (0.0, 0.6, 0.8)),
        (IDENTITY, rx90, rz90),
        ((0.0, 0.0, 0.3), (0.05, 0.0, 0.1), (0.4, 0.0, 0.0)),
        flange_rotation=rx90,
        flange_translation=(0.0, 0.1, 0.05),
        name="spatial3",
    )
    p = chain_params(
        model,
        [3.0, 2.0, 1.0],
        [[0.0, 0.02, 0.1], [0.2, 0.0, 0.01], [0.0, 0.05, 0.05]],
        [
            [0.03, 0.04, 0.02, 0.001, 0.0, 0.002],
            [0.01, 0.05, 0.05, 0.0, 0.001, 0.0],
            [0.005, 0.006, 0.004, 0.0, 0.0, 0.0005],
        ],  # fmt: skip
        armature=[0.1, 0.05, 0.2],
    )
    return model, p


def full_uncertainty(model):
    return no_chain_uncertainty(model)._replace(
        mass_offset=jnp.array([0.1, -0.1, 0.2]),
        com_offset=jnp.array([[0.1, -0.2, 0.05], [0.0, 0.1, 0.0], [0.2, 0.2, -0.1]]),
        inertia_offset=jnp.array([0.1, -0.2, 0.3]),
        armature_offset=jnp.array([0.2, 0.0, -0.1]),
        payload_mass=jnp.array(0.8),
        payload_com=jnp.array([0.01, -0.02, 0.05]),
        payload_inertia=jnp.array([2e-3, 3e-3, 1e-3, 1e-4, 0.0, -2e-4]),
        dist_amp=jnp.array([0.2, 0.1, 0.3]),
        dist_freq=jnp.full(3, 4.0),
        viscous=jnp.array([0.4, 0.3, 2.0]),
        coulomb=jnp.array([0.5, 0.3, 1.0]),
        coulomb_asym=jnp.array([0.2, -0.3, 0.1]),
        coulomb_vel=jnp.array(0.05),
        stribeck=jnp.array([0.3, 0.2, 0.5]),
        stribeck_vel=jnp.array([0.2, 0.1, 0.05]),
    )


def spatial_scenario(uncertainty=None):
    model, p = spatial_arm()
    ref = Sinusoid(
        amplitude=jnp.array([0.4, 0.3, 0.05]),
        frequency=jnp.array([1.0, 1.5, 2.0]),
        phase=jnp.zeros(3),
        offset=jnp.array([0.0, 0.5, 0.1]),
    )
    unc = full_uncertainty(model) if uncertainty is None else uncertainty
    return model, chain_scenario(model, p, ref, q0=[0.1, 0.4, 0.12], uncertainty=unc)


def test_perturbed_params_apply_each_offset_and_the_payload_at_the_flange():
    model, scn = spatial_scenario()
    p, u = scn.nominal, scn.uncertainty
    true = static_true_params(scn)
    scaled = p._replace(
        mass=p.mass * (1 + u.mass_offset),
        com=p.com * (1 + u.com_offset),
        inertia=p.inertia * (1 + u.inertia_offset[:, None]),
        armature=p.armature * (1 + u.armature_offset),
    )
    expected = add_payload(scaled, u.payload_mass, u.payload_com, u.payload_inertia, model.flange)
    for a, b in zip(jax.tree.leaves(true), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)
    # The merged link keeps the total mass and the first moment of link + payload.
    np.testing.assert_allclose(true.mass[-1], scaled.mass[-1] + 0.8, rtol=1e-14)
    rf = np.asarray(model.flange_rotation).reshape(3, 3)
    c_pay = np.asarray(model.flange_translation) + rf @ np.asarray(u.payload_com)
    np.testing.assert_allclose(
        true.mass[-1] * true.com[-1],
        scaled.mass[-1] * scaled.com[-1] + 0.8 * c_pay,
        rtol=1e-12,
    )
    # No uncertainty: the nominal arm itself.
    none = perturbed_params(p, no_chain_uncertainty(model))
    for a, b in zip(jax.tree.leaves(none), jax.tree.leaves(p), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-15, atol=1e-15)


def test_joint_friction_viscous_coulomb_stribeck_asymmetric():
    model = spatial_arm()[0]
    u = full_uncertainty(model)
    bv, fc, a, vc = map(np.asarray, (u.viscous, u.coulomb, u.coulomb_asym, u.coulomb_vel))
    fs, vs = np.asarray(u.stribeck), np.asarray(u.stribeck_vel)
    for dq in ([0.0, 0.0, 0.0], [3.0, -3.0, 1.0], [-4.0, 5.0, -2.0], [0.02, -0.07, 0.01]):
        dq = np.asarray(dq)
        s = np.tanh(dq / vc)
        want = bv * dq + fc * s * (1 + a * s) + fs * np.exp(-((dq / vs) ** 2)) * s
        np.testing.assert_allclose(joint_friction(u, jnp.asarray(dq)), want, rtol=1e-14)
    # Fast motion: viscous plus F_c (1 + a) forward, -F_c (1 - a) backward; Stribeck gone.
    fast = jnp.full(3, 5.0)
    np.testing.assert_allclose(joint_friction(u, fast), bv * 5.0 + fc * (1 + a), rtol=1e-12)
    np.testing.assert_allclose(joint_friction(u, -fast), -bv * 5.0 - fc * (1 - a), rtol=1e-12)
    # At rest it is zero; it always opposes the motion.
    np.testing.assert_array_equal(joint_friction(u, jnp.zeros(3)), np.zeros(3))
    dqs = jnp.linspace(-2, 2, 101)[:, None] * jnp.ones(3)
    f = jax.vmap(lambda dq: joint_friction(u, dq))(dqs)
    assert np.all(np.asarray(f) * np.asarray(dqs) >= 0)


def test_friction_is_zero_without_it_and_external_torque_is_the_plants():
    model, scn = spatial_scenario(None)
    none = no_chain_uncertainty(model)
    dq = jnp.array([0.3, -2.0, 0.0])
    np.testing.assert_array_equal(joint_friction(none, dq), np.zeros(3))
    t = jnp.array(0.21)
    np.testing.assert_allclose(
        external_torque(scn, t, dq),
        disturbance(scn.uncertainty, t) + joint_friction(scn.uncertainty, dq),
    )


def _ise(gains_scale, stribeck, steps=60):
    # RK4's stages looped, as configs/panda-tune.toml runs them, and each step
    # checkpointed: the same RK4, and a gradient that traces and compiles in half
    # the time of the unrolled stages' without checkpoints (18 s against 38 s).
    model, scn = spatial_scenario()
    plant = ChainPlant(model)
    scn = scn._replace(uncertainty=scn.uncertainty._replace(stribeck=stribeck))
    gains = J.GSMCGains(
        gamma=jnp.full(3, 5.0) * gains_scale,
        kappa=jnp.full(3, 5.0),
        l=jnp.full(3, 5.0),
        rho=jnp.full(3, 10.0),
        zeta=jnp.array(0.5),
    )
    sim = J.Sim(
        dt=0.002,
        steps=steps,
        t_window=0.05,
        save=J.SaveAt(None),
        checkpoint=J.Checkpoint(1),
        solver=J.Solver("rk4-loop"),
    )
    return jnp.sum(J.rollout(plant, J.GSMC(plant=plant), gains, scn, sim).metrics.ise)


def test_gradient_through_a_chain_rollout_matches_finite_differences():
    scale, stribeck = jnp.array(1.0), jnp.array([0.3, 0.2, 0.5])
    f = jax.jit(_ise)
    g_scale, g_str = jax.jit(jax.grad(_ise, argnums=(0, 1)))(scale, stribeck)
    h = 1e-5
    fd = (f(scale + h, stribeck) - f(scale - h, stribeck)) / (2 * h)
    np.testing.assert_allclose(g_scale, fd, rtol=1e-5)
    e = jnp.array([1.0, 0.0, 0.0])
    fd_s = (f(scale, stribeck + h * e) - f(scale, stribeck - h * e)) / (2 * h)
    np.testing.assert_allclose(g_str[0], fd_s, rtol=1e-4, atol=1e-10)
    assert np.isfinite(np.asarray(g_str)).all() and abs(float(g_scale)) > 0


def test_montecarlo_on_a_chain_equals_one_rollout_per_sample():
    model, scn = spatial_scenario()
    plant = ChainPlant(model)
    ctrl = J.ComputedTorquePD(plant=plant)
    gains = J.PDGains(kp=jnp.full(3, 100.0), kd=jnp.full(3, 20.0))
    payloads = jnp.array([0.0, 0.5, 1.5])
    batch = jax.tree.map(lambda a: jnp.broadcast_to(a, (3,) + jnp.shape(a)), scn)
    batch = batch._replace(uncertainty=batch.uncertainty._replace(payload_mass=payloads))
    sim = J.Sim(dt=0.002, steps=50, t_window=0.05, save=J.SaveAt(None), solver=SIM.solver)
    res = montecarlo.simulate(plant, ctrl, gains, batch, sim)
    for i in (0, 2):
        one = scn._replace(uncertainty=scn.uncertainty._replace(payload_mass=payloads[i]))
        r = J.rollout(plant, ctrl, gains, one, sim)
        np.testing.assert_allclose(res.metrics.ise[i], r.metrics.ise, rtol=1e-12)
    assert res.metrics.ise[2].sum() > res.metrics.ise[0].sum()  # a heavier payload tracks worse
