"""The tuning problem as a library object (tuning/problem.py): built from Python
objects, with no config, and the same problem the ``[tuning]`` section builds."""

from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgsmc as J
from jgsmc.distributions import FieldDist, Sampler
from tuning.loss import LossSpec
from tuning.params import unconstrain
from tuning.problem import DataSpec, datasets, forward_loss, make_problem


def _uniform(field: str, low: float, high: float, n: int | None = 2) -> FieldDist:
    shape = () if n is None else (n,)
    z = np.zeros(shape)
    lo, hi = np.full(shape, low), np.full(shape, high)
    return FieldDist(field, "uniform", lo, hi, z, z, z, False)


@pytest.mark.slow
def test_a_problem_from_library_objects_samples_and_evaluates_its_loss():
    spec = SimpleNamespace(
        label="GSMC", law="gsmc", controller=J.GSMC(), gains=J.paper_gsmc_gains()
    )
    dists = (_uniform("mass_offset", -0.2, 0.2), _uniform("payload", 0.0, 0.3, None))
    sampler = Sampler(J.paper_scenario(), dists)
    sim = J.Sim(dt=0.002, steps=40)
    problem = make_problem(spec, J.TWO_LINK, sampler, sim, frozen=("kappa",))
    gm = problem.gm
    assert "kappa[0]" in gm.names and "kappa[0]" not in gm.free_names
    assert gm.size == len(gm.free_names) == len(gm.names) - 2  # kappa's two entries held
    train, test = datasets(problem, DataSpec(train_batch=2, test_batch=3))
    assert train(0).q0.shape == (2, 2) and test.q0.shape == (3, 2)
    loss = jax.jit(forward_loss(problem, LossSpec(t_window=0.04)))
    value, aux = loss(jnp.asarray(unconstrain(gm)), test, jnp.asarray(0.0))
    per = np.asarray(aux.per_sample)
    assert per.shape == (3,) and np.all(np.isfinite(per)) and np.all(per > 0)
    assert np.unique(per).size == 3  # three sampled arms, three losses
    np.testing.assert_allclose(float(value), per.mean(), rtol=1e-12)
