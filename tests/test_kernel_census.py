"""The fused kernels XLA makes of one RK4 step of a batched rollout: a ceiling.

The per-scalar hot path (``jgsmc.jointvec``) exists so that an RK4 step of
``vmap(rollout)`` compiles to few loops over the sample axis, all of one shape;
stacked (n,)/(n, n) arrays mixed with [B] scalars made 90 kernels of five
shapes before it. This counts the kernels of the scan's loop body in the
optimised HLO (no timing) and fails if a change brings the mixed shapes back
or multiplies the kernels.
"""

import jax
import jax.numpy as jnp

import jgsmc as J
from jgsmc.hlo import loop_body_kernels

CEILING = {"gsmc": 100, "passive": 70}  # measured: 99 and 66 (B = 64, float64, CPU)


def census(law, gains, batch=64):
    scn = J.paper_scenario()
    batched = jax.tree.map(lambda a: jnp.broadcast_to(a, (batch,) + a.shape), scn)
    sim = J.Sim(1e-3, 100, save=J.SaveAt(None))

    def run(s):
        return jax.vmap(lambda x: J.rollout(J.TWO_LINK, law, gains, x, sim).metrics)(s)

    return loop_body_kernels(jax.jit(run).lower(batched).compile().as_text())


def test_an_rk4_step_of_batched_gsmc_stays_under_its_kernel_ceiling():
    kernels = census(J.GSMC(), J.paper_gsmc_gains())
    assert sum(kernels.values()) <= CEILING["gsmc"], kernels.most_common(10)
    # One shape: every float kernel loops over the sample axis alone (no (n,) or
    # (n, n) stacks; the step counter and the divergence step are integers).
    shapes = {shape for (_, shape) in kernels if shape.startswith(("f64[", "f32["))}
    assert shapes == {"f64[64]"}, shapes


def test_the_arm_and_metrics_alone_stay_under_theirs():
    kernels = census(J.controllers.Passive(), ())
    assert sum(kernels.values()) <= CEILING["passive"], kernels.most_common(10)
