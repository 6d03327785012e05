"""The ``[tuning.adversary]`` table: min-max tuning's search (``tuning.minmax``),
read only with ``[tuning.loss] risk = "worst"``; ``ConfigError`` names the field."""

from __future__ import annotations

from jgsmc.app.bounds import check_seed
from jgsmc.app.errors import ConfigError
from jgsmc.app.fields import Field, check_keys, choice, integer, number
from tuning.problem import AdversarySpec

INTEGERS = ("arms", "every", "starts", "steps", "seed")


def parse_adversary(t: dict, settings) -> AdversarySpec:
    """The table ``t`` (defaults filled in) of ``settings`` (its loss and optimiser
    already read)."""
    where, worst = "tuning.adversary", settings.loss.risk == "worst"
    if t and not worst:
        raise ConfigError(
            where,
            f'is set but [tuning.loss] risk is "{settings.loss.risk}"',
            'set risk = "worst" (min-max tuning), or remove the table',
        )
    if worst and settings.optim.mode != "reverse":
        raise ConfigError(
            "tuning.optimizer.mode",
            'is "forward"; min-max tuning (risk = "worst") takes reverse-mode gradients',
            'set mode = "reverse"',
        )
    defaults = AdversarySpec()._asdict()
    check_keys(t, tuple(defaults), where)
    v = defaults | t
    values = {k: integer(v[k], f"{where}.{k}", minimum=0) for k in INTEGERS}
    for key in ("learning_rate", "weight"):
        values[key] = number(v[key], f"{where}.{key}", Field(False, bound="> 0"))
    from jgsmc.metrics import Metrics

    metrics = ("loss",) + tuple(f for f in Metrics._fields if f != "diverged")
    spec = AdversarySpec(**values, objective=choice(v["objective"], f"{where}.objective", metrics))
    for key in ("arms", "every", "steps"):
        if getattr(spec, key) < 1:
            raise ConfigError(f"{where}.{key}", "must be >= 1", f"set {key} = 1 or more")
    if spec.starts <= spec.arms:
        raise ConfigError(
            f"{where}.starts",
            f"is {spec.starts}, not more than arms = {spec.arms}: the kept arms take "
            "that many starts, and no fresh start would be left",
            f"set starts = {spec.arms + 4} or more, or fewer arms",
        )
    if not spec.weight < 1:
        raise ConfigError(
            f"{where}.weight",
            f"is {spec.weight}, the adversaries' share of the loss",
            "choose 0 < weight < 1, e.g. weight = 0.5",
        )
    check_seed(spec.seed, f"{where}.seed")
    return spec


__all__ = ["parse_adversary"]
