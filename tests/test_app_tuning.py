"""The application's tuning: the config's [tuning] section (parse_tuning,
build_problem), and the `jgsmc tune`, `compare` and `pareto` commands."""

import json
import tomllib
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROOT, SAMPLER, SAMPLER_TABLE, looped_stages_text
from helpers import small_config as _small_config

import jgsmc as J
from jgsmc import config as C
from jgsmc.app.cli import main as jgsmc_main
from jgsmc.config.distributions import parse_distributions
from jgsmc.config.errors import ConfigError
from jgsmc.config.tuning import parse_tuning
from tuning.loss import make_loss, start_rates
from tuning.params import unconstrain


def small_config(tmp_path, **tuning):
    """helpers.small_config with configs/tune.toml's stability margin off: its PD law
    has no loop rates (``tuning.loss.margin_weight`` is GSMC's)."""
    tuning["loss"] = {"margin_weight": 0.0} | tuning.get("loss", {})
    return _small_config(tmp_path, **tuning)


@pytest.mark.slow
def test_the_tests_sampler_is_what_the_config_table_reads_to():
    # tests/helpers.py builds SAMPLER from the kernel's types; the TOML form is the same.
    parsed = parse_distributions(SAMPLER_TABLE, J.paper_scenario())
    assert len(parsed.dists) == len(SAMPLER.dists)
    for a, b in zip(parsed.dists, SAMPLER.dists, strict=True):
        assert (a.field, a.kind, a.relative) == (b.field, b.kind, b.relative)
        for x, y in zip(a[2:7], b[2:7], strict=True):
            np.testing.assert_array_equal(x, y)
    key = jax.random.key(5)
    for x, y in zip(
        jax.tree.leaves(parsed.sample(key, 3)), jax.tree.leaves(SAMPLER.sample(key, 3)), strict=True
    ):
        np.testing.assert_array_equal(x, y)


# ---------------------------------------------------------------------------
# The [tuning] section


@pytest.mark.parametrize("draws", [0, 101, 2.5])
def test_test_draws_must_be_an_integer_from_1_to_100(tmp_path, draws):
    with pytest.raises(ConfigError, match="tuning.data.test_draws"):
        parse_tuning(C.load_config(small_config(tmp_path, data={"test_draws": draws})))


@pytest.mark.parametrize("seeds", [0, -1, 1.5, True])
def test_cma_seeds_must_be_an_integer_of_at_least_1(tmp_path, seeds):
    with pytest.raises(ConfigError, match="tuning.baselines.cma_seeds"):
        parse_tuning(C.load_config(small_config(tmp_path, baselines={"cma_seeds": seeds})))
    path = small_config(tmp_path, baselines={"cma_seeds": 2})
    assert parse_tuning(C.load_config(path)).baselines.cma_seeds == 2


@pytest.mark.parametrize(
    ("data", "field"),
    [
        ({"validation_batch": -1}, "tuning.data.validation_batch"),
        ({"validation_batch": 4, "validation_seed": 0}, "tuning.data.validation_seed"),  # seed's
        ({"validation_batch": 4, "validation_seed": 1}, "tuning.data.validation_seed"),  # test's
    ],
)
def test_validation_arms_need_their_own_seed(tmp_path, data, field):
    with pytest.raises(ConfigError, match=field):
        parse_tuning(C.load_config(small_config(tmp_path, data=data)))
    # Without validation arms their seed is never drawn from, and is not checked.
    off = parse_tuning(C.load_config(small_config(tmp_path, data={"validation_seed": 0})))
    assert off.data.validation_batch == 0


def test_a_start_on_gamma_equals_kappa_is_noted_per_joint(tmp_path, capsys):
    # From gamma = kappa the gradient along gamma - kappa is zero (the error loop depends
    # on their sum and product only): the tuned gains agree there to ~1e-11.
    from jgsmc.config.tuning import build_problem
    from tuning.problem import diagonal_start_note

    def note(path):
        cfg = C.load_config(path)
        return diagonal_start_note(build_problem(cfg, parse_tuning(cfg)))

    assert "on joints 1, 2:" in note(ROOT / "configs" / "tune.toml")
    assert note(ROOT / "configs" / "tune-4link.toml") is None  # started apart
    text = (ROOT / "configs" / "tune.toml").read_text()
    start = "gains = { gamma = [5.0, 5.0], kappa = [5.0, 5.0],"
    assert start in text
    one = tmp_path / "one.toml"
    one.write_text(text.replace(start, "gains = { gamma = [5.0, 4.0], kappa = [5.0, 6.25],"))
    assert "on joint 1:" in note(one)
    frozen = tmp_path / "frozen.toml"
    frozen.write_text(text.replace("\nfrozen = []", '\nfrozen = ["kappa"]'))
    assert note(frozen) is None  # kappa held: nothing to keep equal
    # jgsmc tune says it on stderr, one line, and still runs (here: --check).
    for config, said in (("tune.toml", True), ("tune-4link.toml", False)):
        path, out = ROOT / "configs" / config, tmp_path / config
        assert jgsmc_main(["tune", str(path), "--out", str(out), "--check"]) == 0
        err = capsys.readouterr().err
        assert ("jgsmc: note: gamma = kappa at the start on joints 1, 2:" in err) is said, err


def test_remat_setting_is_read_and_checked(tmp_path):
    settings = parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": False})))
    assert settings.checkpoint == J.Checkpoint(0, stages=False)
    assert settings.optim.learning_rate == 1.0  # the others kept
    for bad in ("no", True):  # true (segments near sqrt(steps)) is no longer a setting
        with pytest.raises(ConfigError, match="tuning.optimizer.remat: is"):
            parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": bad})))
    ten = parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": 10})))
    assert ten.checkpoint == J.Checkpoint(10)
    # 0.2 s at 4 ms is 50 steps: 7 does not divide them, and the fix names one that does.
    with pytest.raises(
        ConfigError, match=r"remat: 7 is not a divisor of the 50 steps; use e.g. remat = 1"
    ):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": 7})))


@pytest.mark.parametrize(
    "key, value", [("remat_memory", 0.0), ("mode", "reverse"), ("checkpoint_every", 5)]
)
def test_a_deleted_optimizer_key_is_refused_in_one_line(tmp_path, capsys, key, value):
    # remat_memory (the kept final steps), mode (forward mode) and checkpoint_every
    # (now snapshot_every) are gone: a config that still sets one gets exit 2 and
    # one line naming the field, before any work.
    cfg = small_config(tmp_path, optimizer={key: value})
    assert jgsmc_main(["tune", str(cfg), "--out", str(tmp_path / "out"), "--check"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"tuning.optimizer.{key}: unknown key" in err[0], err


def test_remat_stages_is_read_and_needs_the_looped_solver(tmp_path):
    # small_config's solver is rk4 (the stages unrolled): nothing to checkpoint.
    with pytest.raises(ConfigError) as err:
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat_stages": True})))
    assert err.value.field == "tuning.optimizer.remat_stages" and "rk4-loop" in str(err.value)
    with pytest.raises(ConfigError, match="tuning.optimizer.remat_stages"):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat_stages": "yes"})))
    four = parse_tuning(C.load_config(ROOT / "configs" / "tune-4link.toml"))
    assert four.checkpoint == J.Checkpoint(1, stages=True)
    assert parse_tuning(C.load_config(ROOT / "configs" / "tune.toml")).checkpoint == J.Checkpoint(1)


def test_remat_setting_must_hold_whole_sigma_sampling_periods(tmp_path):
    loss = {"sigma_weight": 1.0, "sigma_every": 10}
    msg = (
        r"remat: 25 is not a divisor of the 50 steps and a multiple of sigma_every = 10; "
        r"use e\.g\. remat = 1"
    )
    with pytest.raises(ConfigError, match=msg):
        parse_tuning(C.load_config(small_config(tmp_path, optimizer={"remat": 25}, loss=loss)))


@pytest.mark.parametrize(
    "loss, law, field",
    [
        ({"margin": 1.5}, "GSMC", "tuning.loss.margin"),
        ({"margin": 0.0}, "GSMC", "tuning.loss.margin"),
        ({"margin_weight": 1.0}, "SMC", "tuning.loss.margin_weight"),
        ({"sigma_margin": 1.5}, "GSMC", "tuning.loss.sigma_margin"),
        ({"sigma_margin": 0.0}, "GSMC", "tuning.loss.sigma_margin"),
    ],
)
def test_bad_margin_settings_name_their_field(tmp_path, loss, law, field):
    from jgsmc.config.tuning import build_problem

    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["tuning"]["loss"] |= loss
    doc["tuning"]["controller"] = law
    with pytest.raises(ConfigError) as err:
        cfg = C.config_from_dict(doc)
        build_problem(cfg, parse_tuning(cfg))
    assert err.value.field == field


def test_pareto_keeps_gsmcs_margins_and_sweeps_the_other_laws_without_them():
    from jgsmc.app.pareto import _loss_for
    from jgsmc.config.tuning import build_problem

    cfg = C.load_config(ROOT / "configs" / "tune.toml")
    settings = parse_tuning(cfg)
    loss = settings.loss._replace(sigma_weight=1.0, margin_weight=1.0)
    bare = settings._replace(loss=loss._replace(sigma_weight=0.0, margin_weight=0.0))
    kept = {
        label: _loss_for(loss, build_problem(cfg, bare, label))
        for label in ("GSMC", "SMC", "Robust")
    }
    assert (kept["GSMC"].sigma_weight, kept["GSMC"].margin_weight) == (1.0, 1.0)
    for label in ("SMC", "Robust"):  # no boundary layer zeta, no loop rates
        assert (kept[label].sigma_weight, kept[label].margin_weight) == (0.0, 0.0)


@pytest.mark.slow
def test_four_link_study_tunes_17_gains_from_a_start_inside_rk4s_limit():
    """configs/tune-4link.toml: every GSMC gain of the 4 joints free (17), and the
    starting loops inside RK4's stability limit at 2 ms on every training arm (the
    boundary layer's at most 0.97 of 2.785, as its comment says); a short loss is finite."""
    from jgsmc.config.tuning import build_problem
    from tuning.problem import datasets

    cfg = C.load_config(ROOT / "configs" / "tune-4link.toml")
    settings = parse_tuning(cfg)
    assert cfg.n_joints == 4 and settings.controller == "GSMC"
    short = settings._replace(steps=50, loss=settings.loss._replace(t_window=0.025))
    problem = build_problem(cfg, short)
    assert problem.gm.size == 17
    train = datasets(problem, short.data)[0](0)
    gains = problem.gm.unravel(jnp.asarray(problem.gm.base))
    # Each as one program: op by op they compile and dispatch a few hundred small ones.
    rates = np.asarray(jax.jit(partial(start_rates, problem.task))(gains, train)) * 0.002
    assert rates.shape == (32, 13) and 0.9 < rates[:, -1].max() <= 0.97
    value, _ = jax.jit(make_loss(problem.task, problem.gm, short.loss))(
        jnp.asarray(unconstrain(problem.gm)), jax.tree.map(lambda a: a[:2], train), 1e-5
    )
    assert np.isfinite(float(value)) and float(value) > 0


# ---------------------------------------------------------------------------
# jgsmc tune: the run folder, and the tuned gains through the config


@pytest.mark.slow
def test_tune_cli_writes_gains_that_load_back_through_the_config(tmp_path):
    # The point picked on 3 validation arms (the test set's shape: nothing more compiled).
    cfg = looped_stages(small_config(tmp_path, data={"validation_batch": 3}))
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
        "snapshot.json",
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
    # The gains written are the validation pick's: its check's point, said in the report.
    history = json.loads((out / "history.json").read_text())
    checks = history["validations"]
    assert [c["step"] for c in checks] == [1, 2]  # test_every = 1, two steps
    pick = min(checks, key=lambda c: c["loss"])
    theta = json.loads((out / "gains.json").read_text())["theta"]
    assert theta == pick["theta"]
    assert f"picked on the validation arms after {pick['evals']} steps" in report


def test_tune_cli_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    cfg = small_config(tmp_path, optimizer={"name": "adamm"})
    assert jgsmc_main(["tune", str(cfg), "--out", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "tuning.optimizer.name" in err and "adam" in err
    cfg = small_config(tmp_path)
    assert jgsmc_main(["tune", str(cfg), "--out", str(tmp_path / "y"), "--resume"]) == 2
    assert not (tmp_path / "x").exists()


# ---------------------------------------------------------------------------
# jgsmc compare and pareto


def worst_of(entry: dict) -> float:
    """A held-out summary's worst arm over all its draws."""
    return max(entry["test_worst_draws"])


def looped_stages(path):
    """The config at ``path`` with ``solver = "rk4-loop"``, written back."""
    path.write_text(looped_stages_text(path.read_text()))
    return path


@pytest.mark.slow
def test_comparison_gives_every_method_the_gradients_budget_and_the_test_arms(tmp_path):
    from jgsmc.app.compare import budget_lines, worst_lower
    from jgsmc.config.tuning import build_problem
    from tuning.compare import run_comparison

    # Populations of 8 (16 rollouts of the 2 arms): a reverse-mode gradient costs
    # about a forward rollout (measured by the run), so one step does not buy a
    # generation and 20 steps buy one or more.
    baselines = {"popsize": 8, "random_popsize": 8, "budgets": [10, 15, 40], "cma_seeds": 3}
    data = {"validation_batch": 3}
    path = small_config(tmp_path, optimizer={"steps": 1}, baselines=baselines, data=data)
    cfg = C.load_config(looped_stages(path))
    settings = parse_tuning(cfg)
    problem = build_problem(cfg, settings)
    # One gradient does not buy one population of 8 candidates x 2 arms.
    with pytest.raises(ValueError, match="tuning.optimizer.steps: the gradient run.s budget"):
        run_comparison(problem, settings, log=lambda s: None)
    settings = settings._replace(loop=settings.loop._replace(steps=20))
    doc = run_comparison(problem, settings, log=lambda s: None)
    # The gradient on the config's looped stages, the searches on the unrolled ones.
    assert doc["solvers"] == {"gradient": "rk4-loop", "searches": "rk4"}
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
    # The start's and every method's held-out arms, one loss each; the test loss is their mean.
    for name in ("start", "gradient", "cma-es", "random"):
        per = doc[name]["test_per_arm"]
        assert len(per) == settings.data.test_batch
        assert doc[name]["test"] == pytest.approx(np.mean(per))
        assert doc[name]["test_worst"] == max(per)
    # by_budget: 10 and 15 of the 20 steps, and the end (40 is past it): each a prefix.
    rows = doc["by_budget"]
    assert [r["steps"] for r in rows] == [10, 15, 20]
    end = rows[-1]
    assert end["budget_rollouts"] == budget and end["gradient"]["best"] == doc["gradient"]["best"]
    assert end["cma-es"]["best"] == doc["cma-es"]["best"]
    assert end["cma-es"]["test_worst"] == doc["cma-es"]["test_worst"]
    # Each budget's point carries its gains, to judge it again on other arms.
    assert end["gradient"]["gains"] == doc["gradient"]["gains"]
    assert end["cma-es"]["gains"] == doc["cma-es"]["gains"]
    # Every method's point is picked on the 3 validation arms, at the gradient's 20
    # checks (test_every = 1): within a longer budget its score can only fall.
    picked = doc["validation"]
    assert picked["checks"] == 20 and [r["steps"] for r in picked["by_budget"]] == [10, 15, 20]
    for m in ("gradient", "cma-es", "random"):
        scores = [r[m]["validation"] for r in picked["by_budget"] if m in r]
        assert scores == sorted(scores, reverse=True) and all(np.isfinite(scores))
        for r in picked["by_budget"]:
            assert m not in r or r[m]["evals"] <= r["steps"]
    assert picked["by_budget"][-1]["gradient"]["validation"] == min(
        c["loss"] for c in doc["gradient"]["validations"]
    )
    # test_draws (tune.toml's 10): the first draw is the test set, the others differ.
    draws = settings.data.test_draws
    assert draws == 10
    for d in [doc["start"], doc["gradient"], doc["cma-es"], *(r["gradient"] for r in rows)]:
        worst = d["test_worst_draws"]
        assert len(worst) == draws and worst[0] == d["test_worst"]
        assert len(set(worst)) == draws and d["test_worst_median"] == np.median(worst)
    g, c = (np.array(doc[m]["test_worst_draws"]) for m in ("gradient", "cma-es"))
    assert worst_lower(end) == (int(np.sum(g < c)), draws)
    assert worst_lower({"gradient": {"test_worst": 1.0}, "cma-es": {"test_worst": 2.0}}) is None
    # Each budget's line, then CMA-ES's spread over its three seeds there.
    lines = budget_lines(doc)
    assert len(lines) == 2 * len(rows) and lines[-1].startswith("  CMA-ES over 3 seeds")
    worst_of_all = f"worst of all {max(doc['gradient']['test_worst_draws']):.6g}"
    assert "median over 10 draws" in lines[-2] and worst_of_all in lines[-2]
    picked_at = picked["by_budget"][-1]["gradient"]["evals"]
    assert f"its point the check after {picked_at}" in lines[-2]
    # cma_seeds = 3: per budget the first run is the row's CMA-ES, the other two
    # (seeds 1 and 2) search apart, each picked on the validation arms as it is.
    for row, spread in zip(rows, doc["cma_seeds"], strict=True):
        runs, summary = spread["runs"], spread["summary"]
        assert spread["steps"] == row["steps"] and len(runs) == 3
        assert runs[0]["test_worst"] == row["cma-es"]["test_worst"]
        assert runs[0]["within"] == row["within_of_best"]["0.001"]
        for r in runs:  # each run's 0.1 % is of the lower of its and the gradient's best
            hit = r["within"]["cma-es"]
            assert hit is None or hit["wall"] <= r["wall"]
        assert len({r["test_worst"] for r in runs}) == 3
        for key, s in summary.items():
            values = [r[key] for r in runs]
            assert s["median"] == np.median(values) and s["min"] <= s["median"] <= s["max"]
            g = row["gradient"][key] if key != "test_worst_all" else worst_of(row["gradient"])
            assert s["below_gradient"] == sum(v < g for v in values)
        assert summary["test_worst_all"]["max"] == max(worst_of(r) for r in runs)
    assert doc["cma_seeds"][-1]["runs"][0]["best"] == doc["cma-es"]["best"]
    assert end["within_of_best"] == doc["within_of_best"]
    for a, b in zip(rows, rows[1:], strict=False):
        assert a["budget_rollouts"] < b["budget_rollouts"]
        assert a["gradient"]["best"] >= b["gradient"]["best"]
        if a["cma-es"] is not None:
            assert a["cma-es"]["best"] >= b["cma-es"]["best"]


@pytest.mark.slow
def test_searches_run_rk4s_stages_unrolled_where_the_config_loops_them(tmp_path):
    """jgsmc compare's CMA-ES and random search get the unrolled stages (their faster
    forward loss) when the config asks for solver = "rk4-loop": the same method, so
    the same losses to rounding; any other solver is left as it is."""
    from jgsmc.config.tuning import build_problem
    from tuning.compare import unrolled
    from tuning.problem import datasets, forward_loss, with_solver

    cfg = C.load_config(looped_stages(small_config(tmp_path)))
    C.apply_precision(cfg)
    settings = parse_tuning(cfg)
    problem = build_problem(cfg, settings)
    fast = unrolled(problem)
    assert (problem.task.sim.solver.method, fast.task.sim.solver.method) == ("rk4-loop", "rk4")
    assert unrolled(fast) is fast
    euler = with_solver(problem, "euler")
    assert unrolled(euler) is euler
    args = (jnp.asarray(unconstrain(problem.gm)), datasets(problem, settings.data)[0](0), 1e-5)
    looped, flat = (jax.jit(forward_loss(p, settings.loss))(*args) for p in (problem, fast))
    assert np.asarray(looped[1].per_sample) == pytest.approx(
        np.asarray(flat[1].per_sample), rel=1e-12
    )


def test_within_of_best_times_each_method_against_the_lowest_loss_found():
    from tuning.budgets import within_of_best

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
@pytest.mark.slow
def test_study_clis_never_overwrite_results(tmp_path, command, capsys):
    out = tmp_path / "done"
    out.mkdir()
    (out / "compare.json").write_text("{}")
    code = jgsmc_main([command, str(small_config(tmp_path)), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "--out" in err and "already holds" in err
    assert (out / "compare.json").read_text() == "{}"
