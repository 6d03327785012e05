"""jgsmc compare's validation picks: every method scored at the same checks."""

from types import SimpleNamespace

import numpy as np

from tuning.budgets import Picks, gradient_curve


def _problem():
    # The gradient run: 6 evaluations at 2 arms x cost 1.5 = 3 rollouts each,
    # checked after evaluations 2, 4 and 6 (scores 0.5, 0.3, 0.4: 4 is picked).
    history = [
        {"evals": e, "accepted": True, "loss": 1.0 / e, "wall": 0.1 * e} for e in range(1, 7)
    ]
    checks = [
        {"step": e, "evals": e, "loss": s, "theta": [float(e)]}
        for e, s in ((2, 0.5), (4, 0.3), (6, 0.4))
    ]
    result = SimpleNamespace(history=history, validations=checks)
    # CMA-ES: a generation of 4 rollouts each; its best point after generation k is [10 k].
    cma = SimpleNamespace(
        history=[{"rollouts": 4 * k, "best": 1.0 / k, "wall": 0.1 * k} for k in range(1, 5)],
        thetas=tuple(np.array([10.0 * k]) for k in range(1, 5)),
    )
    return result, gradient_curve(result, 2, 1.5), {"cma-es": cma}


def test_each_method_is_picked_on_its_own_scores_at_the_gradients_checks():
    result, curve, runs = _problem()
    scored = []

    def score(theta):  # CMA-ES's later points score lower, but its third is the lowest
        scored.append(float(theta[0]))
        return {10.0: 0.9, 20.0: 0.8, 30.0: 0.2, 40.0: 0.7}[float(theta[0])]

    picks = Picks(result, curve, runs, score)
    assert picks.theta("gradient", 6, None)[0] == 4.0
    assert picks.theta("gradient", 3, None)[0] == 2.0  # within 3 evaluations: one check
    # The checks fall at 6, 12 and 18 rollouts: CMA-ES's generations 1, 3 and 4.
    assert picks.theta("cma-es", 6, None)[0] == 30.0
    assert picks.theta("cma-es", 2, None)[0] == 10.0
    assert sorted(scored) == [10.0, 30.0, 40.0]  # each point scored once
    doc = picks.summary([2, 6])
    assert doc["checks"] == 3
    assert doc["by_budget"][1]["gradient"] == {"evals": 4, "validation": 0.3}
    assert doc["by_budget"][1]["cma-es"] == {"evals": 4, "validation": 0.2}


def test_without_validation_arms_every_method_keeps_its_best_training_point():
    result, curve, runs = _problem()
    picks = Picks(result, curve, runs, None)
    assert picks.theta("gradient", 6, "train") == "train"
    assert picks.theta("cma-es", 6, "train") == "train"
