"""The gradient-descent loop: an optax optimiser on theta, guarded, tested, resumable.

The optimiser is an optax transformation composed by ``make_optimizer``: the
optimiser on its schedule, optional clipping, the step limit and the step guard
(``tuning.guard``). The loop (``tune``) evaluates the loss and its gradient at
the current point, hands both to the optimiser (the guard decides whether the
point is accepted, or taken back and retried shorter) and applies its update;
around that it adds the test set, the validation arms, early stopping, progress
and snapshots of its state for ``resume_from``.

Everything a step depends on is in the snapshot (floats as exact JSON reprs)
and the training batch of step k depends only on (seed, k), so ``resume_from``
reproduces an uninterrupted run bit for bit.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax
from jax import Array

from jgsmc.errors import invalid
from jgsmc.sim import Checkpoint
from tuning.guard import accepted, guard, guard_state, limit_step, log_norm
from tuning.loss import EACH_STEP, make_loss


def _lbfgs(learning_rate) -> optax.GradientTransformation:
    # L-BFGS directions at a fixed step (learning_rate = 1 is the quasi-Newton
    # step): optax's default zoom line search would evaluate the loss inside the
    # update, outside this loop's accounting and its guard against the cliff at
    # the integrator's stability limit; a rejected step is shortened here instead.
    return optax.lbfgs(learning_rate, linesearch=None)


OPTIMIZERS = {
    "adam": optax.adam,
    "adamw": optax.adamw,
    "sgd": optax.sgd,
    "rmsprop": optax.rmsprop,
    "adabelief": optax.adabelief,
    "lbfgs": _lbfgs,
}
ADAM_FAMILY = ("adam", "adamw", "adabelief")
SCHEDULES = ("constant", "cosine", "exponential")


class OptimSpec(NamedTuple):
    """The optimiser ``make_optimizer`` builds. b1, b2: the moment decays of the Adam
    family (adam, adamw, adabelief; ignored by the others); decay: cosine's final
    fraction of the learning rate, or exponential's factor over all steps;
    clip_norm: global-norm clipping (inf: off); backoff, spike, regrow: the step
    guard's (``tuning.guard.guard``); max_step: the step limit's
    (``tuning.guard.limit_step``; inf: none)."""

    optimizer: str = "adam"
    learning_rate: float = 0.05
    b1: float = 0.9
    b2: float = 0.999
    schedule: str = "constant"
    decay: float = 0.1
    warmup: int = 0
    clip_norm: float = math.inf
    backoff: float = 0.5
    regrow: float = 1.1
    spike: float = 1e3
    max_step: float = math.inf


class LoopSpec(NamedTuple):
    """How long ``tune`` runs and when it tests. steps: loss-and-gradient
    evaluations; patience: stop after this many steps without a relative
    improvement of min_delta in the monitored loss (0: never); max_rejects:
    consecutive rejected steps before giving up; test_every: accepted steps
    between tests (and evaluations between validation checks); snapshot_every:
    steps between snapshots (``on_snapshot``)."""

    steps: int = 100
    patience: int = 0
    min_delta: float = 1e-4
    max_rejects: int = 10
    test_every: int = 10
    snapshot_every: int = 10


class Batches(NamedTuple):
    """What ``tune`` evaluates on. train: step -> the training batch
    (``training_batches``); test: a held-out batch evaluated at the start, every
    ``test_every`` accepted steps and at the end (None: none); validation: a
    batch the point returned is picked on (None: none); fresh: whether ``train``
    draws a new batch per step (then the best point is picked on the tests)."""

    train: Callable[[int], Any]
    test: Any = None
    validation: Any = None
    fresh: bool = False


class StepState(NamedTuple):
    """theta: the point to evaluate next; opt_state: the optimiser's."""

    theta: Array
    opt_state: Any


class TuneResult(NamedTuple):
    """best_theta: the point returned, the lowest training loss's, or with a
    validation batch the lowest validation loss's of the checks (``validations``);
    best_loss: the lowest training loss."""

    best_theta: np.ndarray
    best_loss: float
    history: list  # one dict per step
    tests: list  # one dict per test-set evaluation
    stopped: str  # why the loop ended
    state: StepState
    validations: tuple | list = ()  # per validation check: step, evals, loss, train, theta


def make_optimizer(spec: OptimSpec, steps: int) -> optax.GradientTransformationExtraArgs:
    """The optimiser of ``spec`` for a run of ``steps`` steps (its schedule's
    length): optional clipping, the optimiser on its schedule, the step limit,
    and the step guard outermost (its ``update`` needs ``value=``, the loss)."""
    lr, n = spec.learning_rate, max(steps - spec.warmup, 1)
    if spec.schedule == "cosine":
        sched = optax.cosine_decay_schedule(lr, n, alpha=spec.decay)
    elif spec.schedule == "exponential":
        sched = optax.exponential_decay(lr, n, spec.decay)
    else:
        sched = optax.constant_schedule(lr)
    if spec.warmup:
        sched = optax.join_schedules(
            [optax.linear_schedule(0.0, lr, spec.warmup), sched], [spec.warmup]
        )
    kwargs = {"b1": spec.b1, "b2": spec.b2} if spec.optimizer in ADAM_FAMILY else {}
    opt = OPTIMIZERS[spec.optimizer](sched, **kwargs)
    if math.isfinite(spec.clip_norm):
        opt = optax.chain(optax.clip_by_global_norm(spec.clip_norm), opt)
    if math.isfinite(spec.max_step):
        opt = limit_step(opt, spec.max_step)
    return guard(opt, spec.backoff, spec.spike, spec.regrow)


def init_state(opt: optax.GradientTransformation, theta0) -> StepState:
    theta0 = jnp.asarray(theta0)
    return StepState(theta0, opt.init(theta0))


def make_step(opt: optax.GradientTransformation):
    """``(state, loss, grad) -> (state, accepted)``: one optimiser step from the
    loss and gradient at ``state.theta``. Pure (the Pareto sweep vmaps it)."""

    def step(state: StepState, loss, grad):
        updates, opt_state = opt.update(grad, state.opt_state, state.theta, value=loss)
        theta = optax.apply_updates(state.theta, updates)
        return StepState(theta, opt_state), accepted(opt_state)

    return step


def as_weight(lam) -> Array:
    """The effort weight as the jitted functions get it (one dtype, not weak: a
    Python float and an array would otherwise compile twice)."""
    return jnp.asarray(lam, jnp.result_type(float))


def make_gradient(task, gm, spec, checkpoint: Checkpoint = EACH_STEP, varying=None):
    """jitted ``(theta, scenarios, lam) -> (loss, grad, LossAux)``: ``jax.value_and_grad``
    through the rollout, checkpointed as ``checkpoint`` says (``jgsmc.Checkpoint``;
    the default, a checkpoint on each step, is the fastest at tuning's batches,
    docs/performance.md#gradient). varying: the leaves of the batches that differ
    between arms (``loss.make_loss``)."""
    loss = make_loss(task, gm, spec, checkpoint=checkpoint, varying=varying)
    vg = jax.value_and_grad(loss, has_aux=True)

    def f(theta, scenarios, lam):
        (value, aux), grad = vg(theta, scenarios, lam)
        return value, grad, aux

    return jax.jit(f)


def training_batches(sample: Callable, key, batch: int, fresh: bool) -> Callable[[int], Any]:
    """step -> the training batch: one fixed draw, or a fresh draw per step from
    fold_in(key, step) (so a resumed run sees the same batches)."""
    if not fresh:
        fixed = sample(key, batch)
        return lambda k: fixed
    return lambda k: sample(jax.random.fold_in(key, k), batch)


def tune(
    value_and_grad: Callable,
    evaluate: Callable,
    theta0,
    optimizer: optax.GradientTransformation,
    loop: LoopSpec,
    batches: Batches,
    *,
    lam=0.0,
    resume_from: str | None = None,
    settings=None,
    on_step: Callable[[dict], None] | None = None,
    on_snapshot: Callable[[str], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> TuneResult:
    """Minimise the loss from ``theta0`` for ``loop.steps`` steps (or until early stop).

    The best point is the lowest training loss with fixed samples, the lowest
    test loss with fresh ones (a noisy batch would otherwise pick it). With a
    validation batch and fixed samples the point returned is picked on it
    instead (``TuneResult.validations``, ``best_check``): past the minimum the
    training loss still falls while the loss on other arms rises (docs/tuning.md,
    "Validation arms"). The validation's time is left out of the history's wall
    clock, as ``jgsmc compare`` leaves it out of the baselines'.

    Args:
        value_and_grad: from ``make_gradient``.
        evaluate: jitted ``(theta, scenarios, lam) -> (loss, aux)``, for the test set.
        theta0: the start (``params.unconstrain``).
        optimizer: an optax transformation, ``make_optimizer``'s (with the guard,
            rejected steps are retried; without, every step is accepted).
        loop: the ``LoopSpec``; batches: the ``Batches``.
        lam: the effort weight.
        resume_from: a snapshot's text (what ``on_snapshot`` was given); the
            loop continues from it exactly as if never interrupted.
        settings: anything JSON-able that built the optimizer (the caller's
            specs): stored in each snapshot, and a resume must give the same.
        on_step: called with each step's record (progress display).
        on_snapshot: called with the loop's state as JSON text every
            ``snapshot_every`` steps and at the end (the caller stores it).
        log: called with a line for each rejected step.
    """
    run = _Run(optimizer, theta0, loop, settings)
    if resume_from is not None:
        run.restore(resume_from)
    step_fn = jax.jit(make_step(optimizer))
    # Compile the step before the clock starts (its result is discarded), so that
    # the wall times in the history are the search's, not the compiler's.
    jax.block_until_ready(step_fn(run.state, 0.0, jnp.zeros_like(run.state.theta)))
    lam, say = as_weight(lam), log or (lambda line: None)
    t0 = time.perf_counter() - run.wall
    while run.step < loop.steps and not run.stopped:
        k, theta = run.step, run.state.theta
        value, grad, aux = value_and_grad(theta, batches.train(k), lam)
        rec = run.advance(step_fn, theta, float(value), grad, aux, say)
        t0 += run.test(evaluate, batches, theta, rec, lam)
        run.wall = rec["wall"] = time.perf_counter() - t0
        run.history.append(rec)
        if loop.patience and run.since_best >= loop.patience and not run.stopped:
            run.stopped = f"no improvement for {run.since_best} steps"
        rec["best"] = run.best_loss
        if on_step is not None:
            on_step(rec)
        if on_snapshot is not None and (run.step % loop.snapshot_every == 0):
            on_snapshot(run.snapshot())
    best_theta = run.finish(evaluate, batches, lam)
    if on_snapshot is not None:
        on_snapshot(run.snapshot())
    return TuneResult(
        best_theta, run.best_loss, run.history, run.tests, run.stopped, run.state, run.validations
    )


class _Run:
    """The mutable bookkeeping of ``tune`` (what a snapshot stores)."""

    KEEP = ("step", "best_loss", "since_best", "rejects", "wall", "evals", "history", "tests")

    def __init__(self, opt, theta0, loop: LoopSpec, settings):
        self.loop, self.settings = loop, settings
        self.state = init_state(opt, theta0)
        self.step = 0
        self.best_theta = np.asarray(theta0, np.float64)
        self.best_loss = math.inf
        self.since_best = 0
        self.rejects = 0
        self.wall = 0.0
        self.evals = 0
        self.history: list = []
        self.tests: list = []
        self.validations: list = []
        self.stopped = ""

    def advance(self, step_fn, theta, value: float, grad, aux, say) -> dict:
        """Step from the loss and gradient at ``theta``; the step's record."""
        k, grad_norm = self.step, _norm(grad)
        before = guard_state(self.state.opt_state)
        self.state, ok = step_fn(self.state, value, grad)
        ok, after = bool(ok), guard_state(self.state.opt_state)
        self.evals += 1
        scale = 1.0 if after is None else float(after.scale)
        rec = {
            "step": k,
            "loss": value,
            "grad_norm": grad_norm,
            "accepted": ok,
            "scale": scale,
            "evals": self.evals,
        }
        if ok:
            self.rejects = 0
        else:
            self.rejects += 1
            ref = math.exp(float(before.log_norm))  # the running norm before this step
            say(
                f"step {k}: {_why(value, grad_norm, ref, aux)}: rejected, step size "
                f"x{float(after.scale) / float(before.scale):.3g} -> {scale:.3g}"
            )
            if self.rejects > self.loop.max_rejects:
                self.stopped = f"{self.rejects} rejected steps in a row"
        return rec

    def test(self, evaluate, batches: Batches, theta, rec: dict, lam) -> float:
        """The best point, the tests and the validation checks after step ``rec``;
        the seconds of the validation (left out of the wall clock)."""
        k, every, ok = rec["step"], self.loop.test_every, rec["accepted"]
        # Fixed samples: the best training points are checked on the validation arms.
        # Fresh ones: each tested point is scored on them (else on the test set), and
        # the lowest score is the best point (a noisy batch would otherwise pick it).
        select_on = batches.validation if batches.validation is not None else batches.test
        if ok and not batches.fresh:
            self._note_best(theta, rec["loss"])
        if ok and (k % every == 0):
            tested = None if batches.test is None else self._test(evaluate, theta, batches, lam, k)
            if batches.fresh and select_on is not None:
                if select_on is not batches.test:
                    tested = float(evaluate(jnp.asarray(theta), select_on, lam)[0])
                self._note_best(theta, tested, steps=every)
        self.step = k + 1
        if batches.validation is not None and not batches.fresh and self.step % every == 0:
            return self._validate(evaluate, batches.validation, lam)
        return 0.0

    def finish(self, evaluate, batches: Batches, lam) -> np.ndarray:
        """The last validation check and test; the point ``tune`` returns."""
        self.stopped = self.stopped or f"{self.loop.steps} steps"
        checks = None if batches.fresh else batches.validation
        if checks is not None and (
            not self.validations or self.validations[-1]["step"] != self.step
        ):
            self._validate(evaluate, checks, lam)
        # The best check's point (with validation arms and a finite check), else the
        # lowest training loss's. A snapshot's checks count only where this run
        # has validation arms too.
        best = best_check(self.validations) if checks is not None else None
        theta = self.best_theta if best is None else np.asarray(best["theta"], np.float64)
        if batches.test is not None and (not self.tests or self.tests[-1].get("final") is not True):
            self._test(evaluate, theta, batches, lam, self.step, final=True)
        return theta

    def snapshot(self) -> str:
        """The run so far as JSON text (``restore`` reads it back)."""
        leaves = [np.asarray(x).tolist() for x in jax.tree.leaves(self.state)]
        doc = {k: getattr(self, k) for k in self.KEEP + ("validations", "stopped")}
        doc.update(
            loop=self.loop._asdict(),
            settings=self.settings,
            state=leaves,
            best_theta=self.best_theta.tolist(),
        )
        return json.dumps(doc, allow_nan=True)

    def restore(self, text: str) -> None:
        doc = json.loads(text)
        mine = {"loop": self.loop._asdict(), "settings": self.settings}
        written = {"loop": doc.get("loop"), "settings": doc.get("settings")}
        if json.loads(json.dumps(written)) != json.loads(json.dumps(mine)):
            raise invalid(
                "resume_from",
                "the snapshot was written with other optimiser settings",
                "resume with the same settings, or start over",
            )
        template, treedef = jax.tree.flatten(self.state)
        leaves = [
            jnp.asarray(v, dtype=t.dtype) for v, t in zip(doc["state"], template, strict=True)
        ]
        self.state = jax.tree.unflatten(treedef, leaves)
        self.best_theta = np.asarray(doc["best_theta"], np.float64)
        for k in self.KEEP + ("stopped",):
            setattr(self, k, doc[k])
        self.validations = doc.get("validations", [])

    def _note_best(self, theta, value: float, steps: int = 1) -> None:
        first = not math.isfinite(self.best_loss)
        if first or value < self.best_loss - self.loop.min_delta * abs(self.best_loss):
            self.since_best = 0
        else:
            self.since_best += steps
        if value < self.best_loss:
            self.best_loss, self.best_theta = value, np.asarray(theta, np.float64)

    def _test(self, evaluate, theta, batches: Batches, lam, k: int, final=False) -> float:
        value, aux = evaluate(jnp.asarray(theta), batches.test, lam)
        rec = {
            "step": k,
            "loss": float(value),
            "tracking": float(jnp.mean(aux.tracking)),
            "effort": float(jnp.mean(aux.effort)),
            "wall": self.wall,
            "evals": self.evals,
            "final": final,
        }
        self.tests.append(rec)
        return rec["loss"]

    def _validate(self, evaluate, validation, lam) -> float:
        """Score the best training point so far on ``validation``; its seconds."""
        t = time.perf_counter()
        last = self.validations[-1] if self.validations else None
        theta = self.best_theta
        if last is not None and np.array_equal(np.asarray(last["theta"]), theta):
            value = last["loss"]  # the same point: its score again, without a rollout
        else:
            value = float(evaluate(jnp.asarray(theta), validation, lam)[0])
        self.validations.append(
            {
                "step": self.step,
                "evals": self.evals,
                "loss": value,
                "train": self.best_loss,  # the point's training loss
                "theta": theta.tolist(),
            }
        )
        return time.perf_counter() - t


def best_check(checks: list) -> dict | None:
    """The check with the lowest validation loss (the first of equals); None when
    no check is finite."""
    finite = [c for c in checks if math.isfinite(c["loss"])]
    return min(finite, key=lambda c: c["loss"]) if finite else None


def _norm(grad) -> float:
    """||grad|| for the history and the warnings: the plain norm, or where that
    overflows with every entry finite, ``log_norm``'s (inf only past the largest float).

    On the host in NumPy: an eager ``optax.tree.norm`` would compile small XLA
    programs on the first step, inside the search's clock."""
    leaves = [np.asarray(x, np.float64).ravel() for x in jax.tree.leaves(grad)]
    with np.errstate(over="ignore", invalid="ignore"):
        plain = math.sqrt(sum(float(np.dot(x, x)) for x in leaves))
    if math.isinf(plain):
        with np.errstate(over="ignore"):
            return float(np.exp(float(log_norm(grad))))
    return plain


def _why(value: float, grad_norm: float, ref: float, aux) -> str:
    if math.isfinite(value) and math.isfinite(grad_norm):
        return f"exploding gradient, |g| = {grad_norm:.3g} against a running {ref:.3g}"
    return (
        f"non-finite loss {value:.4g} or gradient (|g| {grad_norm:.4g}; "
        f"{int(aux.diverged)} rollouts diverged)"
    )


__all__ = [
    "OPTIMIZERS",
    "SCHEDULES",
    "Batches",
    "LoopSpec",
    "OptimSpec",
    "StepState",
    "TuneResult",
    "as_weight",
    "best_check",
    "init_state",
    "make_gradient",
    "make_optimizer",
    "make_step",
    "training_batches",
    "tune",
]
