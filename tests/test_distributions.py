"""Uncertainty distributions: seeded sampling, supports, and bad input refused by name."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jgsmc.config.distributions import parse_distributions
from jgsmc.distributions import FIELDS, sample
from jgsmc.scenario import paper_scenario

# The slow tier (docs/architecture.md#tests): the shared draw of N samples compiles
# every field's sampler, op by op.
pytestmark = pytest.mark.slow

TWO_PI = 2 * np.pi
SPEC = {
    "mass_offset": {"dist": "uniform", "low": -0.3, "high": 0.3},
    "inertia_offset": {"dist": "uniform", "low": [-0.1, -0.2], "high": [0.1, 0.2]},
    "payload": {"dist": "truncnormal", "mean": 0.1, "std": 0.2, "low": 0.0, "high": 0.5},
    "dist_amp": {"dist": "uniform", "low": -0.2, "high": 0.2, "relative": True},
    "dist_phase": {"dist": "uniform", "low": 0.0, "high": TWO_PI},
    "noise_q": {"dist": "fixed", "value": 1e-3},
    "q0": {"dist": "normal", "std": 0.01},
    # Every other field of the scenario, so each is sampled at least once.
    "coulomb_vel": {"dist": "truncnormal", "mean": 0.07, "std": 0.0, "low": 0.0, "high": 0.05},
    **{
        name: {"dist": "uniform", "low": 0.0, "high": 0.01}
        for name in (
            "length_offset",
            "com_offset",
            "mod_amp",
            "mod_freq",
            "mod_phase",
            "dist_freq",
            "viscous",
            "coulomb",
            "noise_dq",
            "dq0",
        )
    },
}


N = 2000  # one sample size throughout: eager ops compile once per shape


@pytest.fixture(scope="module")
def sampler():
    return parse_distributions(SPEC, paper_scenario())


@pytest.fixture(scope="module")
def drawn(sampler):
    return jax.device_get(sampler.sample(jax.random.key(1), N))


def test_same_seed_gives_identical_samples_and_another_seed_does_not(sampler, drawn):
    again = sampler.sample(jax.random.key(1), N)
    other = sampler.sample(jax.random.key(2), N)
    for x, y in zip(jax.tree.leaves(drawn), jax.tree.leaves(again), strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(drawn.uncertainty.mass_offset, other.uncertainty.mass_offset)
    # Raw uint32 key data is accepted as well as a typed key.
    raw = sampler.sample(jax.random.key_data(jax.random.key(1)), N)
    np.testing.assert_array_equal(drawn.q0, raw.q0)


def test_every_leaf_is_batched_and_each_sample_has_its_own_noise_key(drawn):
    base = paper_scenario()
    for leaf, ref in zip(jax.tree.leaves(drawn), jax.tree.leaves(base), strict=True):
        assert leaf.shape == (N,) + jnp.shape(ref)
    assert len({tuple(k) for k in np.asarray(drawn.key)}) == N
    # What is not sampled keeps its value: the controller's nominal model.
    np.testing.assert_array_equal(drawn.nominal.mass, np.broadcast_to(base.nominal.mass, (N, 2)))


def test_draws_stay_in_their_supports(drawn):
    u = drawn.uncertainty
    assert np.all(np.abs(u.mass_offset) <= 0.3)
    assert np.all(np.abs(u.inertia_offset) <= np.array([0.1, 0.2]))
    assert np.abs(u.inertia_offset[:, 1]).max() > 0.19  # the per-joint bound is used
    assert np.all((u.payload >= 0.0) & (u.payload <= 0.5))
    # Relative: 0.5 N m (1 + U(-0.2, 0.2)).
    assert np.all((u.dist_amp >= 0.4 - 1e-12) & (u.dist_amp <= 0.6 + 1e-12))
    assert u.dist_amp.min() < 0.41 and u.dist_amp.max() > 0.59
    np.testing.assert_array_equal(u.noise_q, 1e-3)
    assert abs(float(np.mean(u.mass_offset))) < 0.02  # centred on the paper's value 0


def test_normal_offsets_have_the_configured_spread(drawn):
    q0 = np.asarray(drawn.q0)
    np.testing.assert_allclose(q0.mean(axis=0), [-np.pi / 18, np.pi / 9], atol=1.5e-3)
    np.testing.assert_allclose(q0.std(axis=0), 0.01, rtol=0.07)


def test_a_field_draws_from_its_own_key_so_others_do_not_change(drawn):
    fewer = parse_distributions({k: v for k, v in SPEC.items() if k != "viscous"}, paper_scenario())
    b = jax.device_get(sample(fewer, jax.random.key(1), N))
    np.testing.assert_array_equal(drawn.uncertainty.mass_offset, b.uncertainty.mass_offset)
    np.testing.assert_array_equal(drawn.q0, b.q0)
    np.testing.assert_array_equal(b.uncertainty.viscous, 0.0)  # back at its centre


def test_every_scenario_field_is_sampled_and_zero_std_truncnormal_is_its_clipped_mean(drawn):
    assert set(SPEC) == set(FIELDS)
    u = drawn.uncertainty
    np.testing.assert_allclose(u.coulomb_vel, 0.01 + 0.05, rtol=1e-15)  # centre + clip(0.07)
    for name in ("viscous", "noise_dq", "mod_phase"):
        x = getattr(u, name)
        assert np.all((x >= 0) & (x <= 0.01)) and np.ptp(x) > 0.009, name


@pytest.mark.slow
def test_shared_leaves_stay_unbatched_and_give_the_same_metrics():
    """montecarlo.simulate(varying=sampler.varying()): the leaves no distribution
    samples are passed once, unbatched; every metric equals the all-batched run."""
    import jgsmc as J
    from jgsmc import montecarlo as mc

    sampler = parse_distributions(
        {"mass_offset": {"dist": "uniform", "low": -0.2, "high": 0.2}}, paper_scenario()
    )
    mask = sampler.varying()
    assert bool(mask.uncertainty.mass_offset) and bool(mask.key)
    assert not any(jax.tree.leaves(mask.reference)) and not bool(mask.uncertainty.dist_amp)
    scn, sim = sampler.sample(jax.random.key(0), 5), J.Sim(1e-3, 200)
    law, gains = J.GSMC(), J.paper_gsmc_gains()
    full = mc.evaluate(J.TWO_LINK, law, gains, scn, sim)
    shared = mc.evaluate(J.TWO_LINK, law, gains, scn, sim, varying=mask, chunk_size=2)
    for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(shared), strict=True):
        np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), rtol=1e-13)
    assert np.ptp(np.asarray(full.rms)[:, 0]) > 0  # the samples do differ


def test_a_chains_fields_are_sampled_around_its_scenario():
    """configs/panda-montecarlo.toml's distributions on the Panda's ChainUncertainty."""
    from pathlib import Path

    from jgsmc import config as C
    from jgsmc.distributions import CHAIN_FIELDS, varying

    cfg = C.load_config(Path(__file__).resolve().parents[1] / "configs/panda-montecarlo.toml")
    base = C.build_scenario(cfg)
    table = cfg.sections["montecarlo"]["distributions"]
    sampler = parse_distributions(table, base)
    assert set(table) <= set(CHAIN_FIELDS)
    u = jax.device_get(sampler.sample(jax.random.key(3), 400).uncertainty)
    assert u.payload_mass.shape == (400,) and u.payload_com.shape == (400, 3)
    assert np.all((u.payload_mass >= 0) & (u.payload_mass <= 2)) and np.ptp(u.payload_mass) > 1.9
    np.testing.assert_array_less(np.abs(u.payload_com - np.array([0, 0, 0.08])), 0.05 + 1e-12)
    v0 = np.asarray(base.uncertainty.viscous)
    assert np.all((u.viscous >= 0.5 * v0 - 1e-12) & (u.viscous <= 1.5 * v0 + 1e-12))
    assert u.mount_rotation.shape == (400, 3, 3)  # constants broadcast, never sampled
    np.testing.assert_array_equal(u.mount_rotation[7], np.asarray(base.uncertainty.mount_rotation))
    mask = varying(sampler)
    assert mask.uncertainty.payload_mass and not mask.uncertainty.mount_rotation
