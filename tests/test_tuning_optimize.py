"""tuning.optimize and tuning.guard: the optimiser and its loop (the loss falls,
NaN and spike rejection by the guard, the step limit, L-BFGS, resume from a
snapshot) on computed-torque PD, the cheapest law to compile."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from helpers import SAMPLE, Store, batch, pd_problem

from tuning.guard import GuardState, guard, limit_step
from tuning.optimize import (
    Batches,
    LoopSpec,
    OptimSpec,
    init_state,
    make_optimizer,
    make_step,
    training_batches,
    tune,
)
from tuning.params import unconstrain


@pytest.fixture(scope="module")
def pd():
    return pd_problem()


def run(vg, evaluate, theta0, batches, steps, optim=None, **args):
    """``tune`` with ``make_optimizer(optim)`` and a ``LoopSpec`` of ``steps``;
    args: LoopSpec's fields, then tune's keywords."""
    loop_args = {k: args.pop(k) for k in LoopSpec._fields if k in args}
    opt = make_optimizer(optim or OptimSpec(), steps)
    return tune(vg, evaluate, theta0, opt, LoopSpec(steps, **loop_args), batches, **args)


def resumed_after_stop(vg, evaluate, theta0, batches, steps, optim, at: int, **args):
    """(snapshot text, result): a run stopped by Ctrl-C at step ``at``, then resumed
    from its last snapshot."""

    def interrupt(rec):
        if rec["step"] == at:
            raise KeyboardInterrupt

    saved = Store()
    with pytest.raises(KeyboardInterrupt):
        run(
            vg,
            evaluate,
            theta0,
            batches,
            steps,
            optim,
            on_step=interrupt,
            on_snapshot=saved,
            **args,
        )
    resumed = run(vg, evaluate, theta0, batches, steps, optim, resume_from=saved.text, **args)
    return saved.text, resumed


@pytest.mark.slow
def test_loss_falls_on_a_small_problem(pd):
    gm, _, spec, vg, evaluate = pd
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    r = run(
        vg,
        evaluate,
        unconstrain(gm),
        Batches(train, test=batch(1)),
        8,
        OptimSpec(learning_rate=0.2),
        lam=spec.effort_weight,
    )
    assert r.tests[0]["step"] == 0 and r.tests[-1]["final"]
    assert r.best_loss < 0.8 * r.history[0]["loss"]
    assert r.tests[-1]["loss"] < 0.8 * r.tests[0]["loss"]  # and on held-out samples


@pytest.mark.slow
def test_lbfgs_loss_falls_and_resumes_to_the_same_point(pd):
    gm, _, spec, vg, evaluate = pd
    opts = OptimSpec(optimizer="lbfgs", learning_rate=1.0)
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    args = dict(lam=spec.effort_weight, snapshot_every=2)
    full = run(vg, evaluate, unconstrain(gm), Batches(train), 6, opts, **args)
    assert full.best_loss < 0.8 * full.history[0]["loss"]
    _, resumed = resumed_after_stop(
        vg, evaluate, unconstrain(gm), Batches(train), 6, opts, 3, **args
    )
    np.testing.assert_array_equal(resumed.state.theta, full.state.theta)


@pytest.mark.slow
def test_the_guard_rejects_a_non_finite_gradient_without_applying_it():
    opt = make_optimizer(OptimSpec(), 100)
    step = make_step(opt)
    s0 = init_state(opt, jnp.array([1.0, 2.0]))
    s1, ok1 = step(s0, 1.0, jnp.array([0.5, -0.5]))
    s2, ok2 = step(s1, jnp.nan, jnp.array([jnp.nan, 0.0]))
    assert bool(ok1) and not bool(ok2)
    g1, g2 = s1.opt_state, s2.opt_state
    assert isinstance(g2, GuardState)
    np.testing.assert_array_equal(g2.anchor, g1.anchor)
    np.testing.assert_array_equal(s2.theta, g1.anchor + 0.5 * g1.update)  # same step, halved
    for a, b in zip(jax.tree.leaves(g2.inner), jax.tree.leaves(g1.inner), strict=True):
        np.testing.assert_array_equal(a, b)  # the NaN never reached Adam's moments
    # An exploding (finite) gradient is rejected the same way, a calm one accepted.
    s3, ok3 = step(s2, 1.0, jnp.array([1e6, 0.0]))
    s4, ok4 = step(s2, 1.0, jnp.array([5.0, 0.0]))
    assert not bool(ok3) and bool(ok4) and float(s3.opt_state.scale) == 0.25


@pytest.mark.slow
def test_the_guard_and_the_limit_wrap_any_optax_optimiser():
    # optax's way: init, update(grads, state, params, value=loss), apply_updates.
    # SGD at learning rate 10: the update is -10 g; max_step = 0.5 scales it down
    # as a whole (the direction kept), and a smaller update passes unchanged.
    opt = guard(limit_step(optax.sgd(10.0), 0.5), backoff=0.5)
    theta = jnp.array([1.0, 2.0])
    state = opt.init(theta)
    updates, state = opt.update(jnp.array([0.4, -0.1]), state, theta, value=1.0)
    np.testing.assert_allclose(updates, [-0.5, 0.125], rtol=1e-14)
    theta = optax.apply_updates(theta, updates)
    np.testing.assert_allclose(theta, [0.5, 2.125], rtol=1e-14)
    limited = limit_step(optax.sgd(10.0), 0.5)
    small, _ = limited.update(jnp.array([0.01, -0.02]), limited.init(theta), theta)
    np.testing.assert_allclose(small, [-0.1, 0.2], rtol=1e-14)
    # Rejected: back to the anchor plus half the step, nothing else moved.
    updates, state = opt.update(jnp.array([jnp.inf, 0.0]), state, theta, value=1.0)
    np.testing.assert_array_equal(optax.apply_updates(theta, updates), [0.75, 2.0625])
    assert not bool(state.accepted) and float(state.scale) == 0.5


def test_the_histories_gradient_norm_compiles_nothing_and_does_not_overflow(caplog):
    # Computed inside the search's clock at every step: an eager jnp norm compiled
    # six XLA programs on the first step (docs/tuning.md's time to 0.1 % included it).
    from tuning.optimize import _norm

    g = {"a": jnp.array([3.0, 4.0]), "b": jnp.array([[12.0]])}
    big = jnp.array([3e30, 4e30], jnp.float32)  # its float32 squares overflow
    with caplog.at_level("WARNING"), jax.log_compiles():
        values = _norm(g), _norm(big), _norm(jnp.array([jnp.nan, 1.0]))
    assert not [r for r in caplog.records if "Compiling" in r.getMessage()]
    assert values[0] == 13.0 and values[1] == pytest.approx(5e30, rel=1e-7)
    assert np.isnan(values[2])


@pytest.mark.slow
def test_nan_in_a_rollout_is_reported_and_the_step_not_applied(pd):
    gm, _, spec, vg, evaluate = pd
    good = batch(0)
    absurd = good._replace(q0=good.q0.at[0, 0].set(jnp.nan))  # one impossible arm at step 3
    seen, messages = [], []

    def recording(theta, scn, lam):
        seen.append(np.asarray(theta))
        return vg(theta, scn, lam)

    r = run(
        recording,
        evaluate,
        unconstrain(gm),
        Batches(lambda k: absurd if k == 3 else good),
        6,
        OptimSpec(learning_rate=0.2),
        lam=spec.effort_weight,
        log=messages.append,
    )
    assert [h["accepted"] for h in r.history] == [True, True, True, False, True, True]
    assert len(messages) == 1 and "non-finite" in messages[0] and "rejected" in messages[0]
    assert all(np.all(np.isfinite(t)) for t in seen)
    # Step 4 retries step 2's update at half the size: nothing from step 3 was applied.
    np.testing.assert_allclose(seen[4], seen[2] + 0.5 * (seen[3] - seen[2]), rtol=0, atol=1e-14)
    assert r.history[3]["scale"] == 0.5 and r.history[4]["scale"] == pytest.approx(0.55)


@pytest.mark.slow
def test_resume_equals_uninterrupted(pd):
    gm, _, spec, vg, evaluate = pd
    opts = OptimSpec(learning_rate=0.2)
    train = training_batches(SAMPLE, jax.random.key(3), 2, fresh=True)
    batches = Batches(train, test=batch(1), fresh=True)
    args = dict(lam=spec.effort_weight, snapshot_every=2, test_every=2)
    full = run(vg, evaluate, unconstrain(gm), batches, 6, opts, **args)
    text, resumed = resumed_after_stop(vg, evaluate, unconstrain(gm), batches, 6, opts, 3, **args)
    assert json.loads(text)["step"] == 2  # the stopped run had a snapshot after step 2 only
    np.testing.assert_array_equal(resumed.best_theta, full.best_theta)
    np.testing.assert_array_equal(resumed.state.theta, full.state.theta)
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in full.history]
    assert [t["loss"] for t in resumed.tests] == [t["loss"] for t in full.tests]


@pytest.mark.slow
def test_resume_refuses_other_settings(pd):
    gm, _, spec, vg, evaluate = pd
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    saved, theta0, settings = Store(), unconstrain(gm), {"optimizer": "adam"}
    first = run(vg, evaluate, theta0, Batches(train), 1, on_snapshot=saved, settings=settings)
    with pytest.raises(ValueError, match="other optimiser settings"):
        run(vg, evaluate, theta0, Batches(train), 2, resume_from=saved.text, settings=settings)
    with pytest.raises(ValueError, match="other optimiser settings"):
        run(vg, evaluate, theta0, Batches(train), 1, resume_from=saved.text, settings={})
    again = run(vg, evaluate, theta0, Batches(train), 1, resume_from=saved.text, settings=settings)
    assert again.best_loss == first.best_loss and len(again.history) == len(first.history)


@pytest.mark.slow
def test_validation_picks_the_lowest_scored_check_and_resumes_to_it(pd):
    # Every test_every evaluations the best training point so far is scored on the
    # validation arms; the point returned is the lowest score's, and a resumed run
    # holds the same checks. Scored on a batch the loss is not trained on, the
    # pick must equal an independent evaluate() of each check's point.
    gm, _, spec, vg, evaluate = pd
    opts, theta0 = OptimSpec(learning_rate=0.2), unconstrain(gm)
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    args = dict(lam=spec.effort_weight, snapshot_every=2, test_every=3)
    full = run(vg, evaluate, theta0, Batches(train, validation=batch(2)), 7, opts, **args)
    assert [c["step"] for c in full.validations] == [3, 6, 7]  # and once at the end
    for c in full.validations:
        own = float(evaluate(jnp.asarray(c["theta"]), batch(2), spec.effort_weight)[0])
        assert c["loss"] == pytest.approx(own, rel=1e-12)
    scores = [c["loss"] for c in full.validations]
    best = full.validations[int(np.argmin(scores))]
    np.testing.assert_array_equal(full.best_theta, best["theta"])
    plain = run(vg, evaluate, theta0, Batches(train), 7, opts, **args)
    assert full.best_loss == plain.best_loss  # the training path is the same
    assert [c["train"] for c in full.validations] == sorted(
        [c["train"] for c in full.validations], reverse=True
    )  # each check's point is the best training point so far
    # The final test is of the point returned, not of the lowest training loss's.
    both = Batches(train, test=batch(1), validation=batch(2))
    tested = run(vg, evaluate, theta0, both, 7, opts, **args)
    final = float(evaluate(jnp.asarray(tested.best_theta), batch(1), spec.effort_weight)[0])
    assert tested.tests[-1]["final"] and tested.tests[-1]["loss"] == pytest.approx(final)
    checked = Batches(train, validation=batch(2))
    _, resumed = resumed_after_stop(vg, evaluate, theta0, checked, 7, opts, 4, **args)
    assert [c["loss"] for c in resumed.validations] == scores
    np.testing.assert_array_equal(resumed.best_theta, full.best_theta)


def test_best_check_skips_nan_and_takes_the_first_of_equals():
    from tuning.optimize import best_check

    checks = [{"loss": 2.0, "step": 1}, {"loss": np.nan, "step": 2}, {"loss": 1.0, "step": 3}]
    checks.append({"loss": 1.0, "step": 4})
    assert best_check(checks)["step"] == 3
    assert best_check([{"loss": np.nan, "step": 1}]) is None and best_check([]) is None


@pytest.mark.slow
def test_fresh_samples_pick_on_the_validation_arms_and_still_test_the_test_set(pd):
    # With a fresh draw per step each tested point is scored on the validation arms
    # (not on the test set, which stays held out); the final test is of the point
    # returned.
    gm, _, spec, vg, evaluate = pd
    opts = OptimSpec(learning_rate=0.2)
    train = training_batches(SAMPLE, jax.random.key(3), 2, fresh=True)
    lam, test, valid = spec.effort_weight, batch(1), batch(2)
    batches = Batches(train, test=test, validation=valid, fresh=True)
    r = run(vg, evaluate, unconstrain(gm), batches, 6, opts, test_every=2, lam=lam)
    assert [t["step"] for t in r.tests] == [0, 2, 4, 6] and r.tests[-1]["final"]
    assert not r.validations  # no fixed-sample checks
    own = float(evaluate(jnp.asarray(r.best_theta), valid, lam)[0])
    assert r.best_loss == pytest.approx(own, rel=1e-12)  # the best point's validation loss
    assert r.tests[-1]["loss"] == pytest.approx(
        float(evaluate(jnp.asarray(r.best_theta), test, lam)[0]), rel=1e-12
    )


@pytest.mark.slow
def test_a_converged_run_rejects_no_gradient_at_rounding_level():
    # Issue #36: once the loss has converged (1e-3 here) its gradient is noise,
    # 1.8e-15 one step and 3e-12 the next: no explosion, none rejected. A real
    # spike (|g| = 1 after a running 1e-4, far above sqrt(eps) |loss|) still is.
    noise = [1e-4, 1e-9] + [2e-15, 1.8e-15] * 15 + [3e-12, 1e-15, 4e-12, 2e-15]

    def value_and_grad(theta, batch, lam):
        g = noise[min(batch, len(noise) - 1)]
        return jnp.asarray(1e-3), jnp.full_like(theta, g / np.sqrt(theta.size)), None

    spec = OptimSpec(learning_rate=1e-3, spike=1e3)
    r = run(value_and_grad, None, jnp.zeros(2), Batches(lambda k: k), len(noise), spec)
    assert [rec["accepted"] for rec in r.history] == [True] * len(noise)
    assert float(r.state.opt_state.scale) == 1.0
    opt = make_optimizer(spec, len(noise))
    s = init_state(opt, jnp.zeros(2))
    s, _ = make_step(opt)(s, 1e-3, jnp.array([1e-4, 0.0]))
    s, ok = make_step(opt)(s, 1e-3, jnp.array([1.0, 0.0]))
    assert not bool(ok)
