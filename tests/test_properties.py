"""Properties of the n-link planar arm's physics on random arms and states (hypothesis).

Arms of 2-5 links with random masses, lengths, centres of mass and inertias
(0.5-5 kg, 0.2-1 m, the centre of mass in the middle 60 % of the link, the
inertia about it between 2 % and 20 % of m l^2: a thin rod is 8 %), random
angles and velocities (up to 2 rad/s):

- the mass matrix D(q) is symmetric positive definite;
- dD/dt - 2 V(q, dq) is skew-symmetric (V: the Christoffel Coriolis matrix);
- the RNEA's bias torques are V dq + G, and G is the gradient of the potential;
- the passive arm (no torque, no friction) keeps its energy to 1e-6 of its scale
  over 0.5 s of RK4 at 0.1 ms, or, on a stiffer draw, its drift falls at RK4's
  order when dt is halved (at 1 ms the light, short arms tumbling fastest
  drift by up to 1e-4 of it: RK4's error, which falls as dt^4).

The jitted functions compile once per link count (a shape), so the examples are
few and the cost is mostly those four compilations.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

import jgsmc as J
from jgsmc import dynamics
from jgsmc.integrators import rk4_step

# The slow tier (docs/architecture.md#tests): each link count compiles its programs.
pytestmark = pytest.mark.slow

PLANT = J.PLANAR
DT, STEPS = 1e-4, 5000  # 0.5 s
CHECKS = settings(max_examples=12, deadline=None, database=None)  # 200 pass too (2 min)


def unit(n):
    return st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n).map(np.array)


@st.composite
def arms_and_states(draw):
    """(ArmParams, q, dq) of a random physical arm of 2-5 links."""
    n = draw(st.integers(2, 5))
    mass = 0.5 + 4.5 * draw(unit(n))  # [0.5, 5] kg
    length = 0.2 + 0.8 * draw(unit(n))  # [0.2, 1] m
    com = length * (0.2 + 0.6 * draw(unit(n)))  # inside the link
    inertia = mass * length**2 * (0.02 + 0.18 * draw(unit(n)))
    q = np.pi * (2 * draw(unit(n)) - 1)
    dq = 2.0 * (2 * draw(unit(n)) - 1)  # [-2, 2] rad/s
    p = J.ArmParams(
        mass=jnp.asarray(mass),
        length=jnp.asarray(length),
        com=jnp.asarray(com),
        inertia=jnp.asarray(inertia),
        gravity=jnp.asarray(9.81),
    )
    return p, jnp.asarray(q), jnp.asarray(dq)


@jax.jit
def matrices(p, q, dq):
    """D, dD/dt along dq, V, the bias torques, G and dP/dq at (q, dq)."""
    d, d_dot = jax.jvp(lambda x: PLANT.mass_matrix(p, x), (q,), (dq,))
    grad_p = jax.grad(PLANT.potential_energy, argnums=1)(p, q)
    return d, d_dot, PLANT.coriolis(p, q, dq), PLANT.bias(p, q, dq), PLANT.gravity(p, q), grad_p


@jax.jit
def passive_energy(p, q, dq, dt=DT):
    """The energy at the start, the total and kinetic energy at each of STEPS RK4
    steps of ``dt`` (0.5 s at DT) of the passive arm, and the state at the end. One
    program per link count: dt is traced, so a run at DT / 2 is two calls."""
    zero = jnp.zeros_like(q)

    def field(t, x):
        q, dq = x
        return (dq, dynamics.forward_dynamics(PLANT, p, q, dq, zero)), None

    def step(x, _):
        x_new, _ = rk4_step(field, 0.0, x, dt)
        return x_new, x_new

    end, (qs, dqs) = jax.lax.scan(step, (q, dq), None, length=STEPS)
    energy = partial(dynamics.total_energy, PLANT, p)
    return energy(q, dq), jax.vmap(energy)(qs, dqs), jax.vmap(partial(T, p))(qs, dqs), end


def T(p, q, dq):
    return dynamics.kinetic_energy(PLANT, p, q, dq)


@CHECKS
@given(arms_and_states())
def test_mass_matrix_is_symmetric_positive_definite(arm):
    p, q, dq = arm
    d = np.asarray(matrices(p, q, dq)[0])
    scale = np.abs(d).max()
    np.testing.assert_allclose(d, d.T, rtol=0, atol=1e-13 * scale)
    assert np.linalg.eigvalsh(0.5 * (d + d.T)).min() > 0
    np.linalg.cholesky(d)  # raises if not positive definite


@CHECKS
@given(arms_and_states())
def test_d_dot_minus_two_coriolis_is_skew_symmetric(arm):
    p, q, dq = arm
    _, d_dot, v, *_ = (np.asarray(a) for a in matrices(p, q, dq))
    n = d_dot - 2 * v
    # The scale of the terms: |D| |dq| (dD/dt and V vanish where the arm is stretched).
    scale = np.abs(matrices(p, q, dq)[0]).max() * np.abs(np.asarray(dq)).max()
    np.testing.assert_allclose(n + n.T, 0.0, rtol=0, atol=1e-12 * scale)


@CHECKS
@given(arms_and_states())
def test_rnea_bias_is_coriolis_times_velocity_plus_gradient_of_potential(arm):
    p, q, dq = arm
    _, _, v, bias, g, grad_p = (np.asarray(a) for a in matrices(p, q, dq))
    d = np.asarray(matrices(p, q, dq)[0])
    lift = float(np.sum(np.asarray(p.mass) * np.asarray(p.length))) * 9.81  # the scale of G
    scale = np.abs(d).max() * np.abs(np.asarray(dq)).max() ** 2 + lift
    np.testing.assert_allclose(bias, v @ np.asarray(dq) + g, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(g, grad_p, rtol=0, atol=1e-12 * lift)


def energy_drift(p, q, dq, halvings=0):
    """(max |E - E0| over 0.5 s / the energy's scale, E finite, the kinetic swing
    / the scale), at DT / 2**halvings. The scale: the energy that changes form
    (potential and kinetic swings), not its arbitrary zero; at least the potential
    of lifting every link by its length."""
    # Not weak-typed (as jnp.full's are), so one program per link count.
    p, q, dq = jax.tree.map(lambda a: jnp.asarray(np.asarray(a)), (p, q, dq))
    e0, parts = None, []
    for _ in range(2**halvings):  # the 0.5 s in 2**halvings calls of STEPS steps
        e, energy, kinetic, (q, dq) = passive_energy(p, q, dq, DT / 2**halvings)
        e0 = e if e0 is None else e0
        parts.append((np.asarray(energy), np.asarray(kinetic)))
    e0 = np.asarray(e0)
    energy, kinetic = (np.concatenate(a) for a in zip(*parts, strict=True))
    lift = float(np.sum(np.asarray(p.mass) * np.asarray(p.length))) * 9.81
    scale = max(lift, float(kinetic.max()))
    swing = (kinetic.max() - kinetic.min()) / scale
    return np.abs(energy - e0).max() / scale, bool(np.all(np.isfinite(energy))), swing


# A stiff draw hypothesis found: light links folded back (q = -pi) under a 5 kg last
# link, every joint at -2 rad/s. Its drift at 0.1 ms is 1.05e-5, RK4's own error:
# energy_drift(*STIFF, halvings=1) is 7.0e-7, and at DT / 4 (halvings=2)
# 4.5e-8 (x 1/15 per halving, order 4).
STIFF = (
    J.ArmParams(
        mass=jnp.array([0.5, 0.5, 0.5, 0.5, 5.0]),
        length=jnp.full(5, 0.2),
        com=jnp.array([0.04, 0.04, 0.04, 0.16, 0.04]),
        inertia=jnp.array([4e-4, 4e-4, 4e-4, 4e-4, 4e-3]),
        gravity=jnp.asarray(9.81),
    ),
    jnp.full(5, -np.pi),
    jnp.full(5, -2.0),
)


@CHECKS
@given(arms_and_states())
@example(STIFF)
def test_passive_arm_conserves_energy_under_rk4(arm):
    drift, finite, swing = energy_drift(*arm)
    assert finite and swing > 1e-3  # the arm really moved
    if drift >= 1e-6:
        # Then it must be RK4's truncation error, which falls as dt^4 (x 1/16 per
        # halving); a wrong term in the dynamics would not fall with dt.
        half, _, _ = energy_drift(*arm, halvings=1)
        assert half < drift / 12, (drift, half)
