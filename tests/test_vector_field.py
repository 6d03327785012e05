"""jgsmc.closed_loop under diffrax: Tsit5 at tight tolerances against jgsmc's RK4."""

from __future__ import annotations

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import jgsmc as J

T_END = 2.0


def _rk4_at_t_end(dt: float):
    sim = J.Sim(dt=dt, steps=round(T_END / dt), save=J.SaveAt(None))
    final = J.rollout(J.TWO_LINK, J.GSMC(), J.paper_gsmc_gains(), J.paper_scenario(), sim).final
    return np.concatenate([np.asarray(final.q), np.asarray(final.dq)])


@pytest.mark.slow
def test_diffrax_tsit5_agrees_with_rk4_on_the_paper_loop():
    scn, law, gains = J.paper_scenario(), J.GSMC(), J.paper_gsmc_gains()
    f = J.closed_loop(J.TWO_LINK, law, gains, scn)
    y0 = J.initial_loop_state(J.TWO_LINK, law, gains, scn)
    sol = jax.jit(
        lambda y: diffrax.diffeqsolve(
            diffrax.ODETerm(f),
            diffrax.Tsit5(),
            t0=0.0,
            t1=T_END,
            dt0=1e-4,
            y0=y,
            stepsize_controller=diffrax.PIDController(rtol=1e-12, atol=1e-12),
            max_steps=200_000,
        )
    )(y0)
    tsit5 = np.concatenate([np.asarray(sol.ys.q[-1]), np.asarray(sol.ys.dq[-1])])
    coarse, fine = _rk4_at_t_end(1e-3), _rk4_at_t_end(5e-4)
    # RK4 is 4th order: fine's error is (coarse - fine) / (2**4 - 1) to leading order
    # (Richardson). Tsit5 at 1e-12 is far inside it, so fine must be within that
    # error of Tsit5 (a factor 2 for the next order), and coarse 16 times further.
    rk4_error = np.abs(coarse - fine) / 15
    assert np.max(rk4_error) > 1e-11  # the bound below is RK4's, not Tsit5's
    np.testing.assert_array_less(np.abs(fine - tsit5), 2 * rk4_error + 1e-11)
    assert np.max(np.abs(coarse - tsit5)) > 4 * np.max(np.abs(fine - tsit5))


@pytest.mark.slow
def test_closed_loop_is_the_rollouts_field():
    # One RK4 step with the public field is the rollout's first step.
    scn, law, gains, dt = J.paper_scenario(), J.GSMC(), J.paper_gsmc_gains(), 1e-3
    f = J.closed_loop(J.TWO_LINK, law, gains, scn)
    y = J.initial_loop_state(J.TWO_LINK, law, gains, scn)

    def add(a, b, h):
        return jax.tree.map(lambda x, dx: x + h * dx, a, b)

    k1 = f(0.0, y, None)
    k2 = f(dt / 2, add(y, k1, dt / 2), None)
    k3 = f(dt / 2, add(y, k2, dt / 2), None)
    k4 = f(dt, add(y, k3, dt), None)
    step = jax.tree.map(
        lambda x, a, b, c, d: x + dt / 6 * (a + 2 * b + 2 * c + d), y, k1, k2, k3, k4
    )
    sim = J.Sim(dt=dt, steps=1, save=J.SaveAt(None))
    final = J.rollout(J.TWO_LINK, law, gains, scn, sim).final
    for a, b in ((step.q, final.q), (step.dq, final.dq), (step.ctrl, final.ctrl)):
        for x, z in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_allclose(np.asarray(x), np.asarray(z), rtol=0, atol=1e-14)
    assert float(jnp.max(jnp.abs(step.dq))) > 0
