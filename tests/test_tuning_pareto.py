"""tuning.pareto: the vmapped sweep over effort weights equals one tuning per weight."""

import jax
import numpy as np
import pytest
from helpers import SAMPLE, pd_problem

from tuning.optimize import Batches, LoopSpec, OptimSpec, make_optimizer, training_batches
from tuning.params import unconstrain
from tuning.pareto import sweep_sequential, sweep_vmap


@pytest.fixture(scope="module")
def pd():
    return pd_problem()


@pytest.mark.slow
def test_vmapped_pareto_sweep_equals_one_tuning_per_lambda(pd):
    gm, _, _, vg, evaluate = pd
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    lambdas, opt = (0.0, 1e-3), make_optimizer(OptimSpec(learning_rate=0.2), 3)
    th_v, loss_v = sweep_vmap(vg, unconstrain(gm), lambdas, opt, 3, train)
    loop, batches = LoopSpec(steps=3), Batches(train)
    th_s, loss_s = sweep_sequential(vg, evaluate, unconstrain(gm), lambdas, opt, loop, batches)
    np.testing.assert_allclose(th_v, th_s, rtol=1e-10)
    np.testing.assert_allclose(loss_v, loss_s, rtol=1e-10)
    assert loss_s[1] > loss_s[0]  # effort costs something
