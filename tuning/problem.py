"""The tuning problem: one controller's gains, the loss of its rollouts over sampled
arms, the data it is tuned, checked and judged on, and the call that tunes it.

``make_problem`` assembles a ``Problem`` from library objects (a controller spec,
the plant, the sampler of uncertain scenarios, the simulation); ``objective``
gives its jitted loss and gradient, ``datasets`` / ``validation_set`` /
``held_out_draws`` its arms, and ``solve`` runs ``tuning.optimize.tune`` on them.
``TuningSettings`` holds what a config's ``[tuning]`` section says; the
config package (``jgsmc.config.tuning``) reads and checks that section and calls these.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

from jgsmc.distributions import varying as varying_leaves
from jgsmc.sim import Checkpoint, Sim
from tuning.loss import EACH_STEP, LossSpec, Task, make_loss
from tuning.optimize import (
    Batches,
    LoopSpec,
    OptimSpec,
    make_gradient,
    make_optimizer,
    training_batches,
    tune,
)
from tuning.params import GainMap, gain_map, unconstrain


class DataSpec(NamedTuple):
    """train_batch: samples per step; test_batch: held-out samples; seeds of each draw;
    test_draws: how many held-out draws of test_batch arms ``jgsmc compare`` judges
    each method's worst arm on (the first is the test set); validation_batch: arms
    (of their own seed, validation_seed) the tuned point is picked on (0: the
    lowest training loss's point)."""

    train_batch: int = 16
    test_batch: int = 256
    fresh: bool = False
    seed: int = 0
    test_seed: int = 1
    test_draws: int = 1
    validation_batch: int = 0
    validation_seed: int = 2


class BaselineSpec(NamedTuple):
    """CMA-ES's initial step size and population (0: cma's default); random search's
    spread and population (0: no random search); all in theta units (log-gains for the
    'log' map). budgets: the optimiser step counts (each <= steps) at which ``jgsmc
    compare`` also reports the comparison as if the run had stopped there (those
    below the steps the gradient ran; empty: only at its end). cma_seeds: how many
    CMA-ES runs, from seeds ``data.seed``, ``data.seed + 1``, ...: the first is the
    comparison's; with more, each budget also gets every run's held-out results
    and their median (CMA-ES is random: one run is one draw of its result)."""

    sigma0: float = 0.5
    popsize: int = 0
    random_scale: float = 1.0
    random_popsize: int = 16
    budgets: tuple = ()
    cma_seeds: int = 1


class ParetoSpec(NamedTuple):
    """lambdas: effort weights swept; controllers: [[controller]] names; mode: how."""

    lambdas: tuple = (0.0, 1e-4, 1e-3, 1e-2)
    controllers: tuple = ()
    mode: str = "vmap"
    steps: int = 0  # 0: the optimizer's steps


class AdversarySpec(NamedTuple):
    """``[tuning.adversary]``, read with ``[tuning.loss] risk = "worst"`` (min-max
    tuning, ``tuning.minmax``). arms: adversarial arms kept in the training set;
    every: gain steps between refreshes; starts, steps: each refresh's search
    (the kept arms are the first starts, the rest drawn from the sampler);
    learning_rate: the search's Adam step in unit coordinates of the box;
    weight: the adversaries' share w of the loss (0 < w < 1); objective: what
    the search maximises, 'loss' (the per-arm tuning loss's tracking, effort,
    chattering and torque terms) or a ``Metrics`` field (per-joint fields: the
    worst joint); seed: the fresh starts' draws."""

    arms: int = 4
    every: int = 10
    starts: int = 8
    steps: int = 10
    learning_rate: float = 0.05
    weight: float = 0.5
    objective: str = "loss"
    seed: int = 0


class TuningSettings(NamedTuple):
    """What a config's ``[tuning]`` section says. optim: the optimiser
    (``make_optimizer``); loop: how long to run and when to test; checkpoint:
    reverse mode's ``jgsmc.Checkpoint`` for every rollout of the gradient."""

    controller: str
    dt: float
    horizon: float
    steps: int
    transform: str
    frozen: tuple
    bounds: dict
    loss: LossSpec
    optim: OptimSpec
    data: DataSpec
    distributions: dict
    baselines: BaselineSpec
    pareto: ParetoSpec
    loop: LoopSpec = LoopSpec()
    checkpoint: Checkpoint = EACH_STEP
    adversary: AdversarySpec = AdversarySpec()


class Problem(NamedTuple):
    """One controller's tuning problem: spec (``ControllerSpec``, the start), its
    ``GainMap``, the ``tuning.loss.Task`` (plant, law, simulation), and the sampler
    of uncertain scenarios."""

    spec: Any
    gm: GainMap
    task: Task
    sampler: Any


def make_problem(
    spec, plant, sampler, sim: Sim, *, frozen=(), bounds=None, transform: str = "log"
) -> Problem:
    """The tuning problem of one controller.

    Args:
      spec: the controller to tune and its starting gains (anything with ``label``,
        ``law``, ``controller`` and ``gains``, as ``jgsmc.config.ControllerSpec``).
      plant: the plant its rollouts simulate.
      sampler: the ``jgsmc.distributions.Sampler`` of uncertain scenarios.
      sim: the rollouts' ``Sim`` (dt, steps, solver, control, divergence bound).
      frozen: gain names or entries held fixed (``tuning.params.gain_map``).
      bounds: name or entry -> (lower, upper) (``tuning.params.gain_map``).
      transform: 'log' or 'softplus' (``tuning.params.gain_map``).

    Returns:
      A ``Problem``; the gain map raises ``ValueError`` naming a bad entry.
    """
    gm = gain_map(spec.gains, frozen=frozen, bounds=bounds or {}, transform=transform)
    return Problem(spec, gm, Task(plant, spec.controller, sim), sampler)


def bounds_for(settings: TuningSettings, spec) -> dict:
    """The [tuning.bounds] entries that name this law's gains (others are for other laws)."""
    fields = set(spec.gains._fields)
    return {k: v for k, v in settings.bounds.items() if k.split("[")[0] in fields}


def diagonal_start_note(problem: Problem) -> str | None:
    """A line for the user where GSMC's gamma and kappa start equal on a joint and
    both are free, else None. The ideal controller's error loop e'' + (gamma +
    kappa) e' + gamma kappa e = 0 (Eq. 6 with Baumgarte's kappa) depends on them only
    through their sum and product, so the loss is symmetric in them and its gradient
    along gamma - kappa is zero on gamma = kappa: a gradient tuner never leaves it."""
    gm = problem.gm
    entry = dict(zip(gm.names, zip(gm.base, gm.free, strict=True), strict=True))
    joints = []
    for name in gm.names:
        if name.startswith("gamma"):
            partner = entry.get("kappa" + name[len("gamma") :])
            if partner and entry[name][1] and partner[1] and entry[name][0] == partner[0]:
                joints.append(int(name[len("gamma[") : -1]) + 1 if "[" in name else 1)
    if not joints:
        return None
    where = "joint " if len(joints) == 1 else "joints "
    return (
        f"gamma = kappa at the start on {where}{', '.join(map(str, joints))}: the loss "
        "depends on them only through their sum and product, so the gradient keeps them "
        "equal; to search off that line, start them apart (e.g. gamma = 4, kappa = 6.25; "
        "docs/tuning.md, 'Where the gradient starts')"
    )


def datasets(problem: Problem, data: DataSpec):
    """(train, test): step -> training batch (fixed or fresh per ``data.fresh``), and
    the held-out test batch, drawn from their own seeds."""
    sample = jax.jit(problem.sampler.sample, static_argnums=1)
    train = training_batches(sample, jax.random.key(data.seed), data.train_batch, data.fresh)
    return train, sample(jax.random.key(data.test_seed), data.test_batch)


def validation_set(problem: Problem, data: DataSpec):
    """The ``data.validation_batch`` arms the tuned point is picked on, from
    ``validation_seed``; None without them."""
    if not data.validation_batch:
        return None
    sample = jax.jit(problem.sampler.sample, static_argnums=1)
    return sample(jax.random.key(data.validation_seed), data.validation_batch)


def held_out_draws(problem: Problem, data: DataSpec, test) -> list:
    """``data.test_draws`` held-out batches of ``data.test_batch`` arms: ``test``
    (``datasets``' test set), then draws from keys folded off ``test_seed`` (never
    the training key's stream, whatever the seeds)."""
    sample = jax.jit(problem.sampler.sample, static_argnums=1)
    key = jax.random.key(data.test_seed)
    return [test] + [
        sample(jax.random.fold_in(key, k), data.test_batch) for k in range(1, data.test_draws)
    ]


def objective(problem: Problem, loss: LossSpec, checkpoint: Checkpoint = EACH_STEP):
    """(value_and_grad, evaluate): the jitted gradient, its rollouts checkpointed as
    ``checkpoint`` says (``TuningSettings.checkpoint``), and the forward loss, with
    the leaves the sampler does not draw passed once (``varying``)."""
    vg = make_gradient(problem.task, problem.gm, loss, checkpoint, varying(problem))
    return vg, jax.jit(forward_loss(problem, loss))


def with_solver(problem: Problem, method: str) -> Problem:
    """``problem`` with its rollouts' RK4 run as ``method`` ('rk4': the stages
    unrolled, 'rk4-loop': as a loop; the same method, equal to rounding)."""
    sim = problem.task.sim
    sim = sim._replace(solver=sim.solver._replace(method=method))
    return problem._replace(task=problem.task._replace(sim=sim))


def varying(problem: Problem):
    """Which leaves of the problem's batches differ between arms
    (``jgsmc.distributions.varying`` of its sampler)."""
    return varying_leaves(problem.sampler)


def forward_loss(problem: Problem, loss: LossSpec):
    """The (unjitted) batch loss of ``problem``, shared leaves passed once."""
    return make_loss(problem.task, problem.gm, loss, varying=varying(problem))


def solve(problem: Problem, settings: TuningSettings, *, lam=None, **options):
    """Tune ``problem`` as ``settings`` say (effort weight ``lam``, default the
    config's); options go to ``tuning.optimize.tune`` (resume_from, on_step,
    on_snapshot, log)."""
    vg, evaluate = objective(problem, settings.loss, settings.checkpoint)
    train, test = datasets(problem, settings.data)
    batches = Batches(train, test, validation_set(problem, settings.data), settings.data.fresh)
    lam = settings.loss.effort_weight if lam is None else lam
    opt = make_optimizer(settings.optim, settings.loop.steps)
    theta0 = unconstrain(problem.gm)
    record = snapshot_settings(settings)
    loop = settings.loop
    return tune(vg, evaluate, theta0, opt, loop, batches, lam=lam, settings=record, **options)


def snapshot_settings(settings: TuningSettings) -> dict:
    """What a snapshot of ``solve`` records of the settings, and a resume must match:
    the optimiser, the training data and the gradient's checkpointing."""
    return {
        "optimizer": settings.optim._asdict(),
        "data": settings.data._asdict(),
        "checkpoint": settings.checkpoint._asdict(),
    }


__all__ = [
    "AdversarySpec",
    "BaselineSpec",
    "DataSpec",
    "ParetoSpec",
    "Problem",
    "TuningSettings",
    "bounds_for",
    "datasets",
    "diagonal_start_note",
    "forward_loss",
    "held_out_draws",
    "make_problem",
    "objective",
    "snapshot_settings",
    "solve",
    "validation_set",
    "varying",
    "with_solver",
]
