"""Run configurations: TOML read and checked, built into the library's objects,
written back. The layer between the kernel (``jgsmc``, ``tuning``) and the
command line (``jgsmc.app``): a Python user or a benchmark loads a shipped
config here exactly as ``jgsmc`` does, without the application.

Modules, by job:

- ``schema``: every section's field tables; ``fields``: the value checks;
  ``limits``: bounds on the file and its sizes; ``errors``: ``ConfigError``;
- ``load``: TOML read and validated into a ``Config`` (``plant``: the
  ``[plant]`` section, ``chains``: a 3-D chain's model loaded once per source,
  ``usercode``: a config's own laws and arms, ``noise``: measurement noise on or off);
- ``build``: a ``Config`` built into the plant, scenario, controllers and ``Sim``;
- ``toml``: configs written back as TOML;
- ``tuning``: the ``[tuning]`` section and the ``tuning.problem.Problem`` it
  builds; ``distributions``: a distributions table read into a ``Sampler``;
- ``xla_loops``: how XLA:CPU runs the step loops for a command on a config.

The names below load on first use (PEP 562), so that importing this package,
as the command line does for its errors, does not load JAX.
"""

import importlib

# public name -> the module that defines it
_HOMES = {
    **dict.fromkeys(("ConfigError", "config_errors"), "jgsmc.config.errors"),
    **dict.fromkeys(
        ("Config", "builtin_config_path", "check_torque_lag", "config_from_dict",
         "controller_table", "divisor_near", "load_config", "read_toml"),
        "jgsmc.config.load",
    ),
    **dict.fromkeys(
        ("CHAIN_MODELS", "CHAIN_UNCERTAINTY_FIELDS", "GAIN_FIELDS", "MODELS",
         "UNCERTAINTY_FIELDS", "gain_fields"),
        "jgsmc.config.schema",
    ),
    "measurement_noise": "jgsmc.config.noise",
    **dict.fromkeys(
        ("BOUND_FACTOR", "ControllerSpec", "apply_precision", "blowup_bound",
         "build_controllers", "build_plant", "build_scenario", "run_sim"),
        "jgsmc.config.build",
    ),
    **dict.fromkeys(
        ("controller_to_dict", "controllers_to_toml", "gains_to_dict", "resolved_toml",
         "to_toml"),
        "jgsmc.config.toml",
    ),
    **dict.fromkeys(("build_problem", "parse_tuning"), "jgsmc.config.tuning"),
    "parse_distributions": "jgsmc.config.distributions",
}  # fmt: skip

__all__ = sorted(_HOMES)


def __getattr__(name: str):
    home = _HOMES.get(name)
    if home is None:
        raise AttributeError(f"module 'jgsmc.config' has no attribute {name!r}")
    value = getattr(importlib.import_module(home), name)
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__():
    return sorted(set(globals()) | set(_HOMES))
