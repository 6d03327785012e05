"""jgsmc.config.distributions: the [montecarlo.distributions] / [tuning.distributions]
tables read into the kernel's Sampler, and bad ones refused in one line naming
the field (the sampling itself is tests/test_distributions.py)."""

import pytest

from jgsmc.config.distributions import parse_distributions
from jgsmc.config.errors import ConfigError
from jgsmc.scenario import paper_scenario

BAD = [
    ({"mass_offset": {"dist": "normal", "std": 0.1}}, "mass_offset", "non-positive mass"),
    (
        {"length_offset": {"dist": "uniform", "low": -1.2, "high": 0.0}},
        "length_offset",
        "non-positive length",
    ),
    (
        {"inertia_offset": {"dist": "uniform", "low": -1.0, "high": 0.0}},
        "inertia_offset",
        "non-positive inertia",
    ),
    (
        {"mass_offset": {"dist": "uniform", "low": 0.2, "high": -0.2}},
        "mass_offset.low",
        "above high",
    ),
    ({"dist_amp": {"dist": "normal", "std": -0.1}}, "dist_amp.std", "must be >= 0"),
    ({"payload": {"dist": "uniform", "low": -0.1, "high": 0.5}}, "payload", "negative payload"),
    ({"viscous": {"dist": "normal", "std": 0.1}}, "viscous", "adds energy"),
    ({"noise_q": {"dist": "fixed", "value": -1e-3}}, "noise_q", "negative noise"),
    ({"mod_amp": {"dist": "uniform", "low": 0.0, "high": 0.95}}, "mod_amp", "modulated to zero"),
    ({"mass": {"dist": "uniform", "low": 0, "high": 1}}, "distributions.mass", "unknown key"),
    ({"mass_offset": {"dist": "beta"}}, "mass_offset.dist", "unknown 'beta'"),
    ({"mass_offset": {"dist": "uniform", "low": -0.1}}, "mass_offset.high", "required"),
    (
        {"mass_offset": {"dist": "uniform", "low": -0.1, "high": 0.1, "std": 1}},
        "mass_offset.std",
        "unknown key",
    ),
    (
        {"mass_offset": {"dist": "uniform", "low": [-0.1] * 3, "high": 0.1}},
        "mass_offset.low",
        "expected 2",
    ),
    (
        {"payload": {"dist": "uniform", "low": [0, 0], "high": 0.1}},
        "payload.low",
        "expected a number",
    ),
    ({"mass_offset": 0.1}, "mass_offset", "'dist' key"),
]


@pytest.mark.parametrize("table, field, problem", BAD, ids=[b[1] for b in BAD])
def test_bad_distribution_is_refused_naming_the_field(table, field, problem):
    with pytest.raises(ConfigError) as err:
        parse_distributions(table, paper_scenario())
    assert err.value.field.endswith(field)
    assert err.value.field.startswith("montecarlo.distributions")
    assert problem in str(err.value)
    assert "\n" not in str(err.value)


@pytest.mark.slow
def test_a_chains_bad_distributions_are_refused():
    # A support leaving the physical range, and a planar field on a chain.
    from pathlib import Path

    from jgsmc import config as C

    cfg = C.load_config(Path(__file__).resolve().parents[1] / "configs/panda-montecarlo.toml")
    base = C.build_scenario(cfg)
    with pytest.raises(ConfigError, match="negative payload"):
        parse_distributions({"payload_mass": {"dist": "uniform", "low": -1.5, "high": 0}}, base)
    with pytest.raises(ConfigError, match="unknown key"):
        parse_distributions({"payload": {"dist": "uniform", "low": 0, "high": 1}}, base)


NOISE = {"noise_q": {"dist": "uniform", "low": 0.0, "high": 1e-3}}


@pytest.mark.parametrize(
    "levels, table, override, on",
    [
        ([0.0, 0.0], {}, None, False),  # nothing noisy
        ([0.0, 1e-3], {}, None, True),  # the config's own level
        ([0.0, 0.0], NOISE, None, True),  # a draw can be noisy
        ([0.0, 0.0], {"noise_q": {"dist": "fixed", "value": 0.0}}, None, False),  # never noisy
        ([0.0, 0.0], {"mass_offset": {"dist": "uniform", "low": 0, "high": 0.1}}, None, False),
        ([0.0, 1e-3], NOISE, False, False),  # [montecarlo] measurement_noise = false
        ([0.0, 0.0], {}, True, True),
    ],
)
def test_measurement_noise_is_on_where_a_level_can_be_above_zero(levels, table, override, on):
    from jgsmc.config.noise import measurement_noise

    scenario = {"uncertainty": {"noise_q": levels, "noise_dq": [0.0, 0.0]}}
    sampler = parse_distributions(table, paper_scenario()) if table else None
    assert measurement_noise(scenario, sampler, override) is on


def test_tuning_and_montecarlo_decide_measurement_noise_alike():
    """``build_problem`` and ``jgsmc montecarlo`` both ask jgsmc.config.noise."""
    from pathlib import Path

    from jgsmc import config as C
    from jgsmc.config.montecarlo import load_study

    doc = C.read_toml(Path(__file__).resolve().parents[1] / "configs/tune.toml")
    doc["tuning"]["distributions"] = dict(NOISE)
    doc["montecarlo"] = {"samples": 4, "distributions": dict(NOISE)}
    cfg = C.config_from_dict(doc)
    assert not cfg.simulation.control.measurement_noise  # the config's own arm is exact
    C.apply_precision(cfg)
    problem = C.build_problem(cfg, C.parse_tuning(cfg))
    assert problem.task.sim.control.measurement_noise
    assert load_study(cfg).noise
