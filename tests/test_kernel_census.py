"""The fused kernels XLA makes of one RK4 step of a batched rollout, and the work in them: ceilings.

The per-scalar hot path (``jgsmc.jointvec``) exists so that an RK4 step of
``vmap(rollout)`` compiles to loops over the sample axis, all of one shape;
stacked (n,)/(n, n) arrays mixed with [B] scalars made 90 kernels of five
shapes before it. A step's cost is then the elementwise ops those loops
execute per sample (``jgsmc.hlo.loop_body_ops``): XLA:CPU copies every cheap
op into each loop that consumes it, and the fusion fences
(``jgsmc.fastmath.fence``) that stop it add loops. So both are bounded: the
ops (11 039 for GSMC, 6 468 for the passive arm before the fences) and the
kernels (99 and 66 before). This counts them in the optimised HLO of the
scan's loop body (no timing) and fails if a change brings the copies or the
mixed shapes back, or multiplies the kernels.
"""

import jax
import jax.numpy as jnp
import pytest

import jgsmc as J
from jgsmc.hlo import loop_body_kernels, loop_body_ops, while_body_ops

# Measured (B = 64, float64, CPU): GSMC 150 kernels and 4 530 ops per step,
# the passive arm 101 and 3 351.
CEILING = {"gsmc": 160, "passive": 110}
OPS_CEILING = {"gsmc": 4700, "passive": 3500}


def compiled_step(law, gains, batch=64) -> str:
    scn = J.paper_scenario()
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), scn)
    sim = J.Sim(1e-3, 100, save=J.SaveAt(None))

    def run(s):
        return jax.vmap(lambda x: J.rollout(J.TWO_LINK, law, gains, x, sim).metrics)(s)

    return jax.jit(run).lower(batched).compile().as_text()


@pytest.mark.slow
def test_an_rk4_step_of_batched_gsmc_stays_under_its_ceilings():
    hlo = compiled_step(J.GSMC(), J.paper_gsmc_gains())
    kernels, ops = loop_body_kernels(hlo), loop_body_ops(hlo)
    assert sum(kernels.values()) <= CEILING["gsmc"], kernels.most_common(10)
    assert sum(ops.values()) <= OPS_CEILING["gsmc"], ops.most_common(10)
    # One shape: every float kernel loops over the sample axis alone (no (n,) or
    # (n, n) stacks; the step counter and the divergence step are integers).
    shapes = {shape for (_, shape) in kernels if shape.startswith(("f64[", "f32["))}
    assert shapes == {"f64[64]"}, shapes


@pytest.mark.slow
def test_the_arm_and_metrics_alone_stay_under_theirs():
    hlo = compiled_step(J.controllers.Passive(), ())
    kernels, ops = loop_body_kernels(hlo), loop_body_ops(hlo)
    assert sum(kernels.values()) <= CEILING["passive"], kernels.most_common(10)
    assert sum(ops.values()) <= OPS_CEILING["passive"], ops.most_common(10)


@pytest.mark.slow
def test_each_loop_bodys_ops_are_counted_and_the_first_is_the_step():
    hlo = compiled_step(J.controllers.Passive(), ())
    every, batched = while_body_ops(hlo), loop_body_ops(hlo)
    assert len(every) == 1  # one loop: the steps
    # The same ops, plus those of the scalar kernels (the step counter's) that
    # loop_body_ops leaves out.
    assert all(every[0][op] >= n for op, n in batched.items())
    assert 0 < sum(every[0].values()) - sum(batched.values()) < 50

    def twice(x):
        def body(c, _):
            return jnp.sin(c) * c + 1.0, None

        return jax.lax.scan(body, x, None, length=5)[0]

    two = while_body_ops(jax.jit(twice).lower(jnp.ones(8)).compile().as_text())
    assert len(two) == 1 and two[0]["multiply"] >= 1 and two[0]["add"] >= 1


@pytest.fixture(scope="module")
def gsmc_loss_census():
    """The ops per loop body of a 16-arm GSMC loss (50 steps, a checkpoint per
    step) and of its reverse-mode gradient: (the loss's loop, the gradient's
    loops)."""
    scn = jax.tree.map(lambda a: jnp.broadcast_to(a, (16,) + a.shape), J.paper_scenario())
    sim = J.Sim(1e-3, 50, save=J.SaveAt(None), checkpoint=J.Checkpoint(1))

    def loss(gains):
        one = lambda x: J.rollout(J.TWO_LINK, J.GSMC(), gains, x, sim).metrics.ise.sum()  # noqa: E731
        return jax.vmap(one)(scn).mean()

    gains = J.paper_gsmc_gains()
    forward = while_body_ops(jax.jit(loss).lower(gains).compile().as_text())[0]
    grad_loops = while_body_ops(jax.jit(jax.grad(loss)).lower(gains).compile().as_text())
    return forward, grad_loops


@pytest.mark.slow
def test_the_gradients_forward_loop_does_no_more_work_than_the_rollout(gsmc_loss_census):
    # Reverse mode with a checkpoint per step: its forward loop should run the
    # rollout's step and store the carry. A constant that JAX hoists out of the
    # loop once per use (sincos's nan, before it came from x) made XLA evaluate
    # each sin/cos apart there: 1.55 x the rollout's ops.
    forward, grad_loops = gsmc_loss_census
    assert len(grad_loops) == 2  # the forward loop, then the backward sweep
    assert sum(grad_loops[0].values()) <= 1.1 * sum(forward.values()), grad_loops[0].most_common(5)


@pytest.mark.slow
def test_the_gradients_backward_sweep_does_at_most_1_7_times_the_rollouts_work(gsmc_loss_census):
    # Each RK4 stage's state and GSMC's sigma feed several loops; their
    # cotangents are sums that XLA copied into every loop that read them
    # (1.91 x the rollout's ops per step in the sweep, recomputation included)
    # until rollout and the law fenced them (jgsmc.fastmath.fence_tangents): 1.53 x.
    forward, grad_loops = gsmc_loss_census
    sweep = sum(grad_loops[1].values())
    assert sweep <= 1.7 * sum(forward.values()), (sweep, sum(forward.values()))
