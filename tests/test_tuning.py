"""Gain tuning: the parameter map, gradients against finite differences, the guarded
optimiser (NaN rejection, resume), the baselines, the Pareto sweep and ``jgsmc tune``.

Short horizons (0.2 s) and batches of 2-3 keep it fast; the cost is compilation,
so the jitted functions are built once per module and shared.
"""

import json
import math
import tomllib
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

import jgsmc as J
from jgsmc.app import config as C
from jgsmc.app.cli import main as jgsmc_main
from jgsmc.app.distributions import parse_distributions
from jgsmc.app.errors import ConfigError
from jgsmc.app.tuning import parse_tuning
from jgsmc.checkpoint import kept_steps
from jgsmc.checkpoint import residual_bytes as checkpoint_residual_bytes
from tuning import baselines
from tuning.loss import (
    LossSpec,
    Task,
    cvar,
    make_loss,
    margin_penalty,
    planned_checkpoint,
    remat_segment,
    smooth_max,
    start_rates,
)
from tuning.optimize import (
    OptimSpec,
    advance,
    init_state,
    make_gradient,
    make_optimizer,
    training_batches,
    tune,
)
from tuning.params import constrain, gain_map, unconstrain
from tuning.pareto import sweep_sequential, sweep_vmap

ROOT = Path(__file__).resolve().parents[1]


def residual_bytes(task, gm, spec, theta, scenarios, lam):
    """Bytes per step the loss's reverse mode stores (``jgsmc.checkpoint``)."""

    def loss_of_sim(s):
        return lambda *a: make_loss(task._replace(sim=s), gm, spec)(*a)[0]

    return checkpoint_residual_bytes(loss_of_sim, task.sim, theta, scenarios, lam)


class Store:
    """What ``tune``'s on_checkpoint callback was last given (a run folder's file)."""

    def __init__(self):
        self.text = None

    def __call__(self, text):
        self.text = text


DT, STEPS = 0.004, 50  # 0.2 s
SAMPLER = parse_distributions(
    {
        "mass_offset": {"dist": "uniform", "low": -0.2, "high": 0.2},
        "dist_phase": {"dist": "uniform", "low": -3.0, "high": 3.0},
    },
    J.paper_scenario(),
)
SAMPLE = jax.jit(SAMPLER.sample, static_argnums=1)


def batch(seed, n=2):
    return SAMPLE(jax.random.key(seed), n)


# ---------------------------------------------------------------------------
# Parameter map


LAW_GAINS = [
    J.paper_gsmc_gains(),
    J.paper_smc_gains(),
    J.paper_robust_gains(),
    J.default_pd_gains(),
]


@pytest.mark.parametrize("transform", ["log", "softplus"])
@pytest.mark.parametrize("gains", LAW_GAINS, ids=lambda g: type(g).__name__)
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


def test_constrained_gains_respect_bounds_for_any_theta():
    gm = gain_map(J.paper_gsmc_gains(), bounds={"zeta": (0.1, 2.0), "rho[1]": (1.0, 50.0)})
    for theta in (np.full(gm.size, -40.0), np.full(gm.size, 40.0)):
        g = constrain(gm, theta)
        assert 0.1 <= float(g.zeta) <= 2.0 and 1.0 <= float(g.rho[1]) <= 50.0
        assert np.all(np.asarray(g.l) >= 0) and np.all(np.isfinite(np.asarray(g.rho)))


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


# ---------------------------------------------------------------------------
# Risk measures


def test_cvar_and_smooth_max_bracket_mean_and_max():
    x = jnp.array([1.0, 2.0, 3.0, 10.0])
    assert float(cvar(x, 0.75)) == pytest.approx(10.0)  # the worst quarter
    assert float(cvar(x, 0.5)) == pytest.approx(6.5)
    assert float(cvar(x, 0.0)) == pytest.approx(4.0)  # the mean
    assert float(cvar(x, 0.625)) == pytest.approx((10.0 + 0.5 * 3.0) / 1.5)  # fractional sample
    assert 4.0 < float(smooth_max(x, 1.0)) < 10.0
    assert float(smooth_max(x, 1e-3)) == pytest.approx(10.0 - 1e-3 * math.log(4), abs=1e-6)
    assert float(smooth_max(x, 1e4)) == pytest.approx(4.0, rel=1e-3)


# ---------------------------------------------------------------------------
# Gradients against central finite differences (GSMC, float64)


@pytest.fixture(scope="module")
def gsmc_problem():
    gm = gain_map(J.paper_gsmc_gains(), bounds={"zeta": (0.05, 5.0)})
    sim = Task(J.TWO_LINK, J.GSMC(), J.Sim(DT, STEPS))
    # margin 0.1 at 4 ms: the boundary layer's loop (about 160/s here) is over it, so
    # the margin penalty is active and its gradient checked too.
    spec = LossSpec(
        effort="uk",
        effort_weight=1e-2,
        risk="smoothmax",
        temperature=0.5,
        margin_weight=1e-2,
        margin=0.1,
    )
    return gm, sim, spec, batch(7, 3)


@pytest.mark.parametrize("mode", ["reverse", "forward"])
def test_gradient_matches_central_differences(gsmc_problem, mode):
    gm, sim, spec, scn = gsmc_problem
    vg = make_gradient(sim, gm, spec, mode)
    theta = jnp.asarray(unconstrain(gm)) + 0.05  # off the round starting values
    lam = jnp.asarray(spec.effort_weight)
    value, grad, _ = vg(theta, scn, lam)
    h = 1e-5
    fd = np.zeros(gm.size)
    for i in range(gm.size):
        e = jnp.zeros(gm.size).at[i].set(h)
        fd[i] = (float(vg(theta + e, scn, lam)[0]) - float(vg(theta - e, scn, lam)[0])) / (2 * h)
    rel = np.linalg.norm(np.asarray(grad) - fd) / np.linalg.norm(fd)
    assert np.isfinite(float(value)) and rel < 1e-5, (rel, np.asarray(grad), fd)
    per_entry = np.abs(np.asarray(grad) - fd) / np.maximum(np.abs(fd), 1e-3 * np.abs(fd).max())
    assert per_entry.max() < 1e-5


# ---------------------------------------------------------------------------
# The optimiser loop (computed-torque PD: the cheapest law to compile)


@pytest.fixture(scope="module")
def pd_problem():
    gm = gain_map(J.default_pd_gains())
    sim = Task(J.TWO_LINK, J.ComputedTorquePD(), J.Sim(DT, STEPS))
    spec = LossSpec(effort_weight=1e-4)
    vg = make_gradient(sim, gm, spec, "reverse")
    evaluate = jax.jit(make_loss(sim, gm, spec))
    return gm, sim, spec, vg, evaluate


def test_memory_budget_keeps_the_final_steps_that_fit(pd_problem):
    gm, sim, spec, vg, _ = pd_problem
    theta, lam = jnp.asarray(unconstrain(gm)) + 0.1, jnp.asarray(1e-4)
    two, four = batch(0, 2), batch(0, 4)
    per2 = residual_bytes(sim, gm, spec, theta, two, lam)
    per4 = residual_bytes(sim, gm, spec, theta, four, lam)
    # Per step and linear in the batch: what the vjp stores does not depend on the horizon.
    assert per2 > 0 and per4 / per2 == pytest.approx(2.0, rel=0.02)
    segment = remat_segment(True, sim.sim.steps)
    assert (
        kept_steps(per4 * 23.5, per4, sim.sim.steps, segment) == 20
    )  # 23 steps fit, 5 per segment
    assert kept_steps(1e12, per4, sim.sim.steps, segment) == sim.sim.steps
    assert kept_steps(0.0, per4, sim.sim.steps, segment) == 0
    assert kept_steps(per4 * 23.5, per4, sim.sim.steps, segment, multiple=4) == 20  # lcm(5, 4)
    # What make_loss(..., memory=) plans for this batch: the same count; none without a budget.
    assert planned_checkpoint(sim, gm, spec, True, per4 * 23.5, theta, four, lam).keep_last == 20
    assert planned_checkpoint(sim, gm, spec, True, None, theta, four, lam).keep_last == 0
    assert planned_checkpoint(sim, gm, spec, False, 1e12, theta, four, lam).keep_last == 0


def test_memory_budget_keeps_intermediates_not_the_result(pd_problem):
    # (Part of the steps kept: tests/test_rollout.py's keep_last tests.)
    gm, sim, spec, vg, _ = pd_problem
    theta, scn, lam = jnp.asarray(unconstrain(gm)) + 0.1, batch(0, 4), jnp.asarray(1e-4)
    per = residual_bytes(sim, gm, spec, theta, scn, lam)
    kept = make_gradient(sim, gm, spec, "reverse", True, 1e12)  # all 50 steps fit: remat=False

    def temp(fn):
        return fn.lower(theta, scn, lam).compile().memory_analysis().temp_size_in_bytes

    # XLA's plan grows by about the estimate; the value and gradient do not change.
    grown = temp(kept) - temp(vg)
    assert 0.5 * per * sim.sim.steps <= grown <= 1.2 * per * sim.sim.steps
    (value, grad, _), (value_k, grad_k, _) = vg(theta, scn, lam), kept(theta, scn, lam)
    assert float(value_k) == pytest.approx(float(value), rel=1e-14)
    np.testing.assert_allclose(np.asarray(grad_k), np.asarray(grad), rtol=1e-11, atol=0)


def test_remat_setting_is_read_and_checked(tmp_path):
    settings = parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": False})))
    assert settings.optim.remat is False and settings.optim.mode == "forward"  # the others kept
    with pytest.raises(ConfigError, match="tuning.optimizer.remat"):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": "no"})))
    with pytest.raises(ConfigError, match="tuning.optimizer.remat_memory"):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat_memory": -1.0})))
    assert (
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": 10}))).optim.remat
        == 10
    )
    # 0.2 s at 4 ms is 50 steps: 7 does not divide them, and the fix names one that does.
    with pytest.raises(
        ConfigError, match=r"remat: 7 is not a divisor of the 50 steps; use e.g. remat = 5"
    ):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": 7})))


@pytest.mark.parametrize("steps, segment", [(2500, 50), (10000, 100), (50, 5), (97, 1), (1, 1)])
def test_remat_true_picks_the_divisor_nearest_sqrt_steps(steps, segment):
    assert remat_segment(True, steps) == segment
    assert remat_segment(False, steps) == 0 and remat_segment(4, steps) == 4


def test_remat_segments_hold_whole_sigma_sampling_periods(tmp_path):
    assert remat_segment(True, 2500, 20) == 100  # 50 is nearer sqrt(2500) but not a multiple
    loss = {"sigma_weight": 1.0, "sigma_every": 10}
    msg = (
        r"remat: 25 is not a divisor of the 50 steps and a multiple of sigma_every = 10; "
        r"use e\.g\. remat = 10"
    )
    with pytest.raises(ConfigError, match=msg):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": 25}, loss=loss)))


def test_loss_falls_on_a_small_problem(pd_problem):
    gm, _, spec, vg, evaluate = pd_problem
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    r = tune(
        vg,
        evaluate,
        unconstrain(gm),
        OptimSpec(steps=8, learning_rate=0.2),
        train=train,
        test=batch(1),
        lam=spec.effort_weight,
    )
    assert r.tests[0]["step"] == 0 and r.tests[-1]["final"]
    assert r.best_loss < 0.8 * r.history[0]["loss"]
    assert r.tests[-1]["loss"] < 0.8 * r.tests[0]["loss"]  # and on held-out samples


def test_lbfgs_loss_falls_and_resumes_to_the_same_point(pd_problem, tmp_path):
    gm, _, spec, vg, evaluate = pd_problem
    opts = OptimSpec(optimizer="lbfgs", learning_rate=1.0, steps=6, checkpoint_every=2)
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    args = dict(train=train, lam=spec.effort_weight)
    full = tune(vg, evaluate, unconstrain(gm), opts, **args)
    assert full.best_loss < 0.8 * full.history[0]["loss"]

    def interrupt(rec):
        if rec["step"] == 3:
            raise KeyboardInterrupt

    saved = Store()
    with pytest.raises(KeyboardInterrupt):
        tune(vg, evaluate, unconstrain(gm), opts, on_step=interrupt, on_checkpoint=saved, **args)
    resumed = tune(vg, evaluate, unconstrain(gm), opts, resume_from=saved.text, **args)
    np.testing.assert_array_equal(resumed.state.theta, full.state.theta)


def test_advance_rejects_a_non_finite_gradient_without_applying_it():
    opt = make_optimizer(OptimSpec())
    s0 = init_state(opt, jnp.array([1.0, 2.0]))
    s1, ok1 = advance(opt, s0, 1.0, jnp.array([0.5, -0.5]), 0.5)
    s2, ok2 = advance(opt, s1, jnp.nan, jnp.array([jnp.nan, 0.0]), 0.5)
    assert bool(ok1) and not bool(ok2)
    np.testing.assert_array_equal(s2.anchor, s1.anchor)
    np.testing.assert_array_equal(s2.theta, s1.anchor + 0.5 * s1.update)  # same step, halved
    for a, b in zip(jax.tree.leaves(s2.opt_state), jax.tree.leaves(s1.opt_state), strict=True):
        np.testing.assert_array_equal(a, b)  # the NaN never reached Adam's moments
    # An exploding (finite) gradient is rejected the same way, a calm one accepted.
    s3, ok3 = advance(opt, s2, 1.0, jnp.array([1e6, 0.0]), 0.5, spike=1e3)
    s4, ok4 = advance(opt, s2, 1.0, jnp.array([5.0, 0.0]), 0.5, spike=1e3)
    assert not bool(ok3) and bool(ok4) and float(s3.scale) == 0.25


def test_nan_in_a_rollout_is_reported_and_the_step_not_applied(pd_problem):
    gm, _, spec, vg, evaluate = pd_problem
    good = batch(0)
    absurd = good._replace(q0=good.q0.at[0, 0].set(jnp.nan))  # one impossible arm at step 3
    seen, messages = [], []

    def recording(theta, scn, lam):
        seen.append(np.asarray(theta))
        return vg(theta, scn, lam)

    r = tune(
        recording,
        evaluate,
        unconstrain(gm),
        OptimSpec(steps=6, learning_rate=0.2),
        train=lambda k: absurd if k == 3 else good,
        lam=spec.effort_weight,
        log=messages.append,
    )
    assert [h["accepted"] for h in r.history] == [True, True, True, False, True, True]
    assert len(messages) == 1 and "non-finite" in messages[0] and "rejected" in messages[0]
    assert all(np.all(np.isfinite(t)) for t in seen)
    # Step 4 retries step 2's update at half the size: nothing from step 3 was applied.
    np.testing.assert_allclose(seen[4], seen[2] + 0.5 * (seen[3] - seen[2]), rtol=0, atol=1e-14)
    assert r.history[3]["scale"] == 0.5 and r.history[4]["scale"] == pytest.approx(0.55)


def test_resume_equals_uninterrupted(pd_problem, tmp_path):
    gm, _, spec, vg, evaluate = pd_problem
    opts = OptimSpec(
        steps=6, learning_rate=0.2, checkpoint_every=2, test_every=2, fresh_samples=True
    )
    train = training_batches(SAMPLE, jax.random.key(3), 2, fresh=True)
    args = dict(train=train, test=batch(1), lam=spec.effort_weight)
    full = tune(vg, evaluate, unconstrain(gm), opts, **args)

    def interrupt(rec):
        if rec["step"] == 3:
            raise KeyboardInterrupt

    saved = Store()
    with pytest.raises(KeyboardInterrupt):
        tune(vg, evaluate, unconstrain(gm), opts, on_step=interrupt, on_checkpoint=saved, **args)
    done = json.loads(saved.text)
    assert done["step"] == 2  # the interrupted run had checkpointed after step 2 only
    resumed = tune(vg, evaluate, unconstrain(gm), opts, resume_from=saved.text, **args)
    np.testing.assert_array_equal(resumed.best_theta, full.best_theta)
    np.testing.assert_array_equal(resumed.state.theta, full.state.theta)
    assert [h["loss"] for h in resumed.history] == [h["loss"] for h in full.history]
    assert [t["loss"] for t in resumed.tests] == [t["loss"] for t in full.tests]


def test_resume_refuses_other_settings(pd_problem):
    gm, _, spec, vg, evaluate = pd_problem
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    saved = Store()
    first = tune(
        vg, evaluate, unconstrain(gm), OptimSpec(steps=1), train=train, on_checkpoint=saved
    )
    with pytest.raises(ValueError, match="other optimiser settings"):
        tune(vg, evaluate, unconstrain(gm), OptimSpec(steps=2), train=train, resume_from=saved.text)
    # A checkpoint from before a setting existed resumes with that setting's default.
    doc = json.loads(saved.text)
    del doc["spec"]["remat"]
    again = tune(
        vg, evaluate, unconstrain(gm), OptimSpec(steps=1), train=train, resume_from=json.dumps(doc)
    )
    assert again.best_loss == first.best_loss and len(again.history) == len(first.history)


# ---------------------------------------------------------------------------
# Baselines and the Pareto sweep


def test_baselines_spend_the_budget_and_improve(pd_problem):
    gm, sim, spec, _, _ = pd_problem
    many = baselines.population_loss(make_loss(sim, gm, spec))
    theta0, scn, lam = jnp.asarray(unconstrain(gm)), batch(0), jnp.asarray(spec.effort_weight)
    start = float(many(jnp.tile(theta0, (4, 1)), scn, lam)[0])  # the populations' shape
    for run in (
        baselines.random_search(many, theta0, scn, lam, budget=40, batch=2, popsize=4),
        baselines.cma_es(many, theta0, scn, lam, budget=40, batch=2, popsize=4),
    ):
        assert run.history[-1]["rollouts"] == 40 and len(run.history) == 5
        assert run.best_loss <= start


def test_vmapped_pareto_sweep_equals_one_tuning_per_lambda(pd_problem):
    gm, _, _, vg, evaluate = pd_problem
    train = training_batches(SAMPLE, jax.random.key(0), 2, fresh=False)
    lambdas, opts = (0.0, 1e-3), OptimSpec(steps=3, learning_rate=0.2)
    th_v, loss_v = sweep_vmap(vg, unconstrain(gm), lambdas, opts, train)
    th_s, loss_s = sweep_sequential(vg, evaluate, unconstrain(gm), lambdas, opts, train)
    np.testing.assert_allclose(th_v, th_s, rtol=1e-10)
    np.testing.assert_allclose(loss_v, loss_s, rtol=1e-10)
    assert loss_s[1] > loss_s[0]  # effort costs something


# ---------------------------------------------------------------------------
# jgsmc tune: the run folder, and the tuned gains through the config


def small_config(tmp_path: Path, **tuning) -> Path:
    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["simulation"] |= {"dt": DT, "horizon": 0.2, "save_every": 5, "t_window": 0.1}
    doc["controller"].append({"name": "PD", "law": "ctc_pd", "gains": {"kp": 100.0, "kd": 20.0}})
    t = doc["tuning"]
    t["controller"] = "PD"
    # Forward mode here (the other tests use reverse): it also compiles faster.
    t["optimizer"] |= {"steps": 2, "checkpoint_every": 1, "test_every": 1, "mode": "forward"}
    t["data"] |= {"train_batch": 2, "test_batch": 3}
    t["loss"] |= {"t_window": 0.1}
    for key, value in tuning.items():  # a table's keys are added to the shipped ones
        t[key] = t[key] | value if isinstance(value, dict) and key in t else value
    path = tmp_path / "small.toml"
    path.write_text(C.to_toml(doc))
    return path


def test_tune_cli_writes_gains_that_load_back_through_the_config(tmp_path):
    cfg = small_config(tmp_path)
    out = tmp_path / "run"
    assert jgsmc_main(["tune", str(cfg), "--out", str(out), "--quiet"]) == 0
    for name in (
        "tuned.toml",
        "config.tuned.toml",
        "report.md",
        "loss.png",
        "history.json",
        "error_joint1.png",
        "torque_joint2.png",
        "checkpoint.json",
    ):
        assert (out / name).is_file(), name
    tuned = json.loads((out / "gains.json").read_text())["tuned"]
    # The fragment, pasted under a config's plant and scenario, loads to the same gains.
    text = cfg.read_text() + "\n" + (out / "tuned.toml").read_text()
    (tmp_path / "with_fragment.toml").write_text(text)
    for path in (tmp_path / "with_fragment.toml", out / "config.tuned.toml"):
        spec = next(s for s in C.build_controllers(C.load_config(path)) if s.label == "PD tuned")
        assert C.gains_to_dict(spec.gains) == tuned  # bitwise: repr round-trips floats
    assert tuned != {"kp": [100.0, 100.0], "kd": [20.0, 20.0]}
    report = (out / "report.md").read_text()
    assert "before: mean" in report and "RMS error" in report


def test_tune_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    cfg = small_config(tmp_path, optimizer={"name": "adamm"})
    assert jgsmc_main(["tune", str(cfg), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "tuning.optimizer.name" in err and "adam" in err
    cfg = small_config(tmp_path)
    assert jgsmc_main(["tune", str(cfg), "--out", str(tmp_path / "y"), "--resume"]) == 2
    assert not (tmp_path / "x").exists()


def test_comparison_gives_every_method_the_gradients_budget_and_the_test_arms(tmp_path):
    from jgsmc.app.compare import run_comparison
    from jgsmc.app.tuning import build_problem

    cfg = C.load_config(small_config(tmp_path, optimizer={"steps": 2}))
    settings = parse_tuning(cfg)
    problem = build_problem(cfg, settings)
    # Two gradients do not buy one population of 16 random-search candidates x 2 arms.
    with pytest.raises(ConfigError, match="tuning.optimizer.steps: the gradient run's budget"):
        run_comparison(problem, settings, log=lambda s: None)
    settings = settings._replace(optim=settings.optim._replace(steps=20))
    doc = run_comparison(problem, settings, log=lambda s: None)
    budget = doc["budget_rollouts"]
    assert budget == int(doc["gradient"]["curve"][-1]["rollouts"])  # 20 gradients at their cost
    for name in ("cma-es", "random"):
        spent = doc[name]["curve"][-1]["rollouts"]
        assert budget / 2 <= spent <= budget, (name, spent, budget)
    for name in ("gradient", "cma-es", "random"):
        d = doc[name]
        assert np.isfinite(d["test"]) and d["test_median"] <= d["test_worst"]
        assert d["test"] <= d["test_worst"] and d["best"] <= d["curve"][0]["best"]
    for name, hit in doc["within_of_best"]["0.001"].items():
        assert hit is None or hit["wall"] <= doc[name]["wall"]
    assert any(hit is not None for hit in doc["within_of_best"]["0.001"].values())


def test_within_of_best_times_each_method_against_the_lowest_loss_found():
    from jgsmc.app.compare import within_of_best

    def curve(*points):
        return [{"wall": w, "rollouts": 10 * w, "best": b} for w, b in points]

    curves = {
        "gradient": curve((1.0, 2.0), (2.0, 1.005), (3.0, 1.0005)),
        "cma-es": curve((1.0, 1.5), (4.0, 1.009), (9.0, 1.0)),  # the lowest, 1.0, at 9 s
    }
    out = within_of_best(curves, tolerances=(0.01, 0.001))
    assert out["0.01"]["gradient"]["wall"] == 2.0 and out["0.01"]["cma-es"]["wall"] == 4.0
    assert out["0.001"]["gradient"] == {"wall": 3.0, "rollouts": 30.0}
    assert out["0.001"]["cma-es"]["wall"] == 9.0
    assert within_of_best({"a": curve((1.0, 2.0)), "b": curve((1.0, 1.0))})["0.01"]["a"] is None


@pytest.mark.parametrize("command", ["compare", "pareto"])
def test_study_clis_never_overwrite_results(tmp_path, command, capsys):
    out = tmp_path / "done"
    out.mkdir()
    (out / "compare.json").write_text("{}")
    code = jgsmc_main([command, str(small_config(tmp_path)), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "--out" in err and "already holds" in err
    assert (out / "compare.json").read_text() == "{}"


def test_four_link_study_tunes_17_gains_from_a_start_inside_rk4s_limit():
    """configs/tune-4link.toml: every GSMC gain of the 4 joints free (17), and the
    starting loops inside RK4's stability limit at 2 ms on every training arm (the
    boundary layer's at most 0.97 of 2.785, as its comment says); a short loss is finite."""
    from jgsmc.app.tuning import build_problem, datasets

    cfg = C.load_config(ROOT / "configs" / "tune-4link.toml")
    settings = parse_tuning(cfg)
    assert cfg.n_joints == 4 and settings.controller == "GSMC"
    short = settings._replace(steps=50, loss=settings.loss._replace(t_window=0.025))
    problem = build_problem(cfg, short)
    assert problem.gm.size == 17
    train = datasets(problem, short.data)[0](0)
    gains = problem.gm.unravel(jnp.asarray(problem.gm.base))
    rates = np.asarray(start_rates(problem.task, gains, train)) * 0.002
    assert rates.shape == (16, 13) and 0.9 < rates[:, -1].max() <= 0.97
    value, _ = make_loss(problem.task, problem.gm, short.loss)(
        jnp.asarray(unconstrain(problem.gm)), jax.tree.map(lambda a: a[:2], train), 1e-5
    )
    assert np.isfinite(float(value)) and float(value) > 0


# ---------------------------------------------------------------------------
# The stability-margin penalty (GSMC's loop rates inside RK4's limit)


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_real_axis_limits_are_where_the_stability_polynomial_reaches_one(method):
    from jgsmc.integrators import REAL_AXIS_LIMIT

    def amplification(z):  # one step of dx/dt = lambda x, z = lambda dt
        return 1 + z + z**2 / 2 + z**3 / 6 + z**4 / 24 if method == "rk4" else 1 + z

    x = REAL_AXIS_LIMIT[method]
    assert abs(abs(amplification(-x)) - 1) < 1e-12
    assert abs(amplification(-0.999 * x)) < 1 < abs(amplification(-1.001 * x))


def test_gsmc_loop_rates_are_its_gains_and_the_boundary_layers_fastest_mode():
    gains = J.paper_gsmc_gains()._replace(rho=jnp.array([100.0, 10.0]), zeta=jnp.asarray(0.5))
    d = jnp.array([[8.0, 0.3], [0.3, 0.2]])
    rates = np.asarray(J.GSMC().loop_rates(gains, d))
    layer = np.max(np.linalg.eigvals(np.linalg.inv(np.asarray(d)) @ np.diag([100.0, 10.0])).real)
    np.testing.assert_allclose(rates[:6], np.concatenate([gains.gamma, gains.kappa, gains.l]))
    np.testing.assert_allclose(rates[6], layer / 0.5, rtol=1e-12)
    diag = np.asarray(J.GSMC().loop_rates(gains, jnp.diag(jnp.array([8.0, 0.2]))))
    assert diag[6] == pytest.approx(max(100.0 / 8.0, 10.0 / 0.2) / 0.5, rel=1e-12)


def test_margin_penalty_is_zero_inside_the_margin_and_grows_outside():
    limit = 2.785293563405282
    dt, margin = 0.002, 0.5
    inside = jnp.array([[0.99 * margin * limit / dt, 1.0]])
    assert float(margin_penalty(inside, dt, margin)[0]) == 0.0
    out = [
        float(margin_penalty(jnp.array([[f * margin * limit / dt]]), dt, margin)[0])
        for f in (1.1, 1.5)
    ]
    np.testing.assert_allclose(out, [0.1**2, 0.5**2], rtol=1e-12)


@pytest.mark.parametrize(
    "loss, law, field",
    [
        ({"margin": 1.5}, "GSMC", "tuning.loss.margin"),
        ({"margin": 0.0}, "GSMC", "tuning.loss.margin"),
        ({"margin_weight": 1.0}, "SMC", "tuning.loss.margin_weight"),
    ],
)
def test_bad_margin_settings_name_their_field(tmp_path, loss, law, field):
    from jgsmc.app.tuning import build_problem

    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["tuning"]["loss"] |= loss
    doc["tuning"]["controller"] = law
    with pytest.raises(ConfigError) as err:
        cfg = C.config_from_dict(doc)
        build_problem(cfg, parse_tuning(cfg))
    assert err.value.field == field
