"""The ``[montecarlo]`` section of a config → a ``Study``: the plant, the controllers to
run, the scenario sampler, the study's size and chunking, its headline metrics,
tolerances and measurement noise, every field checked before anything runs.

The keys (all optional; see configs/montecarlo.toml): samples, seed, chunk_size,
save_every, controllers (labels to run), headline (metrics for the ECDFs and
tables), tolerance = [{metric, value}], measurement_noise (default: on when a
noise level can be > 0), distributions.
"""

from __future__ import annotations

from typing import NamedTuple

from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import check_keys, integer, type_name
from jgsmc.config.limits import check_seed

KEYS = (
    "samples",
    "seed",
    "chunk_size",
    "save_every",
    "controllers",
    "headline",
    "tolerance",
    "measurement_noise",
    "distributions",
)
DEFAULT_HEADLINE = ("max_window", "rms_window", "effort", "peak_tau")
DEFAULT_TOLERANCE = ({"metric": "max_window", "value": 0.2},)  # deg: the paper's Fig. 10-11 claim


class Study(NamedTuple):
    cfg: object  # jgsmc.config.Config
    plant: object
    controllers: list  # [ControllerSpec]
    sampler: object  # jgsmc.distributions.Sampler
    samples: int
    seed: int
    chunk_size: int
    save_every: int
    headline: tuple[str, ...]
    tolerances: tuple[tuple[str, float], ...]
    noise: bool

    @property
    def labels(self) -> list[str]:
        return [s.label for s in self.controllers]

    @property
    def chunks(self) -> list[tuple[int, int]]:
        c = self.chunk_size
        return [(s, min(s + c, self.samples)) for s in range(0, self.samples, c)]


def load_study(cfg) -> Study:
    """Validate ``cfg.sections['montecarlo']`` and build everything a run needs."""
    from jgsmc import config as C
    from jgsmc.config.distributions import parse_distributions

    t = cfg.sections.get("montecarlo", {})
    if not isinstance(t, dict):
        raise ConfigError("montecarlo", "is not a table", "write it as a [montecarlo] table")
    check_keys(t, KEYS, "montecarlo")
    steps = cfg.simulation.steps
    save_every = integer(t.get("save_every", _divisor(steps, 100)), "montecarlo.save_every", 1)
    if steps % save_every:
        fix = f"use a divisor, e.g. {_divisor(steps, 100)}"
        raise ConfigError("montecarlo.save_every", f"{save_every} does not divide {steps}", fix)
    sampler = parse_distributions(t.get("distributions", {}), C.build_scenario(cfg))
    controllers = select_controllers(C.build_controllers(cfg), t.get("controllers"))
    return Study(
        cfg=cfg,
        plant=C.build_plant(cfg),
        controllers=controllers,
        sampler=sampler,
        samples=integer(t.get("samples", 1000), "montecarlo.samples", 1),
        seed=check_seed(integer(t.get("seed", 0), "montecarlo.seed", 0), "montecarlo.seed"),
        chunk_size=integer(t.get("chunk_size", 500), "montecarlo.chunk_size", 1),
        save_every=save_every,
        headline=_headline(t.get("headline", DEFAULT_HEADLINE)),
        tolerances=_tolerances(t.get("tolerance", DEFAULT_TOLERANCE)),
        noise=_noise(t, sampler, cfg),
    )


def _divisor(steps: int, target: int) -> int:
    from jgsmc.config.load import divisor_near

    return divisor_near(steps, target)


def select_controllers(specs: list, labels) -> list:
    """The specs named by ``labels`` (``montecarlo.controllers``), in that order; all
    when None."""
    if labels is None:
        return specs
    known = {s.label: s for s in specs}
    if not isinstance(labels, list) or not labels:
        raise ConfigError(
            "montecarlo.controllers",
            "expected a non-empty array of names",
            f"choose from {list(known)}",
        )
    for name in labels:
        if name not in known:
            raise ConfigError(
                "montecarlo.controllers",
                f"no controller named {name!r}",
                f"choose from {list(known)}",
            )
    return [known[name] for name in labels]


def metric_names() -> tuple[str, ...]:
    """The metrics a study may name (``jgsmc.metrics.Metrics``' fields)."""
    from jgsmc.metrics import Metrics

    return tuple(f for f in Metrics._fields if f != "diverged")


def _metric(name, where: str) -> str:
    from jgsmc.montecarlo import base_name

    if not isinstance(name, str) or base_name(name) not in metric_names():
        names = ", ".join(metric_names())
        raise ConfigError(where, f"unknown metric {name!r}", f"use one of {names} (or e.g. rms_j1)")
    return name


def _headline(names) -> tuple[str, ...]:
    if not isinstance(names, (list, tuple)) or not names:
        raise ConfigError(
            "montecarlo.headline",
            "expected a non-empty array of metric names",
            'write e.g. headline = ["max_window", "effort"]',
        )
    return tuple(_metric(n, f"montecarlo.headline[{i}]") for i, n in enumerate(names))


def _tolerances(items) -> tuple[tuple[str, float], ...]:
    from jgsmc.config.fields import Field, check_keys, number

    if not isinstance(items, (list, tuple)):
        raise ConfigError(
            "montecarlo.tolerance",
            "expected an array of tables",
            'write tolerance = [{ metric = "max_window", value = 0.2 }]',
        )
    out = []
    for i, item in enumerate(items):
        where = f"montecarlo.tolerance[{i}]"
        if not isinstance(item, dict) or set(item) != {"metric", "value"}:
            raise ConfigError(
                where,
                "expected a table with 'metric' and 'value'",
                '{ metric = "max_window", value = 0.2 }',
            )
        check_keys(item, ("metric", "value"), where)
        value = number(item["value"], f"{where}.value", Field(False))
        out.append((_metric(item["metric"], f"{where}.metric"), value))
    return tuple(out)


def _noise(t: dict, sampler, cfg) -> bool:
    from jgsmc.config.noise import measurement_noise

    given = t.get("measurement_noise")
    if given is not None and not isinstance(given, bool):
        raise ConfigError(
            "montecarlo.measurement_noise",
            f"is {type_name(given)} {given!r}, expected true or false",
            "write measurement_noise = true or measurement_noise = false",
        )
    return measurement_noise(cfg.scenario, sampler, override=given)


def study_sim(study: Study):
    """The ``Sim`` of every rollout of the study: the config's, with the study's
    save interval and measurement noise."""
    from jgsmc.config.build import run_sim
    from jgsmc.sim import SaveAt

    sim = run_sim(study.cfg)
    control = sim.control._replace(measurement_noise=study.noise)
    return sim._replace(save=SaveAt(study.save_every), control=control)
