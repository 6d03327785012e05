# Longer than 500 lines: the spec, the guarded step rule and the loop are one piece until issue
# 35's item 3 makes the guard and the step limit optax wrappers and the loop spec small.
"""The gradient-descent loop: optax steps on theta, guarded, checkpointed, resumable.

One step evaluates the loss and its gradient at the proposed point. A finite
result accepts the point and the optimiser proposes the next one. A
non-finite loss or gradient (a rollout diverged, or a sample was absurd) is
reported and the point rejected: the loop goes back to the last accepted
point and retries the same update at ``backoff`` times the step size. Nothing
computed from a non-finite gradient is ever applied (``optax.apply_if_finite``
skips such updates but cannot take back the step that led to a bad point).

An exploding gradient is rejected the same way: a norm more than ``spike``
times the running (log-mean) norm of the accepted ones. It is what the loss
shows near the integrator's stability limit (a loop gain close to what RK4 at
this dt can hold): the loss stays finite and small while its gradient grows by
tens of orders of magnitude, and a single such gradient accepted would leave
Adam's second moment at inf and freeze every later step (docs/tuning.md).

The step rule (``advance``) is a pure function of arrays, so the Pareto sweep
vmaps it over several tunings at once; the Python loop around it (``tune``)
adds the test set, early stopping, progress and checkpoints. Everything a step
depends on is in the checkpoint (floats as exact JSON reprs) and the training
batch of step k depends only on (seed, k), so ``resume`` reproduces an
uninterrupted run bit for bit.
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
from tuning.loss import make_loss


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
MODES = ("reverse", "forward")


class OptimSpec(NamedTuple):
    """The loop's settings. b1, b2: the moment decays of the Adam family (adam, adamw,
    adabelief; ignored by the others); decay: cosine's final fraction of the learning rate, or
    exponential's factor over all steps; clip_norm: global-norm clipping (inf: off);
    patience: stop after this many steps without a relative improvement of
    min_delta in the monitored loss (0: never); backoff: step-size factor per
    rejection; regrow: its factor per accepted step, back up to 1 (so one cliff
    does not slow the rest of the run); spike: a gradient norm this many times the running norm is
    rejected as exploding (inf: never); max_rejects: consecutive rejections
    before giving up; remat: reverse-mode checkpointing of the rollout (an int
    K: segments of K steps under ``jax.checkpoint``, 1 = each step, the default
    and the fastest at tuning's batches, docs/performance.md#gradient; true: segments of
    about sqrt(steps) steps; false: none, every step's
    intermediates kept, a memory that grows with batch x steps;
    docs/performance.md, ## Gradient); remat_memory: GiB of intermediates
    the checkpointed gradient may keep anyway, to skip recomputing the last
    steps that fit (0, the default: recompute every step, which is the faster
    at tuning's batches: storing the per-scalar step's intermediates costs
    more than recomputing them, docs/performance.md); remat_stages: with the
    solver 'rk4-loop', each RK4 stage checkpointed too (``jgsmc.Checkpoint.stages``:
    faster where the field is large,
    docs/performance.md#checkpointed-stages-the-4-link-gradient); max_step: the largest
    change of any entry of theta in one step (inf: no limit), ``advance``'s
    trust region."""

    optimizer: str = "adam"
    learning_rate: float = 0.05
    b1: float = 0.9
    b2: float = 0.999
    schedule: str = "constant"
    decay: float = 0.1
    warmup: int = 0
    clip_norm: float = math.inf
    steps: int = 100
    patience: int = 0
    min_delta: float = 1e-4
    backoff: float = 0.5
    regrow: float = 1.1
    spike: float = 1e3
    max_rejects: int = 10
    mode: str = "reverse"
    remat: bool | int = 1
    remat_memory: float = 0.0
    remat_stages: bool = False
    max_step: float = math.inf
    batch: int = 16
    fresh_samples: bool = False
    checkpoint_every: int = 10
    test_every: int = 10
    seed: int = 0


class StepState(NamedTuple):
    """theta: the point to evaluate next; anchor: the last accepted point; update: the
    optimiser's update from there; scale: step-size factor; log_norm: running mean
    of log |gradient| over accepted steps (NaN before the first); opt_state: optax's."""

    theta: Array
    anchor: Array
    update: Array
    scale: Array
    log_norm: Array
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


def make_optimizer(spec: OptimSpec) -> optax.GradientTransformation:
    """The optax transformation: optional clipping, then the optimiser on a schedule."""
    lr, n = spec.learning_rate, max(spec.steps - spec.warmup, 1)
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
    return opt


def init_state(opt: optax.GradientTransformation, theta0) -> StepState:
    theta0 = jnp.asarray(theta0)
    one, nan = jnp.ones((), theta0.dtype), jnp.full((), jnp.nan, theta0.dtype)
    return StepState(theta0, theta0, jnp.zeros_like(theta0), one, nan, opt.init(theta0))


def log_norm(tree) -> Array:
    """log ||tree||_2 of a tree of arrays, finite wherever every entry is.

    The plain norm sums squares, which overflow to inf once an entry passes
    sqrt(max float) (1.3e154 in float64): a finite gradient of huge entries
    (past RK4's stability limit, docs/tuning.md#rejected-steps) then read as
    non-finite instead of exploding. Only there the entries are divided by the
    largest one first; elsewhere it is the plain norm (the same bits as before),
    plus the smallest normal float so that 0 has a finite log.
    """
    x = jnp.concatenate([jnp.ravel(v) for v in jax.tree.leaves(tree)])
    plain = optax.tree.norm(tree)
    big = jnp.max(jnp.abs(x))
    safe_big = jnp.where(jnp.isfinite(big) & (big > 0), big, 1.0)
    rescaled = jnp.log(safe_big) + 0.5 * jnp.log(jnp.sum((x / safe_big) ** 2))
    overflowed = jnp.isinf(plain) & jnp.isfinite(big)
    return jnp.where(overflowed, rescaled, jnp.log(plain + jnp.finfo(x.dtype).tiny))


def _noise_floor(loss, norm) -> Array:
    """log of the gradient norm below which no spike is an explosion: sqrt(eps) |loss|.

    Once the loss has converged its gradient is rounding noise, which jumps by
    orders of magnitude from one step to the next; such a gradient moves no
    moment of Adam's towards inf (what the spike guard is for), so rejecting it
    would only halve the step at every jump. Below sqrt(eps) |loss| a unit move
    of theta changes the loss by less than sqrt(eps) of itself."""
    eps = jnp.finfo(jnp.result_type(norm)).eps
    return jnp.log(jnp.sqrt(eps) * jnp.abs(loss))


def advance(
    opt, state: StepState, loss, grad, backoff, spike=jnp.inf, regrow=1.0, max_step=jnp.inf
):
    """One guarded step, given the loss and gradient at ``state.theta``. Pure.

    Returns (next state, accepted). Rejected (non-finite, or a norm over spike x
    the running norm): the optimiser state is untouched and the next point is
    anchor + (backoff * scale) * update, the same step shorter. Accepted: the
    scale grows by ``regrow`` towards 1. An update that would move some entry
    of theta by more than ``max_step`` is scaled down to it (a trust region in
    the max norm: a quasi-Newton step from ill-conditioned curvature pairs can
    otherwise jump e^500 in a log-gain, into rollouts that all diverge). A norm
    below ``_noise_floor`` is never a spike.
    """
    norm = log_norm(grad)
    ref = state.log_norm
    calm = jnp.isnan(ref) | (norm <= ref + jnp.log(spike)) | (norm <= _noise_floor(loss, norm))
    ok = jnp.isfinite(loss) & jnp.isfinite(norm) & calm
    update, opt_new = opt.update(jnp.where(ok, grad, 0.0), state.opt_state, state.theta)
    largest = jnp.max(jnp.abs(update))
    update = update * jnp.where(largest > max_step, max_step / largest, 1.0)
    ref = jnp.where(ok, jnp.where(jnp.isnan(ref), norm, 0.8 * ref + 0.2 * norm), ref)

    def pick(a, b):
        return jax.tree.map(lambda x, y: jnp.where(ok, x, y), a, b)

    anchor = jnp.where(ok, state.theta, state.anchor)
    update = jnp.where(ok, update, state.update)
    scale = jnp.where(ok, jnp.minimum(state.scale * regrow, 1.0), state.scale * backoff)
    opt_state = pick(opt_new, state.opt_state)
    return StepState(anchor + scale * update, anchor, update, scale, ref, opt_state), ok


def as_weight(lam) -> Array:
    """The effort weight as the jitted functions get it (one dtype, not weak: a
    Python float and an array would otherwise compile twice)."""
    return jnp.asarray(lam, jnp.result_type(float))


def make_gradient(
    task,
    gm,
    spec,
    mode: str = "reverse",
    remat: bool | int = 1,
    memory: float | None = None,
    varying=None,
    remat_stages: bool = False,
):
    """jitted ``(theta, scenarios, lam) -> (loss, grad, LossAux)``.

    reverse: ``jax.value_and_grad`` through the rollout, checkpointed as
    ``remat`` says (``loss.remat_segment``; 1, the default: the carry of every
    step, each step recomputed once, the fastest at tuning's batches
    (docs/performance.md#gradient); true: the carry every
    ~sqrt(steps) steps and one segment's intermediates), except the last
    steps whose intermediates fit in ``memory`` bytes (``loss.make_loss``;
    None: none kept); forward:
    ``jax.jacfwd``, one tangent per free gain (memory independent of the
    horizon; the cost grows with the number of gains). varying: the leaves of
    the batches that differ between arms (``loss.make_loss``). remat_stages:
    reverse mode with the solver 'rk4-loop' checkpoints each RK4 stage too
    (``jgsmc.Checkpoint.stages``).
    """
    if mode not in MODES:
        raise invalid("tuning.optimizer.mode", f"unknown {mode!r}", f"use one of {MODES}")
    reverse = mode == "reverse"
    loss = make_loss(
        task,
        gm,
        spec,
        remat=remat if reverse else False,
        memory=memory,
        varying=varying,
        remat_stages=remat_stages and reverse,
    )
    if reverse:
        vg = jax.value_and_grad(loss, has_aux=True)

        def f(theta, scenarios, lam):
            (value, aux), grad = vg(theta, scenarios, lam)
            return value, grad, aux
    else:

        def with_value(theta, scenarios, lam):
            value, aux = loss(theta, scenarios, lam)
            return value, (value, aux)

        jf = jax.jacfwd(with_value, has_aux=True)

        def f(theta, scenarios, lam):
            grad, (value, aux) = jf(theta, scenarios, lam)
            return value, grad, aux

    return jax.jit(f)


def training_batches(sample: Callable, key, batch: int, fresh: bool) -> Callable[[int], Any]:
    """step -> the training batch: one fixed draw, or a fresh draw per step from
    fold_in(key, step) (so a resumed run sees the same batches)."""
    if not fresh:
        fixed = sample(key, batch)
        return lambda k: fixed
    return lambda k: sample(jax.random.fold_in(key, k), batch)


class _Loop:
    """The mutable bookkeeping of ``tune`` (what a checkpoint stores)."""

    def __init__(self, opt, theta0):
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

    def to_json(self, spec: OptimSpec) -> str:
        leaves = [np.asarray(x).tolist() for x in jax.tree.leaves(self.state)]
        keep = (
            "step",
            "best_loss",
            "since_best",
            "rejects",
            "wall",
            "evals",
            "history",
            "tests",
            "validations",
            "stopped",
        )
        doc = {k: getattr(self, k) for k in keep}
        doc.update(spec=spec._asdict(), state=leaves, best_theta=self.best_theta.tolist())
        return json.dumps(doc, allow_nan=True)

    def load(self, text: str, spec: OptimSpec) -> None:
        doc = json.loads(text)
        # Settings added since the checkpoint was written take their defaults.
        written = OptimSpec()._asdict() | doc["spec"]
        if json.loads(json.dumps(written)) != json.loads(json.dumps(spec._asdict())):
            raise invalid(
                "resume_from",
                "the checkpoint was written with other optimiser settings",
                "resume with the same settings, or start over",
            )
        template, treedef = jax.tree.flatten(self.state)
        leaves = [
            jnp.asarray(v, dtype=t.dtype) for v, t in zip(doc["state"], template, strict=True)
        ]
        self.state = jax.tree.unflatten(treedef, leaves)
        self.best_theta = np.asarray(doc["best_theta"], np.float64)
        for k in (
            "step",
            "best_loss",
            "since_best",
            "rejects",
            "wall",
            "evals",
            "history",
            "tests",
            "stopped",
        ):
            setattr(self, k, doc[k])
        self.validations = doc.get("validations", [])


def tune(
    value_and_grad: Callable,
    evaluate: Callable,
    theta0,
    spec: OptimSpec,
    *,
    train: Callable[[int], Any],
    test=None,
    validation=None,
    lam=0.0,
    resume_from: str | None = None,
    on_step: Callable[[dict], None] | None = None,
    on_checkpoint: Callable[[str], None] | None = None,
    log: Callable[[str], None] | None = None,
) -> TuneResult:
    """Minimise the loss from ``theta0`` for ``spec.steps`` steps (or until early stop).

    The best point is the lowest training loss with fixed samples, the lowest
    test loss with fresh ones (a noisy batch would otherwise pick it). With a
    ``validation`` batch and fixed samples the point returned is picked on it
    instead (``TuneResult.validations``, ``best_check``): past the minimum the training loss still
    falls while the loss on other arms rises (docs/tuning.md, "Validation
    arms").

    Args:
        value_and_grad: from ``make_gradient``.
        evaluate: jitted ``(theta, scenarios, lam) -> (loss, aux)``, for the test set.
        theta0: the start (``params.unconstrain``).
        spec: the loop's ``OptimSpec``.
        train: step -> training batch (``training_batches``).
        test: a held-out batch, evaluated at the start, every ``test_every``
            accepted steps and at the end (None: none).
        validation: a batch the point returned is picked on (None: none): after
            every ``test_every`` evaluations and at the end, the best training
            point so far is scored on it, and the lowest score's point is
            returned (the first of equals). Its time is left out of the
            history's wall clock, as ``jgsmc compare`` leaves it out of the
            baselines'. With fresh samples each tested point is scored on it
            instead of on the test set, and the test set is still evaluated.
        lam: the effort weight.
        resume_from: a checkpoint's text (what ``on_checkpoint`` was given);
            the loop continues from it exactly as if never interrupted.
        on_step: called with each step's record (progress display).
        on_checkpoint: called with the loop's state as JSON text every
            ``checkpoint_every`` steps and at the end (the caller stores it).
        log: called with a line for each rejected step.

    Returns:
        A ``TuneResult``.
    """
    opt = make_optimizer(spec)
    guard = (spec.backoff, spec.spike, spec.regrow, spec.max_step)
    step_fn = jax.jit(lambda s, loss, g: advance(opt, s, loss, g, *guard))
    loop = _Loop(opt, theta0)
    if resume_from is not None:
        loop.load(resume_from, spec)
    # Compile the step rule before the clock starts (its result is discarded), so
    # that the wall times in the history are the search's, not the compiler's.
    jax.block_until_ready(step_fn(loop.state, 0.0, jnp.zeros_like(loop.state.theta)))
    # Fixed samples: the best training points are checked on the validation arms.
    # Fresh ones: each tested point is scored on them (else on the test set), and
    # the lowest score is the best point (a noisy batch would otherwise pick it).
    checks = None if spec.fresh_samples else validation
    select_on = (test if validation is None else validation) if spec.fresh_samples else None
    lam = as_weight(lam)
    say = log or (lambda line: None)
    t0 = time.perf_counter() - loop.wall
    while loop.step < spec.steps and not loop.stopped:
        k = loop.step
        theta = loop.state.theta
        value, grad, aux = value_and_grad(theta, train(k), lam)
        value, grad_norm = float(value), _norm(grad)
        ref = math.exp(float(loop.state.log_norm))  # the running norm before this step
        loop.state, ok = step_fn(loop.state, value, grad)
        ok = bool(ok)
        loop.evals += 1
        rec = {
            "step": k,
            "loss": value,
            "grad_norm": grad_norm,
            "accepted": ok,
            "scale": float(loop.state.scale),
            "evals": loop.evals,
        }
        if ok:
            loop.rejects = 0
            if select_on is None:
                _note_best(loop, theta, value, spec)
        else:
            loop.rejects += 1
            say(
                f"step {k}: {_why(value, grad_norm, ref, aux)}: rejected, step size "
                f"x{spec.backoff} -> {rec['scale']:.3g}"
            )
            if loop.rejects > spec.max_rejects:
                loop.stopped = f"{loop.rejects} rejected steps in a row"
        if ok and (k % spec.test_every == 0):
            t_value = None if test is None else _test(loop, evaluate, theta, test, lam, k)
            if select_on is not None:
                if select_on is not test:
                    t_value = float(evaluate(jnp.asarray(theta), select_on, lam)[0])
                _note_best(loop, theta, t_value, spec, steps=spec.test_every)
        loop.step = k + 1
        if checks is not None and (loop.step % spec.test_every == 0):
            t0 += _validate(loop, evaluate, checks, lam)
        loop.wall = time.perf_counter() - t0
        rec["wall"] = loop.wall
        loop.history.append(rec)
        if spec.patience and loop.since_best >= spec.patience and not loop.stopped:
            loop.stopped = f"no improvement for {loop.since_best} steps"
        rec["best"] = loop.best_loss
        if on_step is not None:
            on_step(rec)
        if on_checkpoint is not None and (loop.step % spec.checkpoint_every == 0):
            on_checkpoint(loop.to_json(spec))
    loop.stopped = loop.stopped or f"{spec.steps} steps"
    if checks is not None and (not loop.validations or loop.validations[-1]["step"] != loop.step):
        _validate(loop, evaluate, checks, lam)
    best_theta = _returned(loop, checks)
    if test is not None and (not loop.tests or loop.tests[-1].get("final") is not True):
        _test(loop, evaluate, best_theta, test, lam, loop.step, final=True)
    if on_checkpoint is not None:
        on_checkpoint(loop.to_json(spec))
    return TuneResult(
        best_theta,
        loop.best_loss,
        loop.history,
        loop.tests,
        loop.stopped,
        loop.state,
        loop.validations,
    )


def best_check(checks: list) -> dict | None:
    """The check with the lowest validation loss (the first of equals); None when
    no check is finite."""
    finite = [c for c in checks if math.isfinite(c["loss"])]
    return min(finite, key=lambda c: c["loss"]) if finite else None


def _returned(loop: _Loop, checks) -> np.ndarray:
    """The point ``tune`` returns: the best check's (with validation arms and a
    finite check), else the lowest training loss's. A checkpoint's checks count
    only where this run has validation arms too."""
    best = best_check(loop.validations) if checks is not None else None
    return loop.best_theta if best is None else np.asarray(best["theta"], np.float64)


def _validate(loop: _Loop, evaluate, validation, lam) -> float:
    """Score the best training point so far on ``validation``; its seconds."""
    t = time.perf_counter()
    last = loop.validations[-1] if loop.validations else None
    theta = loop.best_theta
    if last is not None and np.array_equal(np.asarray(last["theta"]), theta):
        value = last["loss"]  # the same point: its score again, without a rollout
    else:
        value = float(evaluate(jnp.asarray(theta), validation, lam)[0])
    loop.validations.append(
        {
            "step": loop.step,
            "evals": loop.evals,
            "loss": value,
            "train": loop.best_loss,  # the point's training loss
            "theta": theta.tolist(),
        }
    )
    return time.perf_counter() - t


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


def _note_best(loop: _Loop, theta, value: float, spec: OptimSpec, steps: int = 1) -> None:
    first = not math.isfinite(loop.best_loss)
    if first or value < loop.best_loss - spec.min_delta * abs(loop.best_loss):
        loop.since_best = 0
    else:
        loop.since_best += steps
    if value < loop.best_loss:
        loop.best_loss, loop.best_theta = value, np.asarray(theta, np.float64)


def _test(loop: _Loop, evaluate, theta, test, lam, k: int, final: bool = False) -> float:
    value, aux = evaluate(jnp.asarray(theta), test, lam)
    rec = {
        "step": k,
        "loss": float(value),
        "tracking": float(jnp.mean(aux.tracking)),
        "effort": float(jnp.mean(aux.effort)),
        "wall": loop.wall,
        "evals": loop.evals,
        "final": final,
    }
    loop.tests.append(rec)
    return rec["loss"]


__all__ = [
    "MODES",
    "OPTIMIZERS",
    "SCHEDULES",
    "OptimSpec",
    "StepState",
    "TuneResult",
    "advance",
    "as_weight",
    "best_check",
    "init_state",
    "log_norm",
    "make_gradient",
    "make_optimizer",
    "training_batches",
    "tune",
]
