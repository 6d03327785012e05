"""tuning.pareto: the vmapped sweep over effort weights equals one tuning per weight."""

import jax
import numpy as np
import pytest
from helpers import SAMPLE, pd_problem

from tuning.optimize import OptimSpec, training_batches
from tuning.params import unconstrain
from tuning.pareto import sweep_sequential, sweep_vmap


@pytest.fixture(scope="module")
def pd():
    return pd_problem()


@pytest.mark.slow
def test_vmapped_pareto_sweep_equals_one_tuning_per_lambda(pd):
    gm, _, _, vg, evaluate = pd
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    lambdas, opts = (0.0, 1e-3), OptimSpec(steps=3, learning_rate=0.2)
    th_v, loss_v = sweep_vmap(vg, unconstrain(gm), lambdas, opts, train)
    th_s, loss_s = sweep_sequential(vg, evaluate, unconstrain(gm), lambdas, opts, train)
    np.testing.assert_allclose(th_v, th_s, rtol=1e-10)
    np.testing.assert_allclose(loss_v, loss_s, rtol=1e-10)
    assert loss_s[1] > loss_s[0]  # effort costs something
