"""The ``jgsmc`` command: ``simulate`` here; ``montecarlo`` and ``tune`` dispatch to
their own modules (``jgsmc.montecarlo_cli``, ``tuning.cli``), imported only when used.

Exit status: 0 done; 2 bad input (a ``ConfigError`` or a usage error: one line
on stderr, no traceback, nothing written); 130 interrupted (nothing
half-written: a run folder appears only once complete, ``jgsmc.runs``).
"""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from pathlib import Path

from jgsmc import __version__
from jgsmc.errors import ConfigError

# command -> (module, one-line help); each module has add_arguments(parser) and run(args) -> int.
PLUGINS = {
    "montecarlo": ("jgsmc.montecarlo_cli", "Monte-Carlo robustness study over sampled scenarios"),
    "tune": ("tuning.cli", "tune controller gains by gradient descent through the rollout"),
}
DESCRIPTION = "Simulate, stress-test and tune sliding-mode controllers of robot manipulators."
TRAJECTORY_FIELDS = ("q", "dq", "e", "tau", "surface")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    try:
        args = build_parser(argv).parse_args(argv)
        if args.run is None:
            build_parser([]).print_usage(sys.stderr)
            print("jgsmc: error: choose a command: simulate, montecarlo or tune", file=sys.stderr)
            return 2
        return int(args.run(args) or 0)
    except SystemExit as e:  # argparse: --help, --version (0) and usage errors (2)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except ConfigError as e:
        print(f"jgsmc: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("jgsmc: interrupted; nothing was written", file=sys.stderr)
        return 130


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser; a plugin's arguments are added only when argv names its command."""
    parser = argparse.ArgumentParser(prog="jgsmc", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"jgsmc {__version__}")
    parser.set_defaults(run=None)
    sub = parser.add_subparsers(title="commands", metavar="COMMAND")
    sim = sub.add_parser("simulate", help="simulate each controller of a config, write a run")
    sim.add_argument("config", nargs="?", metavar="CONFIG",
                     help="TOML config (default: the built-in configs/paper.toml)")  # fmt: skip
    sim.add_argument("--out", metavar="DIR", help="run folder (default: runs/simulate-<time>)")
    sim.add_argument("--force", action="store_true", help="replace DIR if it holds results")
    sim.set_defaults(run=simulate)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in PLUGINS.items():
        p = sub.add_parser(name, help=help_text)
        if name == chosen:
            plugin = _import_plugin(name, module)
            plugin.add_arguments(p)
            p.set_defaults(run=plugin.run)
    return parser


def _import_plugin(name: str, module: str):
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise ConfigError(name, f"not available ({e})", f"install or add {module}") from None


# ---------------------------------------------------------------------------
# simulate


def simulate(args) -> int:
    """load -> validate -> build -> one rollout per controller -> write the run folder."""
    from jgsmc import config as C
    from jgsmc.runs import check_target, default_run_dir, staged_run_dir

    cfg = C.load_config(args.config)
    out = Path(args.out) if args.out else default_run_dir("simulate")
    check_target(out, args.force)  # refuse before minutes of simulation, not after
    C.apply_precision(cfg)
    runs = run_controllers(cfg)
    rows = [_row(spec, res) for spec, res in runs]
    with staged_run_dir(out, args.force) as stage:
        write_run(stage, cfg, runs, rows)
    _print_summary(rows, cfg, out)
    return 0


def run_controllers(cfg) -> list:
    """[(ControllerSpec, Result as numpy)] for every controller of ``cfg``, in order."""
    import jax

    from jgsmc import config as C
    from jgsmc.rollout import rollout

    plant, scenario, sim = C.build_plant(cfg), C.build_scenario(cfg), cfg.simulation
    noise = C.uses_measurement_noise(cfg)
    runs = []
    for spec in C.build_controllers(cfg):
        start = time.perf_counter()
        result = rollout(plant, spec.controller, spec.gains, scenario, dt=sim.dt,
                         steps=sim.steps, save_every=sim.save_every, hold=sim.hold,
                         t_window=sim.t_window, measurement_noise=noise)  # fmt: skip
        result = jax.device_get(result)
        print(f"  {spec.label}: {time.perf_counter() - start:.1f} s", file=sys.stderr)
        runs.append((spec, result))
    return runs


def _row(spec, result):
    from jgsmc.report import make_row

    return make_row(spec, result)


def run_arrays(runs, t_window: float) -> dict:
    """The trajectories.npz layout (see ``jgsmc.plots``): controllers stacked on axis 0."""
    import numpy as np

    trajs = [res.traj for _, res in runs]
    arrays = {
        "names": np.array([spec.label for spec, _ in runs]),
        "laws": np.array([spec.law for spec, _ in runs]),
        "t": np.asarray(trajs[0].t),
        "q_ref": np.asarray(trajs[0].q_ref),
        "t_window": np.asarray(t_window),
        "diverged_time": np.array([float(res.diverged_time) for _, res in runs]),
    }
    for k in TRAJECTORY_FIELDS:
        arrays[k] = np.stack([np.asarray(getattr(tr, k)) for tr in trajs])
    return arrays


def write_run(folder: Path, cfg, runs, rows) -> None:
    """metrics.json/.csv/.md, config.resolved.toml, trajectories.npz and the figures."""
    import numpy as np

    from jgsmc import config as C
    from jgsmc import plots, report
    from jgsmc.runs import atomic_write, write_json

    sim = cfg.simulation
    meta = {"jgsmc": __version__, "config": str(cfg.path), "precision": cfg.precision,
            **sim._asdict()}  # fmt: skip
    write_json(folder / "metrics.json", report.metrics_document(rows, meta))
    atomic_write(folder / "metrics.csv", report.to_csv(rows))
    atomic_write(folder / "metrics.md", report.markdown_report(rows, sim.t_window))
    atomic_write(folder / "config.resolved.toml", C.resolved_toml(cfg))
    arrays = run_arrays(runs, sim.t_window)
    np.savez(folder / "trajectories.npz", **arrays)
    plots.write_figures(folder, arrays)


def _print_summary(rows, cfg, out: Path) -> None:
    from jgsmc.report import terminal_table

    print(terminal_table(rows, cfg.simulation.t_window))
    for r in rows:
        if r.diverged:
            print(f"jgsmc: warning: {r.name} DIVERGED at t = {r.diverged_time:.4g} s; "
                  "its metrics are not meaningful", file=sys.stderr)  # fmt: skip
    print(f"results in {out}")


if __name__ == "__main__":
    sys.exit(main())
