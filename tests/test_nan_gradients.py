"""Where tuning's NaN gradients from finite losses come from, and what guards them.

The rejected steps of configs/tune.toml (steps 5, 7, 8: NaN; step 9: |g| = 3e29)
are not a bad derivative rule: on one training arm the boundary layer's loop
rate x dt passes RK4's stability limit (2.785), the discrete closed loop's
sensitivity then grows by ~1e86 every 0.5 s and overflows float64 while the
state itself stays bounded. The stability-margin penalty
(``tuning.loss.margin_penalty``) is what keeps the search out of that region;
the operations whose derivative is undefined at a point (sqrt at 0, the 2 x 2
eigenvalue at a repeated one) are written so that it is finite there.

With the margin, a run of ``jgsmc tune configs/tune.toml`` (480 L-BFGS steps, then
with remat = true and 2 GiB kept) still reached that region late: a quasi-Newton
step from the nearly flat optimum (theta moved by up to 11, gains by e^11) landed
past RK4's limit. Its NaN gradients at a finite loss (steps 294 and 301) are the
same overflow: the gradient of 1e-250 x the loss is finite there, and 1e250 times
it is past the largest float64. Its step 351 had a finite gradient (entries up to
4.9e199) whose plain norm overflowed; the guard reads it as exploding
(``tuning.guard.log_norm``).
"""

import tomllib
from functools import partial
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import looped_stages_text

import jgsmc as J
from jgsmc.integrators import REAL_AXIS_LIMIT
from jgsmc.linalg import max_eigenvalue_sym, safe_sqrt
from tuning.guard import log_norm
from tuning.loss import LossSpec, margin_penalty, start_rates, tracking_term
from tuning.optimize import Batches, LoopSpec, OptimSpec, make_optimizer, tune

ROOT = Path(__file__).resolve().parents[1]

# Step 5's theta of `jgsmc tune configs/tune.toml` (gamma, kappa, l, rho, zeta-logit),
# recorded from the run whose gradient was NaN at a finite loss of 0.0129.
THETA_5 = [1.3598115157093615, 2.45565824369181, 1.359811515709363, 2.4556582436918095,
           2.523917790178692, 3.126719232846765, 5.481829168895653, 3.115104833298678,
           -0.5553629869519905]  # fmt: skip

# Steps 294 and 351 of that run of `jgsmc tune configs/tune.toml`: theta at step 294
# (loss 133.5, NaN gradient) and the gradient at step 351 (loss 3.36e9, l[1] = e^17.5:
# every entry finite, the largest 4.9e199).
THETA_294 = [-0.7103719586702861, -5.777685358444513, 4.3418780346215975, -5.7776853584464725,
             6.360083581323945, 5.747076104671452, 8.14244554473447, -0.5470710906465199,
             -1.0229661759204405]  # fmt: skip
GRAD_351 = [-6.418890837072611e197, 7.182274659999118e195, -2.864416694712872e198,
            7.182286406096331e195, -1.1133624676207027e195, 1.1165990277339623e195,
            3.8448551376575546e195, 4.878221030899292e199, -1090.4386840378966]  # fmt: skip


@pytest.mark.slow
def test_sqrt_and_eigenvalue_have_finite_derivatives_where_undefined():
    assert float(jax.grad(safe_sqrt)(0.0)) == 0.0
    assert float(jax.grad(safe_sqrt)(4.0)) == pytest.approx(0.25)

    def top(a):  # a repeated eigenvalue at a = 1
        return max_eigenvalue_sym(jnp.array([[a, 0.0], [0.0, 1.0]]))

    assert np.isfinite(float(jax.grad(top)(1.0)))
    assert float(jax.grad(top)(2.0)) == pytest.approx(1.0)


def test_tracking_term_gradient_is_finite_at_zero_error():
    class M:  # the one field tracking_term reads
        def __init__(self, r):
            self.rms_window = r

    def f(r):
        return tracking_term(M(r), LossSpec(), 1.0)

    g = jax.grad(f)(jnp.zeros(2))
    assert np.all(np.isfinite(np.asarray(g)))
    assert float(jax.grad(f)(jnp.array([3.0, 4.0]))[0]) == pytest.approx(3.0 / 5.0 / np.sqrt(2))


@pytest.mark.slow
def test_the_nan_steps_of_tune_toml_lie_past_rk4s_limit_and_the_margin_sees_it():
    from jgsmc import config as C
    from jgsmc.config.load import builtin_config_path
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.problem import datasets

    cfg = C.load_config(builtin_config_path("tune.toml"))
    C.apply_precision(cfg)
    settings = parse_tuning(cfg)
    problem = build_problem(cfg, settings)
    train = datasets(problem, settings.data)[0](0)
    gains = problem.gm.unravel(jnp.asarray(problem.gm.base))  # the start
    theta = jnp.asarray(THETA_5)
    from tuning.params import constrain

    dt = settings.dt
    rates = jax.jit(partial(start_rates, problem.task))  # one program, not op by op
    start = np.asarray(rates(gains, train)) * dt
    at_5 = np.asarray(rates(constrain(problem.gm, theta), train)) * dt
    # From the start every loop is inside RK4's limit; at step 5 the boundary layer
    # of arm 6 (the one whose gradient was NaN) is far past it.
    assert start.max() < REAL_AXIS_LIMIT["rk4"]
    assert at_5[6, -1] == pytest.approx(3.66, abs=0.01) and at_5[6, -1] > REAL_AXIS_LIMIT["rk4"]
    penalty = np.asarray(margin_penalty(at_5 / dt, dt, 0.5))
    assert penalty[6] > 1.0 and np.asarray(margin_penalty(start / dt, dt, 0.5)).max() == 0.0


@pytest.mark.slow
def test_tune_toml_as_shipped_tunes_without_a_rejected_step_when_shortened():
    """configs/tune.toml as shipped (margin, risk, L-BFGS), over 50 steps of dt and 2
    arms for 4 steps, RK4's stages looped (the same method, compiled faster): no step
    rejected. configs/tune-4link.toml's gradient takes minutes to compile, so its full
    runs' rejections are counted by ``jgsmc compare`` instead (compare.json's
    gradient.rejected, quoted in docs/tuning.md)."""
    from jgsmc import config as C
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.problem import solve

    path = ROOT / "configs" / "tune.toml"
    cfg = C.config_from_dict(tomllib.loads(looped_stages_text(path.read_text())), path)
    C.apply_precision(cfg)
    settings = parse_tuning(cfg)
    dt = settings.dt
    short = settings._replace(
        horizon=50 * dt,
        steps=50,
        loss=settings.loss._replace(t_window=25 * dt),
        loop=settings.loop._replace(steps=4, test_every=100),
        data=settings.data._replace(train_batch=2, test_batch=2, validation_batch=2),
    )
    problem = build_problem(cfg, short)
    result = solve(problem, short)
    assert [h["accepted"] for h in result.history] == [True] * 4, result.history
    assert np.isfinite(result.best_loss)


@pytest.mark.slow
def test_a_finite_gradient_whose_squares_overflow_is_exploding_not_non_finite():
    """Step 351's gradient: its plain norm (sum of squares) is inf, so the guard used
    to call it non-finite. Its norm is 4.9e199, a spike over the running norm."""
    import optax

    g = jnp.asarray(GRAD_351)
    assert np.all(np.isfinite(g)) and np.isinf(float(optax.tree.norm(g)))
    true = 1e199 * np.linalg.norm(np.asarray(GRAD_351) / 1e199)
    assert float(log_norm(g)) == pytest.approx(np.log(true), rel=1e-15)
    assert float(log_norm(jnp.array([3.0, 4.0]))) == np.log(5.0 + np.finfo(float).tiny)
    assert np.isinf(float(log_norm(jnp.array([np.inf, 1.0]))))
    assert np.isnan(float(log_norm(jnp.array([np.nan, 1.0]))))

    class Aux:
        diverged = 0

    calls = []

    def value_and_grad(theta, scenarios, lam):  # a calm first step, then step 351's
        calls.append(theta)
        if len(calls) == 1:
            return jnp.asarray(0.0076), jnp.full(9, 1e-3), Aux()
        return jnp.asarray(3360636688.8405294), g, Aux()

    said = []
    r = tune(
        value_and_grad,
        None,
        jnp.zeros(9),
        make_optimizer(OptimSpec(optimizer="lbfgs", learning_rate=1.0), 2),
        LoopSpec(steps=2),
        Batches(lambda k: None),
        log=said.append,
    )
    assert [h["accepted"] for h in r.history] == [True, False]
    assert r.history[1]["grad_norm"] == pytest.approx(true, rel=1e-12)
    assert len(said) == 1 and said[0].startswith("step 1: exploding gradient, |g| = 4.89e+199")


@pytest.mark.slow
def test_the_nan_gradient_of_step_294_is_float64_overflow_not_an_undefined_derivative():
    """configs/tune.toml as shipped, its step-294 theta, training arm 6: the loss is
    finite and its gradient NaN; the gradient of 1e-250 x the loss is finite and 1e250
    times it is past the largest float64 (the true derivative is, too). A derivative
    rule undefined at a point (0 x inf) would stay NaN however small the seed."""
    from jgsmc import config as C
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.loss import make_loss
    from tuning.problem import datasets

    cfg = C.load_config(ROOT / "configs" / "tune.toml")
    C.apply_precision(cfg)
    settings = parse_tuning(cfg)
    problem = build_problem(cfg, settings)
    arm = jax.tree.map(lambda x: x[6:7], datasets(problem, settings.data)[0](0))
    # A checkpoint per step and RK4's stages looped: the same gradient
    # (tests/test_rollout.py), compiled in a fraction of the time.
    task = problem.task._replace(sim=problem.task.sim._replace(solver=J.Solver("rk4-loop")))
    loss = make_loss(task, problem.gm, settings.loss, checkpoint=J.Checkpoint(1))
    lam = settings.loss.effort_weight
    vg = jax.jit(jax.value_and_grad(lambda th, c: c * loss(th, arm, lam)[0]))
    theta = jnp.asarray(THETA_294)
    value, grad = vg(theta, 1.0)
    _, scaled = vg(theta, 1e-250)
    assert np.isfinite(float(value)) and np.isnan(np.asarray(grad)).any()
    scaled = np.asarray(scaled)
    assert np.all(np.isfinite(scaled))
    assert np.abs(scaled).max() > np.finfo(float).max / 1e250
