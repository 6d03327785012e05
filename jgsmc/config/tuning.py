"""The ``[tuning]`` section of a config: validated, then built into a tuning problem.

``parse_tuning`` is pure Python (no JAX arrays) and raises ``ConfigError`` naming
the dotted field; ``build_problem`` turns it, with the config's plant, scenario
and ``[[controller]]`` tables, into the library's ``tuning.problem.Problem``
(``make_problem``), which ``tuning.problem.solve`` tunes. The keys, their
defaults and meanings are shown, commented, in configs/tune.toml.
"""

from __future__ import annotations

from jgsmc.config.adversary import parse_adversary
from jgsmc.config.errors import ConfigError, config_errors
from jgsmc.config.fields import Field, check_keys, choice, integer, number, table
from jgsmc.config.limits import check_seed, check_steps
from jgsmc.config.load import check_torque_lag
from jgsmc.config.noise import measurement_noise
from jgsmc.controllers.base import HasLoopRates
from jgsmc.sim import Checkpoint, Sim
from tuning.loss import EFFORT, RISKS, TRACKING, LossSpec
from tuning.optimize import OPTIMIZERS, SCHEDULES, LoopSpec, OptimSpec
from tuning.params import TRANSFORMS
from tuning.problem import (
    BaselineSpec,
    DataSpec,
    ParetoSpec,
    Problem,
    TuningSettings,
    bounds_for,
    make_problem,
)

_POS, _NONNEG = Field(False, bound="> 0"), Field(False, bound=">= 0")
_ANY_POS = Field(False, bound="> 0", finite=False)  # may be inf


MAX_TEST_DRAWS = 100


def parse_tuning(cfg) -> TuningSettings:
    """Read ``cfg.sections['tuning']`` (defaults filled in)."""
    if "tuning" not in cfg.sections:
        raise ConfigError(
            "tuning", "section is missing", "add a [tuning] table (see configs/tune.toml)"
        )
    t = table(cfg.sections, "tuning")
    keys = (
        "controller",
        "dt",
        "horizon",
        "transform",
        "frozen",
        "bounds",
        "loss",
        "optimizer",
        "data",
        "distributions",
        "baselines",
        "pareto",
        "adversary",
    )
    check_keys(t, keys, "tuning")
    names = cfg.controller_names
    label = choice(t.get("controller", names[0]), "tuning.controller", names)
    law = next(c["law"] for c in cfg.controllers if c["name"] == label)
    if not next(c["gains"] for c in cfg.controllers if c["name"] == label):
        raise ConfigError(
            "tuning.controller",
            f"{label}'s law '{law}' has no gains: there is nothing to tune",
            "choose a controller with gains (gsmc, smc, robust, ctc_pd, ideal)",
        )
    dt = number(t.get("dt", cfg.simulation.dt), "tuning.dt", _POS)
    horizon = number(t.get("horizon", cfg.simulation.horizon), "tuning.horizon", _POS)
    check_steps(horizon / dt, dt, horizon, "tuning.horizon")
    check_torque_lag(cfg.scenario["torque_lag"], dt, "tuning.dt")
    steps = round(horizon / dt)
    if steps < 1 or abs(horizon / dt - steps) > 1e-9 * steps:
        raise ConfigError(
            "tuning.horizon",
            f"{horizon} s is not a whole number of dt = {dt} s",
            "make horizon a multiple of dt",
        )
    frozen = t.get("frozen", [])
    if not isinstance(frozen, list) or not all(isinstance(x, str) for x in frozen):
        raise ConfigError(
            "tuning.frozen",
            f"is {frozen!r}, expected a list of gain names",
            'write e.g. frozen = ["kappa", "rho[1]"]',
        )
    dists = t.get("distributions", cfg.sections.get("montecarlo", {}).get("distributions"))
    if not dists:
        raise ConfigError(
            "tuning.distributions",
            "is missing: nothing to sample the scenarios from",
            "add a [tuning.distributions] table (see configs/tune.toml)",
        )
    optim, loop, remat = _optim(table(t, "optimizer", "tuning", required=False))
    settings = TuningSettings(
        controller=label,
        dt=dt,
        horizon=horizon,
        steps=steps,
        transform=choice(t.get("transform", "log"), "tuning.transform", TRANSFORMS),
        frozen=tuple(frozen),
        bounds=table(t, "bounds", "tuning", required=False),
        loss=_loss(table(t, "loss", "tuning", required=False), horizon),
        optim=optim,
        data=_data(table(t, "data", "tuning", required=False)),
        distributions=dists,
        baselines=_baselines(table(t, "baselines", "tuning", required=False)),
        pareto=_pareto(table(t, "pareto", "tuning", required=False), names),
        loop=loop,
    )
    adversary = table(t, "adversary", "tuning", required=False)
    settings = settings._replace(adversary=parse_adversary(adversary, settings))
    segment = _remat(remat["remat"], steps, settings.loss)
    if remat["remat_stages"] and cfg.simulation.solver.method != "rk4-loop":
        raise ConfigError(
            "tuning.optimizer.remat_stages",
            f"checkpoints the stages of solver 'rk4-loop', not '{cfg.simulation.solver.method}'",
            'set [simulation] solver = "rk4-loop", or remat_stages = false',
        )
    return settings._replace(checkpoint=Checkpoint(segment, remat["remat_stages"]))


def _read(t: dict, defaults: dict, where: str, kinds: dict) -> dict:
    """Every key of ``defaults`` from ``t``; kinds: key -> Field | choices | int | bool."""
    check_keys(t, tuple(defaults), where)
    out = {}
    for key, default in defaults.items():
        v, path, kind = t.get(key, default), f"{where}.{key}", kinds.get(key)
        if isinstance(kind, Field):
            out[key] = number(v, path, kind)
        elif isinstance(kind, tuple):
            out[key] = choice(v, path, kind)
        elif kind is int:
            out[key] = integer(v, path, minimum=0)
        elif kind is bool:
            if not isinstance(v, bool):
                raise ConfigError(path, f"is {v!r}, expected true or false", "write true or false")
            out[key] = v
        else:
            out[key] = v
    return out


def _loss(t: dict, horizon: float) -> LossSpec:
    kinds = {
        "tracking": TRACKING,
        "effort": EFFORT,
        "risk": RISKS + ("worst",),
        "t_window": _NONNEG,
        "effort_weight": _NONNEG,
        "chattering_weight": _NONNEG,
        "torque_limit": _ANY_POS,
        "torque_weight": _NONNEG,
        "sigma_weight": _NONNEG,
        "sigma_every": int,
        "sigma_margin": _POS,
        "margin_weight": _NONNEG,
        "margin": _POS,
        "alpha": Field(False, bound=">= 0"),
        "temperature": _POS,
    }
    spec = LossSpec(**_read(t, LossSpec()._asdict(), "tuning.loss", kinds))
    if spec.t_window >= horizon:
        raise ConfigError(
            "tuning.loss.t_window",
            f"{spec.t_window} s is not before the horizon {horizon} s",
            "choose 0 <= t_window < horizon",
        )
    if not spec.alpha < 1:
        raise ConfigError(
            "tuning.loss.alpha",
            f"is {spec.alpha}, CVaR needs 0 <= alpha < 1",
            "e.g. alpha = 0.9 (the worst 10 %)",
        )
    if not spec.margin <= 1:
        raise ConfigError(
            "tuning.loss.margin",
            f"is {spec.margin}, a fraction of RK4's stability limit",
            "choose 0 < margin <= 1, e.g. margin = 0.5",
        )
    if not spec.sigma_margin <= 1:
        raise ConfigError(
            "tuning.loss.sigma_margin",
            f"is {spec.sigma_margin}, a fraction of the boundary layer zeta",
            "choose 0 < sigma_margin <= 1, e.g. sigma_margin = 0.5",
        )
    if spec.sigma_every < 1:
        raise ConfigError("tuning.loss.sigma_every", "must be >= 1", "e.g. sigma_every = 10")
    return spec


def _optim(t: dict) -> tuple[OptimSpec, LoopSpec, dict]:
    """[tuning.optimizer]: the optimiser, the loop, and the raw remat keys."""
    kinds = {
        "name": tuple(OPTIMIZERS),
        "schedule": SCHEDULES,
        "remat": None,  # checked by _remat: false or a segment length
        "remat_stages": bool,
        "learning_rate": _POS,
        "b1": Field(False, bound=">= 0"),
        "b2": Field(False, bound=">= 0"),
        "decay": _POS,
        "clip_norm": _ANY_POS,
        "min_delta": _NONNEG,
        "backoff": Field(False, bound="> 0"),
        "spike": _ANY_POS,
        "regrow": Field(False, bound="> 0"),
        "max_step": _ANY_POS,
        "warmup": int,
        "steps": int,
        "patience": int,
        "max_rejects": int,
        "snapshot_every": int,
        "test_every": int,
    }
    # The TOML says name = "adam"; one table holds the optimiser's, the loop's and
    # the gradient's checkpointing keys.
    optim_keys = OptimSpec()._asdict()
    optim_keys["name"] = optim_keys.pop("optimizer")
    remat_keys = {"remat": 1, "remat_stages": False}
    values = _read(t, optim_keys | LoopSpec()._asdict() | remat_keys, "tuning.optimizer", kinds)
    loop = LoopSpec(**{k: values.pop(k) for k in LoopSpec._fields})
    remat = {k: values.pop(k) for k in remat_keys}
    spec = OptimSpec(optimizer=values.pop("name"), **values)
    for key in ("steps", "snapshot_every", "test_every"):
        if getattr(loop, key) < 1:
            raise ConfigError(f"tuning.optimizer.{key}", "must be >= 1", f"set {key} = 1 or more")
    for key in ("b1", "b2"):
        if not getattr(spec, key) < 1:
            raise ConfigError(
                f"tuning.optimizer.{key}",
                f"is {getattr(spec, key)}, must be < 1",
                "e.g. b1 = 0.9, b2 = 0.999 (Adam's defaults)",
            )
    if not spec.regrow >= 1:
        raise ConfigError(
            "tuning.optimizer.regrow",
            f"is {spec.regrow}, must be >= 1",
            "e.g. regrow = 1.1 (1: a rejection shortens every later step)",
        )
    if not spec.spike > 1:
        raise ConfigError(
            "tuning.optimizer.spike",
            f"is {spec.spike}, must be > 1",
            "e.g. spike = 1000.0 (inf: never reject a finite gradient)",
        )
    if not spec.backoff < 1:
        raise ConfigError(
            "tuning.optimizer.backoff",
            f"is {spec.backoff}, must be in (0, 1)",
            "e.g. backoff = 0.5",
        )
    return spec, loop, remat


def _remat(v, steps: int, loss: LossSpec) -> int:
    """remat: false (0), or a segment length dividing the steps (and a multiple of
    sigma_every when the sigma penalty saves points); the ``Checkpoint.segment``."""
    path, every = "tuning.optimizer.remat", loss.sigma_every if loss.sigma_weight else 1
    if v is False:
        return 0
    if v is True or not isinstance(v, int):
        raise ConfigError(path, f"is {v!r}", "write false or a segment length in steps, e.g. 1")
    if v < 1 or steps % v or (v > 1 and v % every):
        what = f"the {steps} steps" + (f" and a multiple of sigma_every = {every}" * (every > 1))
        raise ConfigError(path, f"{v} is not a divisor of {what}", "use e.g. remat = 1")
    return v


def _data(t: dict) -> DataSpec:
    spec = DataSpec(
        **_read(
            t,
            DataSpec()._asdict(),
            "tuning.data",
            dict.fromkeys(
                (
                    "train_batch",
                    "test_batch",
                    "seed",
                    "test_seed",
                    "test_draws",
                    "validation_batch",
                    "validation_seed",
                ),
                int,
            )
            | {"fresh": bool},
        )
    )
    for key in ("seed", "test_seed", "validation_seed"):
        check_seed(getattr(spec, key), f"tuning.data.{key}")
    if spec.validation_batch < 0:
        raise ConfigError(
            "tuning.data.validation_batch",
            "must be >= 0",
            "set validation_batch = 0 (pick on the training loss) or more",
        )
    for key in ("train_batch", "test_batch", "test_draws"):
        if getattr(spec, key) < 1:
            raise ConfigError(f"tuning.data.{key}", "must be >= 1", f"set {key} = 1 or more")
    if spec.test_draws > MAX_TEST_DRAWS:
        raise ConfigError(
            "tuning.data.test_draws",
            f"is {spec.test_draws}: each draw is judged one after another",
            f"use at most {MAX_TEST_DRAWS}",
        )
    if spec.seed == spec.test_seed:
        raise ConfigError(
            "tuning.data.test_seed",
            "equals seed: the test set would be the training set",
            "give the test set its own seed",
        )
    if spec.validation_batch and spec.validation_seed in (spec.seed, spec.test_seed):
        raise ConfigError(
            "tuning.data.validation_seed",
            f"is {spec.validation_seed}, the seed of the training or the test arms",
            "give the validation arms their own seed",
        )
    return spec


def _baselines(t: dict) -> BaselineSpec:
    kinds = {"sigma0": _POS, "popsize": int, "random_scale": _POS, "random_popsize": int}
    values = _read(t, BaselineSpec()._asdict(), "tuning.baselines", kinds | {"cma_seeds": int})
    if values["cma_seeds"] < 1:
        raise ConfigError(
            "tuning.baselines.cma_seeds",
            f"is {values['cma_seeds']}, expected at least one CMA-ES run",
            "write cma_seeds = 1 (one run) or more",
        )
    budgets = values["budgets"]
    ok = isinstance(budgets, (list, tuple)) and all(
        isinstance(b, int) and not isinstance(b, bool) and b >= 1 for b in budgets
    )
    if not ok:
        raise ConfigError(
            "tuning.baselines.budgets",
            f"is {budgets!r}, expected a list of optimiser step counts >= 1",
            "write e.g. budgets = [60, 120, 240]",
        )
    values["budgets"] = tuple(sorted(set(budgets)))
    return BaselineSpec(**values)


def _pareto(t: dict, names: list[str]) -> ParetoSpec:
    values = _read(
        t,
        ParetoSpec()._asdict(),
        "tuning.pareto",
        {"mode": ("vmap", "sequential"), "steps": int},
    )
    lams = values["lambdas"]
    if not isinstance(lams, (list, tuple)) or not lams:
        raise ConfigError(
            "tuning.pareto.lambdas",
            "expected a non-empty list of weights",
            "write e.g. lambdas = [0.0, 1e-4, 1e-3]",
        )
    values["lambdas"] = tuple(number(x, "tuning.pareto.lambdas", _NONNEG) for x in lams)
    ctrls = values["controllers"] or names
    values["controllers"] = tuple(choice(c, "tuning.pareto.controllers", names) for c in ctrls)
    return ParetoSpec(**values)


def build_problem(cfg, settings: TuningSettings, label: str | None = None) -> Problem:
    """The problem for ``label`` (default: ``settings.controller``); JAX from here on."""
    from jgsmc.config import build as B
    from jgsmc.config.distributions import parse_distributions

    label = label or settings.controller
    spec = next(s for s in B.build_controllers(cfg) if s.label == label)
    sampler = parse_distributions(
        settings.distributions, B.build_scenario(cfg), "tuning.distributions"
    )
    noisy = measurement_noise(cfg.scenario, sampler)
    control = cfg.simulation.control._replace(measurement_noise=noisy)
    sim = Sim(
        settings.dt,
        settings.steps,
        solver=cfg.simulation.solver,
        control=control,
        blowup=B.blowup_bound(cfg),
    )
    with config_errors():
        problem = make_problem(
            spec,
            B.build_plant(cfg),
            sampler,
            sim,
            frozen=settings.frozen if label == settings.controller else (),
            bounds=bounds_for(settings, spec),
            transform=settings.transform,
        )
    _check_problem(problem, settings, label)
    return problem


def _check_problem(problem: Problem, settings: TuningSettings, label: str) -> None:
    """Each law's gains and the loss terms that need what the law has."""
    spec, gm = problem.spec, problem.gm
    if not gm.names:
        raise ConfigError(
            "tuning.pareto.controllers" if label != settings.controller else "tuning.controller",
            f"{label}'s law '{spec.law}' has no gains: there is nothing to tune",
            "choose controllers with gains",
        )
    if gm.size == 0:
        raise ConfigError(
            "tuning.frozen",
            f"freezes every gain of {label} ({', '.join(gm.names)}): there is nothing to tune",
            "leave at least one gain out of frozen",
        )
    if settings.loss.sigma_weight and "zeta" not in spec.gains._fields:
        raise ConfigError(
            "tuning.loss.sigma_weight",
            f"{label} has no boundary layer zeta",
            "set sigma_weight = 0 for laws other than gsmc",
        )
    if settings.loss.margin_weight and not isinstance(spec.controller, HasLoopRates):
        raise ConfigError(
            "tuning.loss.margin_weight",
            f"{label}'s law has no loop rates to keep inside RK4's limit",
            "set margin_weight = 0 for laws other than gsmc",
        )


__all__ = ["MAX_TEST_DRAWS", "build_problem", "parse_tuning"]
