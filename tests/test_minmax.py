"""Min-max tuning (tuning/minmax.py, ``[tuning.loss] risk = "worst"``): it lowers
the worst arm a fresh search finds against mean-risk tuning on a small problem,
its adversaries stay in the support, ``jgsmc tune`` runs it, and bad settings
are one-line refusals."""

from __future__ import annotations

import functools
import json
from types import SimpleNamespace

import numpy as np
import pytest
from helpers import small_config, uniform

import jgsmc as J
from jgsmc import config as C
from jgsmc.app.cli import main as jgsmc_main
from jgsmc.config.errors import ConfigError
from jgsmc.config.tuning import parse_tuning
from jgsmc.distributions import Sampler, support
from tuning.loss import EACH_STEP, LossSpec
from tuning.minmax import found_worst, tune_minmax
from tuning.optimize import Batches, LoopSpec, OptimSpec, make_optimizer, tune
from tuning.params import unconstrain
from tuning.problem import AdversarySpec, DataSpec, datasets, make_problem, objective

WORST = {"loss": {"risk": "worst", "margin_weight": 0.0}}


def _config(tmp_path, **adversary):
    return small_config(tmp_path, **WORST, adversary=adversary)


# ---------------------------------------------------------------------------
# The library, on a small problem


@functools.cache
def case():
    """Computed-torque PD on the paper's arm with heavy payloads and mass errors:
    the arms far from the model need higher gains than the typical one, which
    the effort weight charges for; tuned for the mean and min-max."""
    base = J.paper_scenario()
    dists = (
        uniform(base, "mass_offset", -0.3, 0.3),
        uniform(base, "payload", 0.0, 1.0),
        uniform(base, "q0", -0.05, 0.05),
    )
    sampler = Sampler(base, dists)
    spec = SimpleNamespace(
        label="PD", law="ctc_pd", controller=J.ComputedTorquePD(), gains=J.default_pd_gains()
    )
    problem = make_problem(spec, J.TWO_LINK, sampler, J.Sim(dt=0.004, steps=50))
    loss = LossSpec(t_window=0.1, effort_weight=1e-3)
    optim = OptimSpec(optimizer="lbfgs", learning_rate=1.0, max_step=0.3, regrow=2.0)
    data = DataSpec(train_batch=4, test_batch=16)
    adversary = AdversarySpec(arms=2, every=10, starts=4, steps=5, learning_rate=0.1)
    settings = SimpleNamespace(
        loss=loss,
        optim=optim,
        loop=LoopSpec(steps=40),
        data=data,
        adversary=adversary,
        checkpoint=EACH_STEP,
    )  # the fields of tuning.problem.TuningSettings that tune_minmax reads
    result = tune_minmax(problem, settings)
    mean = _mean_tune(problem, settings)
    score = adversary._replace(starts=8, steps=10, seed=7)
    worst = {
        name: float(found_worst(problem, loss, EACH_STEP, theta, score).value)
        for name, theta in (("mean", mean), ("minmax", result.best_theta))
    }
    return problem, result, worst


def _mean_tune(problem, s):
    """Mean-risk tuning with the same optimiser and steps (``tuning.optimize.tune``)."""
    vg, evaluate = objective(problem, s.loss, s.checkpoint)
    train, test = datasets(problem, s.data)
    theta0 = unconstrain(problem.gm)
    opt = make_optimizer(s.optim, s.loop.steps)
    batches = Batches(train, test, None, s.data.fresh)
    return tune(vg, evaluate, theta0, opt, s.loop, batches, lam=s.loss.effort_weight).best_theta


@pytest.mark.slow  # compiles a gradient and a search
def test_minmax_lowers_the_worst_arm_a_fresh_search_finds():
    _, result, worst = case()
    # A fresh search from another seed, at each tuning's gains: min-max's worst
    # arm is lower than mean-risk tuning's.
    assert worst["minmax"] < worst["mean"]
    # The adversaries' worst at the round's gains falls from the start's.
    rounds = [r["worst"] for r in result.rounds]
    assert len(rounds) == 5 and rounds[-1] < 0.8 * rounds[0]


@pytest.mark.slow
def test_adversaries_never_leave_the_support():
    problem, result, _ = case()
    for r in result.rounds:
        u = np.asarray(r["u"])
        assert u.shape == (2, 5) and np.all((u >= 0) & (u <= 1))
    from tuning.minmax import Adversary

    adv = Adversary(problem, LossSpec(), EACH_STEP, AdversarySpec())
    scn = adv.scenarios(np.asarray(result.rounds[-1]["u"]))
    for d in problem.sampler.dists:
        owner = scn if d.field == "q0" else scn.uncertainty
        base = problem.sampler.base
        lo, hi = support(
            d, np.asarray(getattr(base if d.field == "q0" else base.uncertainty, d.field))
        )
        x = np.asarray(getattr(owner, d.field))
        assert np.all(x >= lo - 1e-12) and np.all(x <= hi + 1e-12), d.field


# ---------------------------------------------------------------------------
# The config and jgsmc tune


@pytest.mark.slow  # compiles the gradient, a search and the report's rollouts
def test_tune_cli_runs_minmax_and_writes_a_mean_risk_tunes_outputs(tmp_path):
    cfg = _config(tmp_path, arms=1, every=2, starts=2, steps=2)
    out = tmp_path / "run"
    assert jgsmc_main(["tune", str(cfg), "--out", str(out), "--quiet"]) == 0
    for name in ("tuned.toml", "config.tuned.toml", "gains.json", "report.md", "loss.png"):
        assert (out / name).is_file(), name
    assert not (out / "checkpoint.json").exists()
    history = json.loads((out / "history.json").read_text())
    rounds = history["adversary_rounds"]
    assert [r["step"] for r in rounds] == [0, 2, 2] or [r["step"] for r in rounds] == [0, 2]
    assert all(np.isfinite(r["worst"]) for r in rounds)
    assert "min-max" in (out / "report.md").read_text()
    tuned = json.loads((out / "gains.json").read_text())["tuned"]
    assert tuned != {"kp": [100.0, 100.0], "kd": [20.0, 20.0]}


def test_adversary_settings_are_read_with_their_defaults(tmp_path):
    s = parse_tuning(C.load_config(_config(tmp_path, arms=3, starts=7)))
    assert s.loss.risk == "worst"
    assert s.adversary == AdversarySpec(arms=3, starts=7)


@pytest.mark.parametrize(
    ("adversary", "field"),
    [
        ({"arms": 4, "starts": 4}, "tuning.adversary.starts"),
        ({"weight": 1.0}, "tuning.adversary.weight"),
        ({"every": 0}, "tuning.adversary.every"),
        ({"objective": "maxx"}, "tuning.adversary.objective"),
        ({"arm": 2}, "tuning.adversary"),
    ],
)
def test_bad_adversary_settings_name_their_field(tmp_path, adversary, field):
    with pytest.raises(ConfigError) as e:
        parse_tuning(C.load_config(_config(tmp_path, **adversary)))
    assert str(e.value).startswith(field) and "\n" not in str(e.value)


def test_an_adversary_table_needs_the_worst_risk(tmp_path):
    cfg = small_config(tmp_path, adversary={"arms": 2})
    with pytest.raises(ConfigError, match=r'^tuning\.adversary: .*risk = "worst"'):
        parse_tuning(C.load_config(cfg))


def test_tune_refuses_to_resume_minmax_in_one_line(tmp_path, capsys):
    cfg = _config(tmp_path)
    out = tmp_path / "run"
    assert jgsmc_main(["tune", str(cfg), "--out", str(out), "--resume"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and err.startswith("jgsmc: error: --resume")
    assert "--force" in err and not out.exists()
