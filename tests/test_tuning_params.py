"""tuning.params: the map from unconstrained theta to a law's gains (bounds, frozen
entries, transforms) and its checks."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jgsmc as J
from tuning.params import constrain, gain_map, unconstrain

LAW_GAINS = [
    J.paper_gsmc_gains(),
    J.paper_smc_gains(),
    J.paper_robust_gains(),
    J.default_pd_gains(),
]


@pytest.mark.parametrize("transform", ["log", "softplus"])
@pytest.mark.parametrize("gains", LAW_GAINS, ids=lambda g: type(g).__name__)
@pytest.mark.slow
def test_constrain_inverts_unconstrain_for_every_law(gains, transform):
    names = gains._fields
    bounds = {names[0]: (0.5, 200.0), f"{names[-1]}": (0.01, 100.0)}
    gm = gain_map(gains, bounds=bounds, transform=transform, frozen=[names[1]])
    back = constrain(gm, unconstrain(gm))
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(gains), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=0)
    frozen = getattr(back, names[1])
    np.testing.assert_array_equal(frozen, getattr(gains, names[1]))  # bitwise
    assert gm.size == len(gm.names) - np.size(getattr(gains, names[1]))


@pytest.mark.slow
def test_constrained_gains_respect_bounds_for_any_theta():
    gm = gain_map(J.paper_gsmc_gains(), bounds={"zeta": (0.1, 2.0), "rho[1]": (1.0, 50.0)})
    for theta in (np.full(gm.size, -40.0), np.full(gm.size, 40.0)):
        g = constrain(gm, theta)
        assert 0.1 <= float(g.zeta) <= 2.0 and 1.0 <= float(g.rho[1]) <= 50.0
        assert np.all(np.asarray(g.l) >= 0) and np.all(np.isfinite(np.asarray(g.rho)))


@pytest.mark.slow
def test_frozen_entries_unchanged_after_an_optimiser_step():
    start = J.paper_gsmc_gains()
    gm = gain_map(start, frozen=["kappa", "rho[1]"])
    assert "rho[0]" in gm.free_names and "rho[1]" not in gm.free_names

    def f(theta):
        g = constrain(gm, theta)
        return sum(jnp.sum(x**2) for x in g)  # every gain, frozen ones included

    opt = optax.adam(0.3)
    theta = jnp.asarray(unconstrain(gm))
    upd, _ = opt.update(jax.jit(jax.grad(f))(theta), opt.init(theta), theta)
    after = constrain(gm, optax.apply_updates(theta, upd))
    np.testing.assert_array_equal(after.kappa, start.kappa)
    assert float(after.rho[1]) == float(start.rho[1])
    assert float(after.rho[0]) != float(start.rho[0])


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"frozen": ["nope"]}, "tuning.frozen"),
        ({"bounds": {"rho": (200.0, 300.0)}}, "tuning.bounds.rho[0]"),
        ({"bounds": {"zeta": (1.0, 0.5)}}, "tuning.bounds.zeta"),
        ({"transform": "exp"}, "tuning.transform"),
    ],
)
def test_bad_parameter_settings_name_their_field(kwargs, field):
    with pytest.raises(ValueError) as err:
        gain_map(J.paper_gsmc_gains(), **kwargs)
    assert str(err.value).startswith(f"{field}: ")
