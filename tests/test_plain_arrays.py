"""Plain-array laws and arms (jgsmc.boundary): a GSMC written in plain jax.numpy on
the built-in TWO_LINK, and a two-link arm written in plain jax.numpy under the
built-in GSMC, give the built-in trajectory through rollout, vmap, grad and
montecarlo.evaluate."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import example

import jgsmc as J
from jgsmc import montecarlo

SIM = J.Sim(dt=1e-3, steps=200, save=J.SaveAt(10))
# Eq. 16's diagnostics need HasDiagnostics, which PlainGSMC leaves out (NaN there).
DIAGNOSTICS = ("sigma_in_zeta", "eq16_held", "eq16_margin")


PlainGSMC = example("plain_gsmc").PlainGSMC
PLAIN_ARM = example("two_link_arm").ARM

CASES = {
    "plain law": (J.TWO_LINK, PlainGSMC()),
    "plain arm": (PLAIN_ARM, J.GSMC(plant=PLAIN_ARM)),
}


def _close(a, b, tol=1e-12):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=tol)


def _plain_metrics(m):
    return m._replace(**dict.fromkeys(DIAGNOSTICS, 0.0))


def _scenarios(k: int):
    scn = J.paper_scenario()
    offsets = jnp.linspace(-0.1, 0.1, k)[:, None] * jnp.array([1.0, -1.0])
    return jax.vmap(lambda d: scn._replace(q0=scn.q0 + d))(offsets)


@pytest.mark.slow
def test_the_plain_forms_raise_nothing_outside_the_rollout():
    # What a user tries first: the functions on arrays give arrays of the built-in's values.
    p, q, dq = J.paper_arm(), jnp.array([0.3, -0.4]), jnp.array([1.0, 2.0])
    _close(PLAIN_ARM.mass_matrix(p, q), J.TWO_LINK.mass_matrix(p, q), 1e-14)
    _close(PLAIN_ARM.bias(p, q, dq), J.TWO_LINK.bias(p, q, dq), 1e-13)


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_rollout_matches_the_builtin(case):
    plant, law = CASES[case]
    gains, scn = J.paper_gsmc_gains(), J.paper_scenario()
    ours = J.rollout(plant, law, gains, scn, SIM)
    ref = J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, SIM)
    _close(ours.traj, ref.traj)
    _close(_plain_metrics(ours.metrics), _plain_metrics(ref.metrics))
    if case == "plain arm":
        _close(ours.metrics, ref.metrics)
    assert float(jnp.max(jnp.abs(ref.traj.e[-1] - ref.traj.e[0]))) > 1e-3  # it moved


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_vmap_and_montecarlo_evaluate_match_the_builtin(case):
    plant, law = CASES[case]
    gains, scns = J.paper_gsmc_gains(), _scenarios(3)
    run = jax.vmap(lambda s: J.rollout(plant, law, gains, s, SIM).traj.q)
    ref = jax.vmap(lambda s: J.rollout(J.TWO_LINK, J.GSMC(), gains, s, SIM).traj.q)
    _close(run(scns), ref(scns))
    sim = SIM._replace(save=J.SaveAt(None))
    _close(
        _plain_metrics(montecarlo.evaluate(plant, law, gains, scns, sim)),
        _plain_metrics(montecarlo.evaluate(J.TWO_LINK, J.GSMC(), gains, scns, sim)),
    )


@pytest.mark.slow
@pytest.mark.parametrize("case", CASES)
def test_gradient_matches_the_builtin(case):
    plant, law = CASES[case]
    scn = J.paper_scenario()
    sim = SIM._replace(save=J.SaveAt(None))

    def loss(p, c, g):
        return J.rollout(p, c, g, scn, sim).metrics.ise.sum()

    ours = jax.grad(loss, argnums=2)(plant, law, J.paper_gsmc_gains())
    ref = jax.grad(loss, argnums=2)(J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains())
    for a, b in zip(jax.tree.leaves(ours), jax.tree.leaves(ref), strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-10, atol=1e-14)
    assert float(jnp.max(jnp.abs(ref.rho))) > 0


@pytest.mark.slow
def test_segmented_api_takes_a_plain_law():
    gains, scn = J.paper_gsmc_gains(), J.paper_scenario()
    args = (PLAIN_ARM, PlainGSMC(plant=PLAIN_ARM), gains, scn, SIM)
    seg = J.segments(*args)
    state, a = seg.update(seg.init(), 100)
    state, b = seg.update(state, 100)
    _close(seg.finish(state, [a, b]).traj, J.rollout(J.TWO_LINK, J.GSMC(), gains, scn, SIM).traj)


def test_builtins_declare_the_per_scalar_form_and_plain_code_does_not():
    from jgsmc.boundary import ArrayLaw, ArrayPlant, per_scalar_law, per_scalar_plant

    assert per_scalar_plant(J.TWO_LINK) is J.TWO_LINK
    assert isinstance(per_scalar_plant(PLAIN_ARM), ArrayPlant)
    assert isinstance(per_scalar_law(PlainGSMC()), ArrayLaw)
    assert isinstance(per_scalar_law(J.GSMC(plant=PLAIN_ARM)).plant, ArrayPlant)
    assert per_scalar_law(J.GSMC()) == J.GSMC()
