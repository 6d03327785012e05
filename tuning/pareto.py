"""Pareto sweeps: one tuning per effort weight lambda, and the front they give.

``sweep_vmap`` runs every lambda's tuning at once: the loss-and-gradient and
the optimiser's step (``tuning.optimize.make_step``) are vmapped over (theta,
lambda), so each lane follows exactly the rule of a single ``tune`` (no
snapshots or early stopping: a sweep is short). ``sweep_sequential`` calls
``tune`` once per lambda. ``front`` judges each tuned point on a held-out
batch: mean tracking term and mean effort, the two axes of the front.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from tuning.optimize import as_weight, init_state, make_step, tune


class FrontPoint(NamedTuple):
    """One tuned point: its lambda, theta, and test-set mean tracking and effort."""

    lam: float
    theta: np.ndarray
    train_loss: float
    tracking: float
    effort: float


def sweep_vmap(value_and_grad, theta0, lambdas, optimizer, steps: int, train):
    """Tune every lambda at once from theta0 for ``steps`` steps of ``optimizer``
    (``make_optimizer``'s): (best thetas (L, k), best losses (L,)).

    The best point of a lane is its lowest accepted training loss, as in ``tune``
    with fixed samples."""
    lams = as_weight(lambdas)
    vg = jax.jit(jax.vmap(value_and_grad, in_axes=(0, None, 0)))
    step = jax.jit(jax.vmap(make_step(optimizer)))
    thetas = jnp.tile(jnp.asarray(theta0), (len(lambdas), 1))
    state = jax.vmap(lambda th: init_state(optimizer, th))(thetas)
    best, best_theta = np.full(len(lambdas), np.inf), np.array(thetas, np.float64)
    for k in range(steps):
        evaluated = np.asarray(state.theta, np.float64)
        loss, grad, _ = vg(state.theta, train(k), lams)
        state, ok = step(state, loss, grad)
        loss = np.asarray(loss, np.float64)
        better = np.asarray(ok) & (loss < best)
        best = np.where(better, loss, best)
        best_theta[better] = evaluated[better]
    return best_theta, best


def sweep_sequential(value_and_grad, evaluate, theta0, lambdas, optimizer, loop, batches):
    """One ``tune`` per lambda (``LoopSpec``, ``Batches``): (best thetas (L, k), best
    losses (L,))."""
    results = [
        tune(value_and_grad, evaluate, theta0, optimizer, loop, batches, lam=lam) for lam in lambdas
    ]
    return np.stack([r.best_theta for r in results]), np.array([r.best_loss for r in results])


def front(evaluate, thetas, losses, lambdas, test) -> list[FrontPoint]:
    """Judge each tuned theta on the test set (mean tracking and effort terms)."""
    points = []
    for theta, loss, lam in zip(thetas, losses, lambdas, strict=True):
        _, aux = evaluate(jnp.asarray(theta), test, lam)
        track, effort = float(jnp.mean(aux.tracking)), float(jnp.mean(aux.effort))
        points.append(FrontPoint(float(lam), np.asarray(theta), float(loss), track, effort))
    return points


__all__ = ["FrontPoint", "front", "sweep_sequential", "sweep_vmap"]
