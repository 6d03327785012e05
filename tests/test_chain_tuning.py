"""The tuning loss on a 3-D chain from a URDF: its reverse-mode gradient against
central differences.

configs/panda-tune.toml's problem, shrunk: the shipped Panda with joints 4-7 locked at
the ready pose (the forearm, wrist and hand welded to link 3 and merged into its
inertia, as ``load_urdf``'s ``lock`` does), so three non-parallel axes; GSMC's 13
gains (gamma, kappa, l, rho per joint and zeta, every one free, zeta bounded); a
flange payload and joint friction the nominal model lacks, 2 arms sampled around
that (payload mass, viscous and Coulomb friction, the start 0.5 deg off), 40 RK4
steps of 1 ms with the looped stages, the margin term active. The gradient is
``tuning.optimize.make_gradient``'s (each step checkpointed), so
the whole path the tuner differentiates is checked: the gain
map, the chain's true arm, the rollout, the metrics, the penalty and the risk.

Three axes, not seven: the gradient program is the suite's largest compile, and
the 7-axis one traces and compiles in about 61 s on a 2-core runner against 28 s
for this one. The 7-axis Panda's dynamics and their derivatives are checked
against Pinocchio in tests/test_spatial.py.

Float64 comes from tests/conftest.py.
"""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgsmc as J
from jgsmc.distributions import FieldDist, Sampler, centre
from jgsmc.plants import library
from jgsmc.plants.chain import ChainPlant
from jgsmc.plants.urdf import load_urdf
from jgsmc.scenario import chain_scenario, no_chain_uncertainty
from tuning.loss import LossSpec, Task, margin_penalty, start_rates
from tuning.optimize import as_weight, make_gradient
from tuning.params import constrain, gain_map, unconstrain

DT, STEPS = 1e-3, 40
READY = np.array([0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4])
N = 3  # the axes left free; joints 4-7 stay at READY


def _dist(base, name, kind, *, low=0.0, high=0.0, std=0.0, relative=False) -> FieldDist:
    shape = centre(base, name).shape

    def full(v):
        return np.full(shape, v)

    return FieldDist(name, kind, full(low), full(high), full(0.0), full(std), full(0.0), relative)


def panda_problem():
    """(task, gain map, loss spec, 2 sampled scenarios): configs/panda-tune.toml's, shrunk."""
    path = library.robots_dir() / "panda_description" / "urdf" / "panda.urdf"
    lock = {"panda_finger_joint1": 0.0, "panda_finger_joint2": 0.0}
    lock |= {f"panda_joint{j + 1}": float(READY[j]) for j in range(N, 7)}
    model, params = load_urdf(path, "panda_link8", name="panda-3-axis", lock=lock)
    plant = ChainPlant(model)
    ref = J.Sinusoid(
        amplitude=jnp.array([0.3, 0.2, 0.3, 0.25, 0.3, 0.25, 0.3])[:N],
        frequency=jnp.array([1.0, 1.2, 0.8, 1.0, 1.4, 1.1, 1.3])[:N],
        phase=jnp.zeros(N),
        offset=jnp.asarray(READY[:N]),
    )
    unc = no_chain_uncertainty(model)._replace(
        payload_mass=jnp.array(1.0),
        payload_com=jnp.array([0.0, 0.0, 0.08]),
        payload_inertia=jnp.array([2e-3, 2e-3, 1e-3, 0.0, 0.0, 0.0]),
        mass_offset=jnp.full(N, 0.1),
        viscous=jnp.array([0.5, 0.5, 0.4, 0.4, 0.2, 0.2, 0.1])[:N],
        coulomb=jnp.array([0.6, 0.6, 0.5, 0.5, 0.3, 0.3, 0.2])[:N],
        coulomb_asym=jnp.full(N, 0.1),
        coulomb_vel=jnp.array(0.1),
        stribeck=jnp.array([0.3, 0.3, 0.2, 0.2, 0.1, 0.1, 0.1])[:N],
        stribeck_vel=jnp.full(N, 0.2),
    )
    base = chain_scenario(model, params, ref, READY[:N], uncertainty=unc)
    sampler = Sampler(
        base,
        (
            _dist(base, "payload_mass", "uniform", low=-1.0, high=1.0),
            _dist(base, "viscous", "uniform", low=-0.5, high=0.5, relative=True),
            _dist(base, "coulomb", "uniform", low=-0.5, high=0.5, relative=True),
            _dist(base, "q0", "normal", std=np.deg2rad(0.5)),
        ),
    )
    gains = J.GSMCGains(
        gamma=jnp.full(N, 5.0),
        kappa=jnp.full(N, 5.0),
        l=jnp.full(N, 5.0),
        rho=jnp.full(N, 150.0),
        zeta=jnp.array(0.5),
    )
    gm = gain_map(gains, bounds={"zeta": (0.01, 10.0)})
    sim = J.Sim(dt=DT, steps=STEPS, solver=J.Solver("rk4-loop"))
    task = Task(plant, J.GSMC(plant=plant, smoothing="sat"), sim)
    # margin 0.35 (the config's is 0.5): the boundary layer's loop, about 1230/s here
    # (rho = 150), is over 0.35 x 2.785 / dt = 975/s, so the penalty and its gradient
    # are in play; weighted 0.1, its gradient is of the size of the rollout's instead
    # of swamping it.
    spec = LossSpec(
        tracking="rms",
        t_window=0.01,
        effort="effort",
        effort_weight=1e-5,
        margin_weight=0.1,
        margin=0.35,
    )
    return task, gm, spec, sampler.sample(jax.random.key(0), 2)


@pytest.mark.slow
def test_chain_gsmc_loss_gradient_matches_central_differences():
    task, gm, spec, scn = panda_problem()
    # Each step checkpointed (remat = 1, as configs/tune-4link.toml); the config's
    # segments (remat = 40) give the same gradient (tests/test_rollout.py).
    vg = make_gradient(task, gm, spec)
    theta = jnp.asarray(unconstrain(gm)) + 0.05  # off the round starting values
    lam = as_weight(spec.effort_weight)
    value, grad, aux = vg(theta, scn, lam)
    grad = np.asarray(grad)
    assert theta.dtype == jnp.float64 and grad.dtype == np.float64 and gm.size == 13
    # A problem worth checking: both arms finite, errors of a fraction of a degree, the
    # margin penalty active on both, and no gain without an effect on the loss.
    assert int(aux.diverged) == 0 and np.isfinite(float(value))
    assert 0.05 < float(value) < 5.0, float(value)
    rates = jax.jit(partial(start_rates, task))(constrain(gm, theta), scn)  # op by op: 5.8 s
    assert np.all(np.asarray(margin_penalty(rates, DT, spec.margin)) > 1e-4)
    assert np.all(grad != 0.0)

    # Central differences through the same compiled function. The
    # error of a central difference is truncation, (h^2 / 6) f''', plus rounding,
    # ~ delta_f / h with delta_f ~ 1e-14 |f| the rollout's accumulated rounding: measured
    # here over all 13 gains, rel = 7.4e-8 at h = 1e-4 and 2.4e-9 at h = 1e-5, where
    # the worst entry's error grows again (1.3e-6: rounding). h = 3e-5 gives rel =
    # 6.5e-9 and at most 2.7e-7 per entry. The bounds leave a factor of over 100
    # for another CPU's or XLA's rounding; the gradient without the margin term is
    # off by rel = 1.01, so a dropped or misscaled term fails them.
    h = 3e-5

    def loss(th):
        return float(vg(th, scn, lam)[0])

    def central(v):
        return (loss(theta + h * v) - loss(theta - h * v)) / (2 * h)

    # Every gain one by one; then two random directions, which move all 13 at once.
    names = gm.free_names
    fd = np.array([central(e) for e in np.eye(gm.size)])
    rel = np.linalg.norm(grad - fd) / np.linalg.norm(fd)
    assert rel < 1e-6, (rel, grad, fd)
    per_entry = np.abs(grad - fd) / np.maximum(np.abs(fd), 1e-3 * np.abs(fd).max())
    assert per_entry.max() < 2e-5, (names[int(per_entry.argmax())], per_entry.max())
    for v in np.random.default_rng(0).normal(size=(2, gm.size)):
        v /= np.linalg.norm(v)
        d = central(v)
        assert abs(grad @ v - d) < 1e-6 * np.linalg.norm(grad), (grad @ v, d)
