"""Min-max tuning: gain steps against a training set that keeps the worst arms found.

Mean-risk tuning minimises the loss over sampled arms, and the corners of the
uncertainty box, where the worst arm usually sits (docs/worst-case.md), are
almost never sampled. Here the training set is the sampled batch plus ``arms``
adversarial arms found by ``jgsmc.worstcase.search`` at the current gains over
the sampler's support, refreshed every ``every`` gain steps. Each refresh is
warm-started from the arms kept so far (they are the first starts) plus fresh
draws, so an adversary follows the gains instead of starting over.

The loss over the union is a weighted mean of the per-arm tuning loss (the
configured tracking, effort and penalty terms, ``tuning.loss``):

    L(theta) = (1 - w) mean_sampled l(theta, xi) + w mean_adversarial l(theta, xi*)

At a fixed maximiser xi*, the gradient of max_xi l(theta, xi) is the gradient
at xi* (Danskin), so the second term is a step on the worst case; the first
keeps the typical arm in the objective, without which the worst arm's gains
would be bought at any held-out mean. w is the adversaries' share, not the
share of their count, so it does not shrink as the sampled batch grows.

The point returned is scored on what the loss stands for, at each refresh:
there the adversaries were just found at those very gains, so the loss of
that step is comparable between refreshes (within one refresh the arms are
fixed and the loss only falls). The lowest such score's point is returned; a
last refresh after the last step scores the end point too.

The step is the mean-risk tuning's (``tuning.optimize.make_step`` on
``make_optimizer``: the step guard of ``tuning.guard`` takes a non-finite or
exploding step back); the alternation is a Python loop. The optimiser's state
restarts at each refresh: the loss changes there, and L-BFGS's curvature pairs
or Adam's moments measured on the old one do not describe the new one.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jgsmc.sim import Checkpoint, SaveAt
from jgsmc.worstcase import Objective, arm, badness, box, search
from tuning.guard import guard_state
from tuning.loss import LossSpec, effort_term, make_loss, tracking_term
from tuning.optimize import init_state, make_optimizer, make_step
from tuning.params import constrain, unconstrain
from tuning.problem import AdversarySpec, Problem, TuningSettings, datasets, objective, varying


class Round(NamedTuple):
    """One refresh: the gain step it came before, the worst value the search found
    at the gains of that step, the kept arms' values and unit coordinates."""

    step: int
    worst: float
    values: list
    u: list


class MinmaxResult(NamedTuple):
    """As ``tuning.optimize.TuneResult`` (what ``jgsmc tune`` writes from), plus the
    refreshes. best_loss: the returned point's score at its refresh."""

    best_theta: np.ndarray
    best_loss: float
    history: list
    tests: list
    stopped: str
    state: Any
    validations: tuple
    rounds: list


def search_sim(problem: Problem, loss: LossSpec, checkpoint: Checkpoint):
    """The adversary's ``Sim``: the loss's window, no trajectory, the gradient
    checkpointed as the tuning's (``TuningSettings.checkpoint``; none: each step)."""
    ck = checkpoint if checkpoint.segment else Checkpoint(1, stages=checkpoint.stages)
    return problem.task.sim._replace(t_window=loss.t_window, save=SaveAt(None), checkpoint=ck)


@functools.cache
def adversary_objective(name: str, loss: LossSpec, horizon: float) -> Objective:
    """What the adversary maximises: a ``Metrics`` field, or 'loss', the per-arm
    tuning loss's terms that are functions of the arm's rollout (tracking, effort
    at ``loss.effort_weight``, chattering, torque over the limit). The sigma and
    loop-rate penalties are left out: they keep the gains inside the boundary
    layer and RK4's limit, and are no measure of how the arm is tracked.
    Cached: the same object each time, so the search compiles once."""
    if name != "loss":
        return Objective(name)

    def per_arm(m):
        out = tracking_term(m, loss, horizon) + loss.effort_weight * effort_term(m, loss)
        if loss.chattering_weight:
            out = out + loss.chattering_weight * jnp.sum(m.chattering, axis=-1)
        if loss.torque_weight:
            over = jax.nn.relu(m.peak_tau - loss.torque_limit)
            out = out + loss.torque_weight * jnp.sum(over**2, axis=-1)
        return out

    return Objective("loss", of=per_arm)


@functools.cache
def search_optimizer(learning_rate: float) -> optax.GradientTransformation:
    """The search's Adam, one object per step size: the search jits with its
    optimiser static, so a new object per call would compile a new program."""
    return optax.adam(learning_rate)


class Adversary:
    """The search a min-max tuning refreshes its arms with: one optax optimiser
    object for every call, so the search's program compiles once."""

    def __init__(
        self, problem: Problem, loss: LossSpec, checkpoint: Checkpoint, spec: AdversarySpec
    ):
        self.problem, self.spec = problem, spec
        self.sim = search_sim(problem, loss, checkpoint)
        self.objective = adversary_objective(spec.objective, loss, self.sim.horizon)
        self.box = box(problem.sampler)
        self.opt = search_optimizer(spec.learning_rate)
        self.key = jax.random.key(spec.seed)

    def find(self, theta, k: int, init=None):
        """The ``WorstCase`` at gains ``theta`` (draws from fold_in(seed, k))."""
        p, s = self.problem, self.spec
        gains = constrain(p.gm, jnp.asarray(theta))
        return search(
            p.task.plant,
            p.task.controller,
            gains,
            p.sampler,
            self.sim,
            self.objective,
            jax.random.fold_in(self.key, k),
            s.starts,
            s.steps,
            optimizer=self.opt,
            init=init,
        )

    def keep(self, wc, previous=None) -> tuple[np.ndarray, np.ndarray]:
        """(u (arms, d), values (arms,)): the ``arms`` worst final iterates that did
        not diverge (the worst repeated where fewer are finite; ``previous`` kept
        where none is)."""
        trace = np.asarray(wc.trace[-1], np.float64)
        bad = np.asarray(badness(self.objective, trace))
        ok = np.isfinite(bad) & ~np.asarray(wc.diverged)
        if not ok.any():
            if previous is None:
                raise FloatingPointError("every start of the adversary's search diverged")
            return previous
        order = [i for i in np.argsort(-bad, kind="stable") if ok[i]]
        pick = (order * self.spec.arms)[: self.spec.arms]
        return np.asarray(wc.points)[pick], trace[pick]

    def scenarios(self, u):
        """The arms at unit coordinates u (arms, d) as a batched ``Scenario``."""
        return jax.vmap(lambda x: arm(self.problem.sampler.base, self.box, x))(jnp.asarray(u))


def weighted_gradient(problem: Problem, loss: LossSpec, checkpoint: Checkpoint):
    """jitted ``(theta, scenarios, lam, w) -> (sum_i w_i l_i, grad, LossAux)``: the
    per-arm loss (``tuning.loss``, the risk left out) weighted per arm, its
    rollouts checkpointed as ``checkpoint`` says (reverse mode)."""
    mean = loss._replace(risk="mean")
    f = make_loss(problem.task, problem.gm, mean, checkpoint=checkpoint, varying=varying(problem))

    def weighted(theta, scenarios, lam, w):
        _, aux = f(theta, scenarios, lam)
        return jnp.sum(w * aux.per_sample), aux

    vg = jax.value_and_grad(weighted, has_aux=True)

    def g(theta, scenarios, lam, w):
        (value, aux), grad = vg(theta, scenarios, lam, w)
        return value, grad, aux

    return jax.jit(g)


def union(sampled, adversarial):
    """The training set: the sampled batch, then the adversarial arms."""
    return jax.tree.map(
        lambda a, b: jnp.concatenate([a, jnp.asarray(b, a.dtype)]), sampled, adversarial
    )


def arm_weights(batch: int, arms: int, w: float) -> jnp.ndarray:
    """(batch + arms,) per-arm weights of the loss: (1 - w) / batch, then w / arms."""
    return jnp.concatenate([jnp.full(batch, (1.0 - w) / batch), jnp.full(arms, w / arms)])


def tune_minmax(
    problem: Problem,
    settings: TuningSettings,
    *,
    lam=None,
    on_step: Callable[[dict], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> MinmaxResult:
    """Min-max tuning of ``problem`` (module docstring).

    Args:
        problem: the ``tuning.problem.Problem``.
        settings: the ``TuningSettings``: its loss (the risk replaced by the
            weighted mean above), optimiser (``make_optimizer``, guarded), loop
            (steps, max_rejects), data (training batch, test set), adversary
            (``AdversarySpec``) and checkpoint.
        lam: the effort weight (default ``loss.effort_weight``).
        on_step: called with each step's record.
        log: called with a line per rejected step.

    Returns:
        A ``MinmaxResult``.
    """
    loss, loop, data, adversary = settings.loss, settings.loop, settings.data, settings.adversary
    lam = jnp.asarray(loss.effort_weight if lam is None else lam, jnp.result_type(float))
    vg = weighted_gradient(problem, loss, settings.checkpoint)
    evaluate = objective(problem, loss._replace(risk="mean"), settings.checkpoint)[1]
    train, test = datasets(problem, data)
    adv = Adversary(problem, loss, settings.checkpoint, adversary)
    opt = make_optimizer(settings.optim, loop.steps)
    step = jax.jit(make_step(opt))
    weights = arm_weights(data.train_batch, adversary.arms, adversary.weight)
    say = log or (lambda line: None)
    theta0 = jnp.asarray(unconstrain(problem.gm))
    state = init_state(opt, theta0)
    history, tests, rounds, scores = [], [], [], []
    u = values = adv_set = None
    rejects, stopped, t0 = 0, "", time.perf_counter()
    tests.append(_test(evaluate, theta0, test, lam, 0, 0.0))
    t0 += tests[-1]["seconds"]
    for k in range(loop.steps + 1):
        if k % adversary.every == 0 or k == loop.steps:
            wc = adv.find(state.theta, k, init=u)
            u, values = adv.keep(wc, None if u is None else (u, values))
            adv_set = union(train(k), adv.scenarios(u))
            rounds.append(Round(k, float(wc.value), values.tolist(), u.tolist()))
            state = state._replace(opt_state=opt.init(state.theta)) if k else state
            if k == loop.steps:
                value = float(vg(state.theta, adv_set, lam, weights)[0])
                scores.append((value, np.asarray(state.theta, np.float64)))
                break
        elif data.fresh:
            adv_set = union(train(k), adv.scenarios(u))
        theta = state.theta
        value, grad, aux = vg(theta, adv_set, lam, weights)
        value = float(value)
        state, ok = step(state, value, grad)
        ok = bool(ok)
        if k % adversary.every == 0 and math.isfinite(value):
            scores.append((value, np.asarray(theta, np.float64)))
        rejects = 0 if ok else rejects + 1
        if not ok:
            n = int(aux.diverged)
            say(f"step {k}: non-finite loss or gradient ({n} rollouts diverged): rejected")
        best = min((s for s, _ in scores), default=math.inf)
        rec = {"step": k, "loss": value, "accepted": ok, "scale": _scale(state.opt_state)}
        rec |= {"evals": k + 1, "wall": time.perf_counter() - t0, "best": best}
        history.append(rec)
        if on_step is not None:
            on_step(rec)
        if rejects > loop.max_rejects:
            stopped = f"{rejects} rejected steps in a row"
            break
    wall = time.perf_counter() - t0
    best_loss, best_theta = min(scores, key=lambda s: s[0]) if scores else (math.inf, theta0)
    tests.append(_test(evaluate, best_theta, test, lam, len(history), wall, final=True))
    stopped = stopped or f"{loop.steps} steps, {len(rounds)} adversary refreshes"
    return MinmaxResult(
        np.asarray(best_theta, np.float64),
        float(best_loss),
        history,
        tests,
        stopped,
        state,
        (),
        [r._asdict() for r in rounds],
    )


def _test(evaluate, theta, test, lam, k: int, wall: float, final: bool = False) -> dict:
    start = time.perf_counter()
    value, aux = evaluate(jnp.asarray(theta), test, lam)
    rec = {"step": k, "loss": float(value), "tracking": float(jnp.mean(aux.tracking))}
    rec |= {"effort": float(jnp.mean(aux.effort)), "wall": wall, "evals": k, "final": final}
    return rec | {"seconds": time.perf_counter() - start}


def _scale(opt_state) -> float:
    """The step guard's step-size factor (1 without a guard)."""
    g = guard_state(opt_state)
    return 1.0 if g is None else float(g.scale)


def found_worst(
    problem: Problem, loss: LossSpec, checkpoint: Checkpoint, theta, spec: AdversarySpec
):
    """A fresh search (``spec``'s starts, steps, seed and objective; no warm start)
    at gains ``theta``: how a tuning is scored. Returns the ``WorstCase``."""
    return Adversary(problem, loss, checkpoint, spec).find(theta, 0)


__all__ = [
    "Adversary",
    "AdversarySpec",
    "MinmaxResult",
    "Round",
    "arm_weights",
    "found_worst",
    "search_sim",
    "tune_minmax",
    "union",
    "weighted_gradient",
]
