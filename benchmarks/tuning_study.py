"""The tuning studies behind docs/tuning.md, run one after another.

Each named run is ``jgsmc compare`` (``tuning.compare.run_comparison``) on a
shipped config, as it is or with a few ``[tuning]`` keys changed (the VARIANTS
table below: the risk measure, the number of training arms, the budget), and
writes runs/study/NAME/compare.json and ecdf.png. A variant with
``data.fresh = true`` cannot be compared at equal budget on one training batch,
so it runs the gradient alone: a fresh draw of training arms per step, the best
point picked on 64 validation arms (seed 2, neither the training nor the test
draw), judged on the config's held-out test arms; its compare.json has the
gradient's entry only.

    python benchmarks/tuning_study.py --list
    python benchmarks/tuning_study.py 4link-mean 4link-cvar       # these runs, in order
    python benchmarks/tuning_study.py --summary                   # the table of what ran
    python benchmarks/tuning_study.py --figures docs/img 2link 4link  # their figures, copied

``--worst-arm N`` runs a named variant's gradient again for N steps (the
budget table's point at N steps, up to the last digits of its path) and prints
the point's gains, its worst arm over the held-out draws (its loss, tracking
and effort terms and payload), its loop rates as fractions of RK4's stability
limit on that arm and at most over the training arms (what the margin term
bounds), how far its sliding surface leaves the boundary layer (most
||sigma|| / zeta, and the same over the training arms), and its tracking and
effort terms again at a quarter of the time step:

    python benchmarks/tuning_study.py --worst-arm 60 2link-smoothmax

``--redraw SEED ...`` evaluates a finished run's final gains (each method's) on
fresh held-out draws of the config's test batch, one per seed (seed 1 is the
config's own held-out draw), and says which method's worst arm is lower on each:

    python benchmarks/tuning_study.py 2link --redraw 1 3 4 5 6

``--path N`` runs a named variant's gradient for N steps and prints, after
every ``test_every`` evaluations, its best training point's training loss,
validation scores and held-out worst arms (docs/tuning.md, validation arms):

    python benchmarks/tuning_study.py --path 240 4link

``--figures DIR`` draws each named run's compare.png and ecdf.png again from its
compare.json into DIR as compare-NAME.png and ecdf-NAME.png (docs/img's figures).
The figures are drawn by ``jgsmc plot`` on the run's folder, in a subprocess: they
are the application's, as ``jgsmc compare`` draws them, and a benchmark imports the
library and the config package only.

A run whose compare.json exists is skipped (--force reruns it). Run it on an
otherwise idle machine: the baselines' budget is the gradient's measured cost.
XLA:CPU runs the step loops as ``jgsmc compare`` runs them for the first named
run's config (``jgsmc.config.xla_loops``: fused, 512-bit vectors for the shipped
configs).
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "runs" / "study"

# The 4-link studies before the shipped start moved off gamma = kappa were run from
# gamma = kappa = 5; their rows in docs/tuning.md keep that start.
DIAGONAL_START = {"start.gamma": 5.0, "start.kappa": 5.0}

# name -> (config, {dotted [tuning] key or start.GAIN: value}, what it tests)
VARIANTS = {
    "2link": ("configs/tune.toml", {}, "the shipped 2-link config (480 steps, budget table)"),
    "2link-60-cvar": (
        "configs/tune.toml",
        {"optimizer.steps": 60, "baselines.budgets": [], "loss.risk": "cvar", "loss.alpha": 0.8},
        "CVaR of the worst 20 % of the training arms",
    ),
    "2link-60-smoothmax": (
        "configs/tune.toml",
        {
            "optimizer.steps": 60,
            "baselines.budgets": [],
            "loss.risk": "smoothmax",
            "loss.temperature": 0.001,
        },
        "smooth max at T = 0.001 (the loss's scale is 0.008)",
    ),
    "2link-60-mean": (
        "configs/tune.toml",
        {"optimizer.steps": 60, "baselines.budgets": [], "loss.risk": "mean"},
        "the mean, 60 steps",
    ),
    "2link-smoothmax": (
        "configs/tune.toml",
        {"loss.risk": "smoothmax", "loss.temperature": 0.002},
        "the shipped 2-link config with a smooth max at T = 0.002 (about the mean plus"
        " variance / 2T: the held-out arms' spread is 0.0012 on a mean of 0.0073)",
    ),
    "2link-smoothmax-sigma": (
        "configs/tune.toml",
        {
            "loss.risk": "smoothmax",
            "loss.temperature": 0.002,
            "loss.sigma_weight": 1.0,
            "loss.sigma_margin": 0.5,
        },
        "2link-smoothmax with configs/tune-4link.toml's sliding surface margin (sigma kept"
        " inside half the boundary layer on the training arms)",
    ),
    "2link-32": (
        "configs/tune.toml",
        {"data.train_batch": 32},
        "the shipped 2-link config on 32 training arms instead of 16",
    ),
    "2link-64": (
        "configs/tune.toml",
        {"data.train_batch": 64},
        "the shipped 2-link config on 64 training arms instead of 16",
    ),
    "2link-cvar": (
        "configs/tune.toml",
        {"loss.risk": "cvar", "loss.alpha": 0.8},
        "the shipped 2-link config with CVaR, the mean of the worst 20 % of the 16 arms",
    ),
    "2link-cvar-0.5": (
        "configs/tune.toml",
        {"loss.risk": "cvar", "loss.alpha": 0.5},
        "the shipped 2-link config with CVaR, the mean of the worst half of the 16 arms",
    ),
    "2link-split-start": (
        "configs/tune.toml",
        {"start.gamma": [4.0, 4.0], "start.kappa": [6.25, 6.25]},
        "the shipped 2-link config started off gamma = kappa (4 and 6.25, as"
        " configs/tune-4link.toml starts)",
    ),
    "2link-smoothmax-0.01": (
        "configs/tune.toml",
        {"loss.risk": "smoothmax", "loss.temperature": 0.01},
        "the shipped 2-link config with a smooth max at T = 0.01: about the mean plus"
        " variance / 2T, a tie-break of about 1 % of the mean towards a narrower spread",
    ),
    "2link-smoothmax-0.005": (
        "configs/tune.toml",
        {"loss.risk": "smoothmax", "loss.temperature": 0.005},
        "the shipped 2-link config with a smooth max at T = 0.005 (about 2 % of the mean)",
    ),
    "2link-max-step-0.5": (
        "configs/tune.toml",
        {"optimizer.max_step": 0.5},
        "the shipped 2-link config with a step limit of 0.5 instead of 0.3",
    ),
    "2link-smoothmax-0.005-max-step-0.5": (
        "configs/tune.toml",
        {"loss.risk": "smoothmax", "loss.temperature": 0.005, "optimizer.max_step": 0.5},
        "a smooth max at T = 0.005 and a step limit of 0.5 instead of 0.3",
    ),
    "4link": ("configs/tune-4link.toml", {}, "the shipped 4-link config"),
    "4link-diagonal-start": (
        "configs/tune-4link.toml",
        DIAGONAL_START,
        "the shipped 4-link config started on gamma = kappa = 5, as it was before: from"
        " there the gradient along gamma - kappa is zero and never leaves the diagonal",
    ),
    "4link-smoothmax": (
        "configs/tune-4link.toml",
        {**DIAGONAL_START, "loss.risk": "smoothmax", "loss.temperature": 0.005},
        "the shipped 4-link config with a smooth max at T = 0.005 (the held-out arms'"
        " spread is 0.0026 on a mean of 0.018)",
    ),
    "4link-64": (
        "configs/tune-4link.toml",
        {**DIAGONAL_START, "data.train_batch": 64},
        "the shipped 4-link config on 64 training arms instead of 32",
    ),
    "4link-max-step-1": (
        "configs/tune-4link.toml",
        {**DIAGONAL_START, "optimizer.max_step": 1.0},
        "the shipped 4-link config with twice its step limit (max_step 1 instead of 0.5)",
    ),
    "4link-60-mean-16": (
        "configs/tune-4link.toml",
        {
            **DIAGONAL_START,
            "optimizer.steps": 60,
            "optimizer.max_step": 1.0,  # the risk study's step limit
            "baselines.budgets": [],
            "loss.risk": "mean",
            "data.train_batch": 16,
        },
        "the mean over 16 fixed arms (the over-fitting study)",
    ),
    "4link-60-cvar-16": (
        "configs/tune-4link.toml",
        {
            **DIAGONAL_START,
            "optimizer.steps": 60,
            "optimizer.max_step": 1.0,  # the risk study's step limit
            "baselines.budgets": [],
            "loss.risk": "cvar",
            "loss.alpha": 0.8,
            "data.train_batch": 16,
        },
        "CVaR of the worst 20 % of 16 fixed arms",
    ),
    "4link-60-smoothmax-16": (
        "configs/tune-4link.toml",
        {
            **DIAGONAL_START,
            "optimizer.steps": 60,
            "optimizer.max_step": 1.0,  # the risk study's step limit
            "baselines.budgets": [],
            "loss.risk": "smoothmax",
            "loss.temperature": 0.01,
            "data.train_batch": 16,
        },
        "smooth max at T = 0.01 over 16 fixed arms (the loss's scale is 0.02)",
    ),
    "4link-60-mean-32": (
        "configs/tune-4link.toml",
        {
            **DIAGONAL_START,
            "optimizer.steps": 60,
            "optimizer.max_step": 1.0,  # the risk study's step limit
            "baselines.budgets": [],
            "loss.risk": "mean",
            "data.train_batch": 32,
        },
        "the mean over 32 fixed arms",
    ),
    "4link-60-cvar-32": (
        "configs/tune-4link.toml",
        {
            **DIAGONAL_START,
            "optimizer.steps": 60,
            "optimizer.max_step": 1.0,  # the risk study's step limit
            "baselines.budgets": [],
            "loss.risk": "cvar",
            "loss.alpha": 0.8,
            "data.train_batch": 32,
        },
        "CVaR of the worst 20 % of 32 fixed arms",
    ),
    "4link-60-mean-16-fresh": (
        "configs/tune-4link.toml",
        {
            **DIAGONAL_START,
            "optimizer.steps": 60,
            "optimizer.max_step": 1.0,  # the risk study's step limit
            "baselines.budgets": [],
            "loss.risk": "mean",
            "data.train_batch": 16,
            "data.fresh": True,
        },
        "the mean over a fresh draw of 16 arms per step (the gradient alone)",
    ),
}

# The 4-link runs without the sliding surface's margin (configs/tune-4link.toml's
# sigma_weight), as that config was before it: the rare held-out arms that lose
# the sliding mode (docs/tuning.md).
NO_SIGMA = {"loss.sigma_weight": 0.0}
for _name in (
    "4link",
    "4link-60-mean-16",
    "4link-60-cvar-16",
    "4link-60-mean-32",
    "4link-60-cvar-32",
    "4link-60-mean-16-fresh",
    "4link-max-step-1",
    "4link-diagonal-start",
):
    _config, _overrides, _what = VARIANTS[_name]
    VARIANTS[f"{_name}-no-sigma"] = (
        _config,
        {**_overrides, **NO_SIGMA},
        f"{_what}, without the sliding surface's margin (sigma_weight = 0)",
    )

# The point each method returns: configs/tune-4link.toml picks it on 256 validation
# arms ([tuning.data] validation_batch), configs/tune.toml takes the lowest training
# loss's. Every other run keeps the lowest training loss's point, as they were
# measured; "4link-no-validation" is the shipped 4-link config so, and
# "2link-validation" the shipped 2-link config picked on validation arms.
NO_VALIDATION = {"data.validation_batch": 0}
for _name in list(VARIANTS):
    _config, _overrides, _what = VARIANTS[_name]
    if _name != "4link":
        VARIANTS[_name] = (_config, {**_overrides, **NO_VALIDATION}, _what)
VARIANTS["4link-no-validation"] = (
    "configs/tune-4link.toml",
    NO_VALIDATION,
    "the shipped 4-link config, its point the lowest training loss's (no validation arms)",
)
VARIANTS["2link-validation"] = (
    "configs/tune.toml",
    {"data.validation_batch": 256, "data.validation_seed": 2},
    "the shipped 2-link config, its point picked on 256 validation arms (as"
    " configs/tune-4link.toml's)",
)


def load(config: str, overrides: dict):
    """The config with ``overrides`` applied: dotted [tuning] keys, and ``start.NAME``
    keys, which replace the tuned controller's starting gain NAME."""
    import tomllib

    from jgsmc import config as C

    path = ROOT / config
    doc = tomllib.loads(path.read_text())
    starts = {k.removeprefix("start."): v for k, v in overrides.items() if k.startswith("start.")}
    overrides = {k: v for k, v in overrides.items() if not k.startswith("start.")}
    if starts:
        label = doc["tuning"]["controller"]
        (tuned,) = [c for c in doc["controller"] if c["name"] == label]
        tuned["gains"] |= starts
    cfg = C.config_from_dict(doc, path)
    tuning = copy.deepcopy(cfg.sections["tuning"])
    for key, value in overrides.items():
        *path, last = key.split(".")
        t = tuning
        for p in path:
            t = t.setdefault(p, {})
        t[last] = value
    return cfg.with_section("tuning", tuning)


def optimizer(settings, steps: int | None = None):
    """The config's optimiser for a run of ``steps`` (default the config's)."""
    from tuning.optimize import make_optimizer

    return make_optimizer(settings.optim, steps or settings.loop.steps)


def fresh_gradient(problem, settings) -> dict:
    """The gradient alone on fresh training draws, picked on validation arms."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from tuning.optimize import Batches, as_weight, tune
    from tuning.params import unconstrain
    from tuning.problem import datasets, objective

    vg, evaluate = objective(problem, settings.loss, settings.checkpoint)
    train, test = datasets(problem, settings.data)
    sample = jax.jit(problem.sampler.sample, static_argnums=1)
    validation = sample(jax.random.key(2), 64)
    lam = as_weight(settings.loss.effort_weight)
    theta0 = jnp.asarray(unconstrain(problem.gm))
    t = time.perf_counter()
    opt, batches = optimizer(settings), Batches(train, test=validation, fresh=settings.data.fresh)
    result = tune(vg, evaluate, theta0, opt, settings.loop, batches, lam=lam)
    wall = time.perf_counter() - t
    doc = {}
    for name, theta in (("gradient", result.best_theta), ("start", theta0)):
        _, aux = evaluate(jnp.asarray(theta), test, lam)
        per = np.asarray(aux.per_sample, np.float64)
        doc[name] = {
            "test": float(np.mean(per)),
            "test_median": float(np.median(per)),
            "test_worst": float(np.max(per)),
            "test_per_arm": per.tolist(),
        }
    doc["gradient"] |= {
        "best_validation": result.best_loss,
        "wall": wall,
        "evaluations": len(result.history),
        "rejected": [h["step"] for h in result.history if not h["accepted"]],
    }
    return doc


def prepared(name: str, **extra):
    """(settings, problem) of a named run, checked as ``jgsmc compare`` reads them (the
    command's size and time guards aside); ``extra``: more [tuning] keys (``dt``, say)."""
    from jgsmc import config as C

    config, overrides = VARIANTS[name][:2]
    cfg = load(config, overrides | extra)
    settings = C.parse_tuning(cfg)
    C.apply_precision(cfg)
    return settings, C.build_problem(cfg, settings)


def worst_arm(name: str, steps: int) -> None:
    """The gradient's best point after ``steps`` steps, and its worst held-out arm
    over the config's ``test_draws`` held-out draws."""
    import jax.numpy as jnp
    import numpy as np

    from jgsmc.integrators import REAL_AXIS_LIMIT
    from tuning.loss import start_rates
    from tuning.optimize import Batches, as_weight, tune
    from tuning.params import constrain, unconstrain
    from tuning.problem import datasets, held_out_draws, objective, validation_set

    settings, problem = prepared(name)
    loop = settings.loop._replace(steps=steps)
    vg, evaluate = objective(problem, settings.loss, settings.checkpoint)
    train, test = datasets(problem, settings.data._replace(fresh=False))
    lam = as_weight(settings.loss.effort_weight)
    theta0 = jnp.asarray(unconstrain(problem.gm))
    validation = validation_set(problem, settings.data)  # picked as jgsmc compare picks
    batches = Batches(train, validation=validation)
    result = tune(vg, evaluate, theta0, optimizer(settings, steps), loop, batches, lam=lam)
    theta = jnp.asarray(result.best_theta)
    draws = held_out_draws(problem, settings.data, test)
    auxes = [evaluate(theta, d, lam)[1] for d in draws]
    worst = [float(np.max(a.per_sample)) for a in auxes]
    k = int(np.argmax(worst))
    batch, aux = draws[k], auxes[k]
    per = np.asarray(aux.per_sample)
    arm = int(per.argmax())
    gains = constrain(problem.gm, theta)
    limit = REAL_AXIS_LIMIT["rk4"] / problem.task.sim.dt

    def rates(b):
        return np.asarray(start_rates(problem.task, gains, b)) / limit

    print(
        f"{name} after {steps} steps: training {result.best_loss:.8g}; held-out worst arm"
        f" per draw {np.round(worst, 4).tolist()} (the first is the test set)"
    )
    print(
        f"  the worst: draw {k}, arm {arm}, loss {per[arm]:.6g} (its draw's mean"
        f" {per.mean():.6g}; {int(aux.diverged)} diverged), tracking"
        f" {float(aux.tracking[arm]):.6g}, effort {float(aux.effort[arm]):.6g}"
    )
    payload = getattr(batch.uncertainty, "payload", None)
    if payload is not None:
        print(
            f"  its payload {float(np.asarray(payload)[arm]):.4g} kg; the training arms'"
            f" largest {float(np.max(np.asarray(train(0).uncertainty.payload))):.4g} kg"
        )
    print("  gains:", {g: np.round(np.asarray(v), 4).tolist() for g, v in gains._asdict().items()})
    print("  loop rates / RK4's limit, the worst arm:", np.round(rates(batch)[arm], 3).tolist())
    print(
        "  loop rates / RK4's limit, most over the training arms:",
        np.round(rates(train(0)).max(0), 3).tolist(),
    )
    layer = surface_in_layers(problem, gains)
    print(
        f"  most ||sigma|| / zeta: the worst arm {float(layer(batch)[arm]):.3g},"
        f" over the training arms {float(layer(train(0)).max()):.3g}"
    )
    # The same arm at a quarter of the time step: the same tracking and effort are
    # the arm's, not RK4's (a loop past its stability limit would change with dt).
    # (Not the per-arm loss: the margin term scales with dt.)
    _, fine = prepared(name, dt=problem.task.sim.dt / 4)
    _, fine_eval = objective(fine, settings.loss, settings.checkpoint)
    f = fine_eval(theta, batch, lam)[1]
    print(
        f"  the worst arm at dt / 4: tracking {float(f.tracking[arm]):.6g}, effort"
        f" {float(f.effort[arm]):.6g} (at dt: {float(aux.tracking[arm]):.6g},"
        f" {float(aux.effort[arm]):.6g})"
    )


def held_out_path(name: str, steps: int) -> None:
    """The gradient run of ``name`` for ``steps`` steps, and after every
    ``test_every`` evaluations its best training point so far: that point's
    training loss, its score on the validation arms (the config's, else 256 of
    seed 2) and on 256 of seed 3, its held-out mean, and its worst arm on the
    test set, as the median over the held-out draws and over all of them.
    Where the training loss still falls and the held-out loss rises, a point
    picked on the training loss is over-fitted."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from tuning.budgets import best_prefix
    from tuning.optimize import Batches, as_weight, tune
    from tuning.params import unconstrain
    from tuning.problem import datasets, held_out_draws, objective

    settings, problem = prepared(name)
    loop = settings.loop._replace(steps=steps)
    vg, evaluate = objective(problem, settings.loss, settings.checkpoint)
    train, test = datasets(problem, settings.data._replace(fresh=False))
    draws = held_out_draws(problem, settings.data, test)
    sample = jax.jit(problem.sampler.sample, static_argnums=1)
    data = settings.data
    seeds = (data.validation_seed if data.validation_batch else 2, 3)
    size = data.validation_batch or 256
    others = [sample(jax.random.key(s), size) for s in seeds]
    lam = as_weight(settings.loss.effort_weight)
    points = []

    def recorded(theta, scenarios, lam):
        points.append(np.asarray(theta, np.float64))
        return vg(theta, scenarios, lam)

    theta0 = jnp.asarray(unconstrain(problem.gm))
    result = tune(
        recorded, evaluate, theta0, optimizer(settings, steps), loop, Batches(train), lam=lam
    )
    print(
        f"{name}: the best training point after every {loop.test_every} evaluations;"
        f" validation on {size} arms of seeds {seeds[0]} and {seeds[1]}"
    )
    print(
        "evals  training    valid[s0]   valid[s1]   held-out mean  test worst  median worst"
        "  worst of all"
    )
    for n in range(1, len(points) + 1):
        if n % loop.test_every and n != len(points):
            continue
        best, theta = best_prefix(result, points, n)  # as jgsmc compare takes it
        x = jnp.asarray(theta)
        per = [np.asarray(evaluate(x, d, lam)[1].per_sample) for d in draws]
        worst, mean = [float(np.max(p)) for p in per], float(np.mean(per[0]))
        valid = [float(evaluate(x, o, lam)[0]) for o in others]
        print(
            f"{n:5d}  {best:.8f}  {valid[0]:.8f}  {valid[1]:.8f}  {mean:.8f}     "
            f"{worst[0]:.8f}  {float(np.median(worst)):.8f}    {max(worst):.8f}",
            flush=True,
        )


def surface_in_layers(problem, gains):
    """batch -> each arm's largest ||sigma|| / zeta over its rollout (saved every 5
    steps): past 1 the sliding surface has left GSMC's boundary layer (Eq. 18)."""
    import jax
    import jax.numpy as jnp

    from jgsmc.scan import rollout
    from jgsmc.sim import SaveAt

    sim = problem.task.sim._replace(save=SaveAt(5))

    def one(scn):
        r = rollout(problem.task.plant, problem.task.controller, gains, scn, sim)
        return jnp.max(jnp.linalg.norm(r.traj.surface, axis=-1)) / gains.zeta

    return jax.jit(jax.vmap(one))


def redraw(name: str, seeds: list[int]) -> None:
    """Each method's final gains of a finished run on fresh held-out draws: how much
    the worst arm, and which method has the lower one, depend on the 256 arms drawn."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from tuning.optimize import as_weight
    from tuning.params import unconstrain
    from tuning.problem import objective

    doc = json.loads((OUT / name / "compare.json").read_text())
    settings, problem = prepared(name)
    _, evaluate = objective(problem, settings.loss, settings.checkpoint)
    sample = jax.jit(problem.sampler.sample, static_argnums=1)
    lam = as_weight(settings.loss.effort_weight)
    like = problem.gm.unravel(jnp.asarray(problem.gm.base))  # the start, as a gains tuple
    methods = [m for m in ("gradient", "cma-es") if m in doc]
    thetas = {
        m: jnp.asarray(unconstrain(problem.gm, like._replace(**doc[m]["gains"]))) for m in methods
    }
    print(f"{name}: each method's final gains on {settings.data.test_batch} held-out arms")
    for seed in seeds:
        test = sample(jax.random.key(seed), settings.data.test_batch)
        row = {}
        for m, theta in thetas.items():
            per = np.asarray(evaluate(theta, test, lam)[1].per_sample, np.float64)
            row[m] = (per.mean(), per.max())
        text = ", ".join(f"{m} mean {v[0]:.8g} worst {v[1]:.8g}" for m, v in row.items())
        lower = min(row, key=lambda m: row[m][1])
        print(f"  seed {seed}: {text}; lower worst: {lower}")


def run_one(name: str, force: bool) -> None:
    from tuning.compare import run_comparison

    config, overrides, what = VARIANTS[name]
    out = OUT / name
    if (out / "compare.json").is_file() and not force:
        print(f"{name}: done already ({out / 'compare.json'})", file=sys.stderr)
        return
    print(f"{name}: {config} {overrides}: {what}", file=sys.stderr)
    settings, problem = prepared(name)
    t = time.perf_counter()
    if settings.data.fresh:
        doc = fresh_gradient(problem, settings)
    else:
        doc = run_comparison(problem, settings, log=lambda s: print(f"  {s}", file=sys.stderr))
    doc["study"] = {"name": name, "config": config, "overrides": overrides, "what": what}
    doc["study"]["wall_s"] = time.perf_counter() - t
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.json").write_text(json.dumps(finite_or_none(doc), indent=2) + "\n")
    plot(out, f"{name}: {config}", out)
    print(f"{name}: {summary_line(doc)}", file=sys.stderr)


def finite_or_none(obj):
    """NaN and inf as null, as ``jgsmc compare`` writes compare.json (strict JSON)."""
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {k: finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [finite_or_none(v) for v in obj]
    return obj


def plot(run: Path, title: str, out: Path) -> None:
    """``jgsmc plot RUN --title TITLE --out OUT``: a compare run's ecdf.png, and its
    compare.png if it has the baselines' curves, drawn by the command."""
    import os
    import subprocess

    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])
    )
    cmd = [sys.executable, "-m", "jgsmc", "plot", str(run), "--title", title]
    if out != run:
        cmd += ["--out", str(out), "--force"]
    subprocess.run(cmd, check=True, env=env, stdout=subprocess.DEVNULL)


def figures(names: list[str], out: Path) -> None:
    import shutil
    import tempfile

    out.mkdir(parents=True, exist_ok=True)
    for name in names:
        doc = json.loads((OUT / name / "compare.json").read_text())
        config = doc["study"]["config"]
        keys = ("risk", "train_batch", "fresh")
        changed = {k.split(".")[-1]: v for k, v in doc["study"]["overrides"].items()}
        changed = ", ".join(f"{k} = {v}" for k, v in changed.items() if k in keys)
        title = f"{name}: {config}" + (f" with {changed}" if changed else "")
        with tempfile.TemporaryDirectory() as tmp:
            plot(OUT / name, title, Path(tmp))
            for kind in ("ecdf", "compare"):
                if (Path(tmp) / f"{kind}.png").is_file():
                    shutil.move(Path(tmp) / f"{kind}.png", out / f"{kind}-{name}.png")
        print(f"{name}: {out / f'ecdf-{name}.png'}", file=sys.stderr)


def summary_line(doc: dict) -> str:
    parts = []
    for name in ("start", "gradient", "cma-es"):
        d = doc.get(name)
        if d:
            train = f"train {d['best']:.6g}, " if "best" in d else ""
            parts.append(
                f"{name}: {train}held out mean {d['test']:.5g} median {d['test_median']:.5g} "
                f"worst {d['test_worst']:.4g}"
            )
    return "; ".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    ap.add_argument("names", nargs="*", help="runs of VARIANTS, in order")
    ap.add_argument("--list", action="store_true", help="the runs and what each tests")
    ap.add_argument("--summary", action="store_true", help="one line per finished run")
    ap.add_argument("--force", action="store_true", help="rerun runs that finished")
    ap.add_argument("--figures", metavar="DIR", help="draw the named runs' figures into DIR")
    ap.add_argument("--worst-arm", type=int, metavar="N", help="the named runs' point at N steps")
    ap.add_argument(
        "--path", type=int, metavar="N", help="held-out losses along N steps of the gradient run"
    )
    ap.add_argument(
        "--redraw",
        type=int,
        nargs="+",
        metavar="SEED",
        help="the named finished runs' final gains on held-out draws of these seeds",
    )
    args = ap.parse_args(argv)
    if args.list:
        for name, (config, overrides, what) in VARIANTS.items():
            print(f"{name}: {config} {json.dumps(overrides)}: {what}")
        return 0
    if args.summary:
        for name in VARIANTS:
            path = OUT / name / "compare.json"
            if path.is_file():
                print(f"{name}: {summary_line(json.loads(path.read_text()))}")
        return 0
    unknown = [n for n in args.names if n not in VARIANTS]
    if unknown:
        ap.error(f"unknown runs {unknown}; --list shows them")
    if args.figures:
        figures(args.names, Path(args.figures))
        return 0
    if args.names:  # XLA:CPU's loops as jgsmc compare runs them, set before JAX starts
        from jgsmc.config import xla_loops

        xla_loops.apply("compare", ROOT / VARIANTS[args.names[0]][0])
    for name in args.names:
        if args.worst_arm:
            worst_arm(name, args.worst_arm)
        elif args.path:
            held_out_path(name, args.path)
        elif args.redraw:
            redraw(name, args.redraw)
        else:
            run_one(name, args.force)
    return 0


if __name__ == "__main__":
    sys.exit(main())
