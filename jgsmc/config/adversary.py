"""The ``[tuning.adversary]`` table: min-max tuning's search (``tuning.minmax``),
read only with ``[tuning.loss] risk = "worst"``; ``ConfigError`` names the field."""

from __future__ import annotations

from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import Field, check_keys, choice, integer, number
from jgsmc.config.limits import check_seed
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
