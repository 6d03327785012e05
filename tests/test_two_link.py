"""Physics of the closed-form two-link arm (Eqs. 27-32) and the dynamics helpers."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgsmc import dynamics
from jgsmc.plants import TWO_LINK, add_payload, paper_arm, two_link
from jgsmc.plants.params import ArmParams

RNG = np.random.default_rng(1)
STATES = [(RNG.uniform(-np.pi, np.pi, 2), RNG.normal(0, 2, 2)) for _ in range(25)]


def random_arm(rng) -> ArmParams:
    length = rng.uniform(0.2, 1.0, 2)
    return ArmParams(
        mass=jnp.asarray(rng.uniform(0.5, 5, 2)),
        length=jnp.asarray(length),
        com=jnp.asarray(length * rng.uniform(0.2, 0.8, 2)),
        inertia=jnp.asarray(rng.uniform(0.01, 1, 2)),
        gravity=jnp.asarray(9.81),
    )


ARMS = [paper_arm(), random_arm(np.random.default_rng(7))]


@pytest.mark.parametrize("p", ARMS)
def test_mass_matrix_symmetric_positive_definite(p):
    for q, _ in STATES:
        d = np.asarray(two_link.mass_matrix(p, jnp.asarray(q)))
        assert np.max(np.abs(d - d.T)) == 0.0
        assert np.linalg.eigvalsh(d).min() > 1e-3


@pytest.mark.parametrize("p", ARMS)
@pytest.mark.slow
def test_ddot_minus_2v_is_skew_symmetric(p):
    for q, dq in STATES:
        q, dq = jnp.asarray(q), jnp.asarray(dq)
        d_dot = jax.jvp(lambda q: two_link.mass_matrix(p, q), (q,), (dq,))[1]
        n = np.asarray(d_dot - 2 * two_link.coriolis(p, q, dq))
        assert np.max(np.abs(n + n.T)) < 1e-13


@pytest.mark.parametrize("p", ARMS)
@pytest.mark.slow
def test_gravity_is_gradient_of_potential(p):
    for q, _ in STATES:
        q = jnp.asarray(q)
        grad_p = jax.grad(lambda q: two_link.potential_energy(p, q))(q)
        assert np.max(np.abs(grad_p - two_link.gravity(p, q))) < 1e-13


def test_printed_g1_is_not_the_gradient_of_the_potential():
    # Reading note 1: Eq. 32's '1/2 m1 l2' differs from dP/dq by 1/2 m1 (l1 - l2) g cos q1.
    p, q = paper_arm(), jnp.array([0.3, -0.4])
    diff = two_link.gravity(p, q) - two_link.gravity_as_printed(p, q)
    expected = 0.5 * p.mass[0] * (p.length[0] - p.length[1]) * p.gravity * jnp.cos(q[0])
    assert abs(float(diff[0] - expected)) < 1e-13
    assert abs(float(diff[0])) > 0.5  # N m: large enough to matter
    assert float(diff[1]) == 0.0


def test_paper_mass_matrix_matches_printed_eq30():
    p, q2 = paper_arm(), 0.7
    m1, m2, l1, l2, i1, i2 = 4.8152, 0.7134, 0.300, 0.268, 7.462, 0.106
    d11 = i1 + i2 + (m1 / 4 + m2) * l1**2 + m2 * l2**2 / 4 + m2 * l1 * l2 * np.cos(q2)
    d12 = i2 + 0.5 * m2 * l1 * l2 * np.cos(q2) + m2 * l2**2 / 4
    d22 = i2 + m2 * l2**2 / 4
    d = two_link.mass_matrix(p, jnp.array([0.1, q2]))
    np.testing.assert_allclose(d, [[d11, d12], [d12, d22]], rtol=0, atol=1e-14)


@pytest.mark.slow
def test_forward_and_inverse_dynamics_are_inverse():
    p = paper_arm()
    for q, dq in STATES[:10]:
        q, dq = jnp.asarray(q), jnp.asarray(dq)
        tau = jnp.array([3.0, -1.5])
        ddq = dynamics.forward_dynamics(TWO_LINK, p, q, dq, tau)
        back = dynamics.inverse_dynamics(TWO_LINK, p, q, dq, ddq)
        assert np.max(np.abs(back - tau)) < 1e-12


@pytest.mark.slow
def test_payload_adds_point_mass_inertia():
    # D with a tip payload equals D of the bare arm plus m_p J^T J (tip Jacobian).
    p, mp = paper_arm(), 0.8
    q, dq = jnp.array([0.4, 0.9]), jnp.array([0.3, -0.7])

    def tip(q):
        l1, l2 = p.length
        return jnp.array(
            [
                l1 * jnp.cos(q[0]) + l2 * jnp.cos(q[0] + q[1]),
                l1 * jnp.sin(q[0]) + l2 * jnp.sin(q[0] + q[1]),
            ]
        )

    jac = jax.jacfwd(tip)(q)
    d_expected = two_link.mass_matrix(p, q) + mp * jac.T @ jac
    d_payload = two_link.mass_matrix(add_payload(p, jnp.asarray(mp)), q)
    assert np.max(np.abs(d_payload - d_expected)) < 1e-13
    p_expected = two_link.potential_energy(p, q) + mp * p.gravity * tip(q)[1]
    p_payload = two_link.potential_energy(add_payload(p, jnp.asarray(mp)), q)
    assert abs(float(p_payload - p_expected)) < 1e-13
    ke = dynamics.kinetic_energy(TWO_LINK, add_payload(p, jnp.asarray(mp)), q, dq)
    ke_expected = dynamics.kinetic_energy(TWO_LINK, p, q, dq) + 0.5 * mp * jnp.sum((jac @ dq) ** 2)
    assert abs(float(ke - ke_expected)) < 1e-13


@pytest.mark.slow
def test_vmap_over_parameter_samples():
    arms = [random_arm(np.random.default_rng(s)) for s in range(6)]
    ps = jax.tree.map(lambda *xs: jnp.stack(xs), *arms)
    q = jnp.array([0.2, 0.5])
    batched = jax.vmap(lambda p: two_link.mass_matrix(p, q))(ps)
    assert batched.shape == (6, 2, 2)
    for i, p_i in enumerate(arms):
        assert np.max(np.abs(batched[i] - two_link.mass_matrix(p_i, q))) == 0.0
