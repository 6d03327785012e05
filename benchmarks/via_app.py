"""The benchmarks' one door into the application: shipped TOML configs read, checked
and built by the loader ``jgsmc`` itself uses, and the compare figures drawn as
``jgsmc compare`` draws them.

Every other benchmark imports the library only (tests/test_structure.py). A config
is read here rather than rebuilt by hand in each benchmark so that a benchmark
measures exactly the problem the command runs; this module goes when the config
split (issue 35, item 1) gives configs a loader outside ``jgsmc.app``.
"""

from __future__ import annotations

from pathlib import Path


def load(path, precision: bool = True):
    """The validated config at ``path``, with its precision applied to JAX (``precision``)."""
    from jgsmc.app import config as C

    cfg = C.load_config(Path(path))
    if precision:
        C.apply_precision(cfg)
    return cfg


def from_dict(doc: dict, path):
    """The validated config of a TOML document already read (``path``: where relative
    files are found)."""
    from jgsmc.app import config as C

    return C.config_from_dict(doc, path)


def parts(cfg):
    """(plant, scenario, controller specs) of a config."""
    from jgsmc.app import config as C

    return C.build_plant(cfg), C.build_scenario(cfg), C.build_controllers(cfg)


def settings(cfg, check: bool = False):
    """The ``[tuning]`` section's ``tuning.problem.TuningSettings`` (with ``check``, the
    size guards ``jgsmc tune`` applies, then the config's precision)."""
    from jgsmc.app import config as C
    from jgsmc.app import guards
    from jgsmc.app.tuning import parse_tuning

    out = parse_tuning(cfg)
    if check:
        guards.check_tune(cfg, out)
        C.apply_precision(cfg)
    return out


def problem(cfg, settings, label: str | None = None):
    """The ``tuning.problem.Problem`` of ``settings`` (``label``: another controller)."""
    from jgsmc.app.tuning import build_problem

    return build_problem(cfg, settings, label)


def sampler(table: dict, base, where: str = "distributions"):
    """The ``jgsmc.distributions.Sampler`` of a config's distributions table around ``base``."""
    from jgsmc.app.distributions import parse_distributions

    return parse_distributions(table, base, where)


def write_compare(out: Path, doc: dict, title: str) -> None:
    """A comparison's compare.json and ecdf.png in ``out``, as ``jgsmc compare`` writes them."""
    from jgsmc.app.writes import write_json

    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "compare.json", doc)
    figures(doc, title, out / "ecdf.png")


def figures(doc: dict, title: str, ecdf: Path, curves: Path | None = None) -> None:
    """A comparison's figures at the paths given (ecdf, and the loss curves if a path)."""
    from jgsmc.app.compare import comparison_figure, ecdf_figure
    from jgsmc.app.mc_plots import save

    save(ecdf_figure(doc, title), ecdf)
    if curves is not None:
        save(comparison_figure(doc), curves)


def xla_loops(command: str, config) -> None:
    """XLA:CPU's step loops as ``jgsmc COMMAND`` runs them for ``config``; call before
    JAX starts."""
    from jgsmc.app import xla_loops as loops

    loops.apply(command, Path(config))


def uncertainty_set(path, section: str, label: str):
    """(plant, controller spec, sampler, run Sim) of a config's controller ``label`` and
    the distributions of its ``[section]`` (``montecarlo`` or ``tuning``), as
    ``jgsmc worst`` reads them."""
    from jgsmc.app.distributions import parse_distributions
    from jgsmc.app.guards import run_sim

    cfg = load(path)
    plant, scenario, specs = parts(cfg)
    table = cfg.sections[section]["distributions"]
    sampler = parse_distributions(table, scenario, f"{section}.distributions")
    return plant, next(s for s in specs if s.label == label), sampler, run_sim(cfg)


def to_toml(doc: dict) -> str:
    """A TOML document's text, as ``jgsmc`` writes configs."""
    from jgsmc.app.config import to_toml as write

    return write(doc)
