"""The n-link planar arm (CRBA / RNEA) against the closed form and its own identities.

float64 is switched on by tests/conftest.py.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgsmc.plants import planar, two_link
from jgsmc.plants.params import ArmParams, paper_arm

N_STATES = 20

# Jitted once here (shapes repeat across states) so the state loops do not pay
# for eager op-by-op dispatch; test_vmap_and_jit_over_parameter_batch checks
# that eager, jit and vmap agree.
mass_matrix = jax.jit(planar.mass_matrix)
coriolis = jax.jit(planar.coriolis)
gravity = jax.jit(planar.gravity)
bias = jax.jit(planar.bias)
inverse_dynamics = jax.jit(planar.inverse_dynamics)
potential_energy = jax.jit(planar.potential_energy)
grad_potential = jax.jit(jax.grad(planar.potential_energy, argnums=1))


@jax.jit
def mass_matrix_rate(p, q, dq):
    """dD/dt along dq, shape (n, n)."""
    return jax.jvp(lambda q_: planar.mass_matrix(p, q_), (q,), (dq,))[1]


def random_arm(rng: np.random.Generator, n: int) -> ArmParams:
    """Arm with random links; the COM sits anywhere from 10% to 90% along each link."""
    length = rng.uniform(0.2, 0.8, n)
    return ArmParams(
        mass=jnp.asarray(rng.uniform(0.5, 5.0, n)),
        length=jnp.asarray(length),
        com=jnp.asarray(rng.uniform(0.1, 0.9, n) * length),
        inertia=jnp.asarray(rng.uniform(0.01, 0.5, n)),
        gravity=jnp.asarray(9.81),
    )


def random_states(rng: np.random.Generator, n: int, k: int = N_STATES):
    """k random (q, dq, ddq), each of shape (n,)."""
    for _ in range(k):
        yield tuple(jnp.asarray(rng.uniform(-lim, lim, n)) for lim in (np.pi, 3.0, 5.0))


def close(actual, desired, atol):
    np.testing.assert_allclose(np.asarray(actual), np.asarray(desired), rtol=0, atol=atol)


def test_x64_is_on():
    # Every tolerance below assumes float64.
    assert jnp.zeros(()).dtype == jnp.float64


@pytest.mark.parametrize("arm", ["paper", "random"])
@pytest.mark.slow
def test_two_links_match_closed_form(arm):
    rng = np.random.default_rng(1)
    p = paper_arm() if arm == "paper" else random_arm(rng, 2)
    if arm == "random":
        assert not np.allclose(p.com, 0.5 * p.length)
    for q, dq, _ in random_states(rng, 2):
        close(mass_matrix(p, q), two_link.mass_matrix(p, q), 1e-12)
        close(coriolis(p, q, dq), two_link.coriolis(p, q, dq), 1e-12)
        close(gravity(p, q), two_link.gravity(p, q), 1e-12)
        expected_bias = two_link.coriolis(p, q, dq) @ dq + two_link.gravity(p, q)
        close(bias(p, q, dq), expected_bias, 1e-12)
        close(potential_energy(p, q), two_link.potential_energy(p, q), 1e-12)


@pytest.mark.slow
def test_one_link_pendulum():
    # A single link is a compound pendulum: D = I + m c^2, G = m g c cos q.
    p = ArmParams(*(jnp.array([x]) for x in (2.0, 0.5, 0.2, 0.03)), gravity=jnp.asarray(9.81))
    q, dq = jnp.array([0.4]), jnp.array([1.3])
    close(mass_matrix(p, q), [[0.03 + 2.0 * 0.2**2]], 1e-15)
    close(bias(p, q, dq), [2.0 * 9.81 * 0.2 * np.cos(0.4)], 1e-14)


@pytest.mark.slow
def test_forward_kinematics_tip():
    rng = np.random.default_rng(2)
    p = random_arm(rng, 3)
    q = jnp.array([0.3, -1.1, 2.0])
    joints = planar.forward_kinematics(p, q)
    assert joints.shape == (4, 2)
    theta = np.cumsum(q)
    tip = np.sum(np.asarray(p.length)[:, None] * np.stack([np.cos(theta), np.sin(theta)], -1), 0)
    close(joints[0], [0.0, 0.0], 0.0)
    close(joints[-1], tip, 1e-15)


@pytest.mark.slow
@pytest.mark.parametrize("n", [3, 5])
def test_dynamics_identities(n):
    rng = np.random.default_rng(10 + n)
    p = random_arm(rng, n)
    for q, dq, ddq in random_states(rng, n):
        d = mass_matrix(p, q)
        assert d.shape == (n, n)
        close(d, d.T, 1e-12)
        assert np.linalg.eigvalsh(np.asarray(d)).min() > 0
        # Passivity: dD/dt - 2V is skew-symmetric, dD/dt the derivative of D along dq.
        n_mat = mass_matrix_rate(p, q, dq) - 2 * coriolis(p, q, dq)
        close(n_mat, -n_mat.T, 1e-12)
        g = gravity(p, q)
        close(g, grad_potential(p, q), 1e-12)
        close(bias(p, q, dq), coriolis(p, q, dq) @ dq + g, 1e-11)
        tau = inverse_dynamics(p, q, dq, ddq)
        close(tau, d @ ddq + bias(p, q, dq), 1e-11)


@pytest.mark.slow
def test_kinetic_energy_from_link_velocities():
    n = 4
    rng = np.random.default_rng(4)
    p = random_arm(rng, n)

    def coms(q):
        # COMs placed from the joint positions alone, independently of the dynamics code.
        joints = planar.forward_kinematics(p, q)
        return joints[:-1] + (p.com / p.length)[:, None] * (joints[1:] - joints[:-1])

    @jax.jit
    def energies(q, dq):
        _, v_com = jax.jvp(coms, (q,), (dq,))
        omega = jnp.cumsum(dq)  # absolute angular velocity of each link
        t_links = 0.5 * jnp.sum(p.mass * jnp.sum(v_com**2, -1) + p.inertia * omega**2)
        return 0.5 * dq @ planar.mass_matrix(p, q) @ dq, t_links

    for q, dq, _ in random_states(rng, n):
        close(planar.com_positions(p, q), coms(q), 1e-15)
        t_matrix, t_links = energies(q, dq)
        assert abs(float(t_matrix) - float(t_links)) < 1e-12
        assert float(t_links) > 0


@pytest.mark.slow
def test_vmap_and_jit_over_parameter_batch():
    n, batch = 3, 8
    rng = np.random.default_rng(5)
    arms = [random_arm(rng, n) for _ in range(batch)]
    pb = jax.tree.map(lambda *xs: jnp.stack(xs), *arms)
    qb, dqb, ddqb = (jnp.asarray(rng.uniform(-2, 2, (batch, n))) for _ in range(3))
    fns = {
        "mass_matrix": (planar.mass_matrix, (qb,)),
        "coriolis": (planar.coriolis, (qb, dqb)),
        "gravity": (planar.gravity, (qb,)),
        "bias": (planar.bias, (qb, dqb)),
        "potential_energy": (planar.potential_energy, (qb,)),
        "inverse_dynamics": (planar.inverse_dynamics, (qb, dqb, ddqb)),
        "forward_kinematics": (planar.forward_kinematics, (qb,)),
    }
    for name, (fn, args) in fns.items():
        batched = jax.jit(jax.vmap(fn))(pb, *args)
        assert batched.shape[0] == batch, name
        single = jax.jit(fn)
        for b in range(batch):
            close(batched[b], single(arms[b], *(a[b] for a in args)), 1e-12)
        # Eager (op-by-op) agrees with compiled; one sample, as eager dispatch is slow.
        close(fn(arms[0], *(a[0] for a in args)), batched[0], 1e-12)
