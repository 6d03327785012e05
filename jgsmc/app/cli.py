"""The ``jgsmc`` command: one entry, one subcommand per job.

    jgsmc simulate | montecarlo | tune | compare | pareto | worst | report | plot | export

Each subcommand lives in its own module of ``jgsmc.app`` with
``add_arguments(parser)`` and ``run(args) -> int``; a module is imported only
when its command is chosen, so ``jgsmc --help`` and bad input answer fast.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from jgsmc import __version__
from jgsmc.app import faults, interrupt, streams
from jgsmc.app.bounds import DEFAULT_BUDGET_HOURS
from jgsmc.app.runs import RESOLVED_CONFIG, partial_path
from jgsmc.app.writes import DISK_ERRORS
from jgsmc.config.errors import ConfigError

# command -> (module, one-line help)
COMMANDS = {
    "simulate": ("jgsmc.app.simulate", "simulate each controller of a config and write a run"),
    "montecarlo": ("jgsmc.app.montecarlo", "Monte-Carlo robustness study over sampled scenarios"),
    "tune": ("jgsmc.app.tune", "tune one controller's gains by gradient descent"),
    "compare": ("jgsmc.app.compare", "gradient tuning against CMA-ES and random search"),
    "pareto": ("jgsmc.app.pareto", "Pareto front of tracking against effort"),
    "worst": ("jgsmc.app.worst", "the worst arm of the uncertainty set, by gradient and baselines"),
    "report": ("jgsmc.app.report", "print a finished simulate run's tables"),
    "plot": ("jgsmc.app.replot", "redraw a finished simulate or compare run's figures"),
    "export": ("jgsmc.app.export", "serialize a (tuned) controller with jax.export"),
}
DESCRIPTION = "Simulate, stress-test and tune sliding-mode controllers of robot manipulators."
EPILOG = """exit status:
  0    done
  1    a disk error writing the run (one line; the run is not marked finished);
       otherwise a bug: a traceback (please report it)
  2    bad input: one line on stderr naming the field and the fix; nothing written
  130  interrupted (Ctrl-C or SIGTERM): what was kept and how to resume is printed

Run folders are staged beside --out and moved into place only when complete;
--force replaces only a jgsmc run folder; see docs/cli.md.

Run 'jgsmc COMMAND --help' for a command's options."""


# Commands that run a job: they take --budget and need a JAX backend.
RUNS = ("simulate", "montecarlo", "tune", "compare", "pareto")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if sys.stdout is None:  # started with stdout closed: nothing it prints would be seen
        print("jgsmc: error: standard output is closed; redirect it (> FILE)", file=sys.stderr)
        return 1
    try:
        with streams.guarded(), interrupt.handling():  # Ctrl-C: exit 130, never a traceback
            return _main(argv)
    except streams.StdoutError as e:
        print(f"jgsmc: error: cannot write to standard output ({e})", file=sys.stderr)
        streams.silence()
        return 1


def _main(argv: list[str]) -> int:
    prefix = "jgsmc"
    try:
        args = build_parser(argv).parse_args(argv)
        if args._command is None:
            print(
                "jgsmc: error: choose a command: " + ", ".join(COMMANDS) + "; see jgsmc --help",
                file=sys.stderr,
            )
            return 2
        prefix = f"jgsmc {args._name}"
        interrupt.set_prefix(prefix)
        if "--out=" in argv or any(
            a == "--out" and not b for a, b in zip(argv, argv[1:], strict=False)
        ):
            raise ConfigError(
                "--out", "is empty", "name a folder, or leave --out out for the default"
            )
        faults.load()
        return int(interrupt.run(lambda: _command(args)))
    except SystemExit as e:  # argparse: --help, --version (0) and usage errors (2)
        return e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
    except ConfigError as e:
        print(f"jgsmc: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2
    except OSError as e:
        if e.errno not in DISK_ERRORS:
            raise
        notes = "".join(f"; {n}" for n in getattr(e, "__notes__", ()))
        print(f"{prefix}: error: cannot write {e.filename}: {e.strerror}{notes}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:  # outside interrupt.run (argument parsing, imports)
        print("jgsmc: interrupted; nothing was written", file=sys.stderr)
        return 130


def _command(args) -> int:
    """The chosen command, after choosing how XLA:CPU runs its loops (before JAX
    starts: XLA reads that once). In the worker thread of ``interrupt.run``, so a
    Ctrl-C during these imports is answered at once too."""
    from jgsmc.app import faults
    from jgsmc.config import xla_loops

    faults.at("before-import")
    xla_loops.apply(args._name, _config_path(args))
    from jgsmc.app import bounds

    bounds.set_budget(getattr(args, "budget", DEFAULT_BUDGET_HOURS))
    if args._name in RUNS:
        _probe_backend()  # before any lock, staging folder or file is made
    return args._command(args) or 0


def _probe_backend() -> None:
    """Start JAX's backend now, so that a missing one (``JAX_PLATFORMS=gpu`` on a
    machine without) is one line, and XLA's own abort on bad ``XLA_FLAGS``
    comes before the run folder's lock and staging folder exist."""
    import jax

    try:
        jax.devices()
    except RuntimeError as e:
        first = next((line for line in str(e).splitlines() if line.strip()), "")
        raise ConfigError(
            "JAX_PLATFORMS",
            f"is {os.environ.get('JAX_PLATFORMS', '')!r}: JAX could not start a backend "
            f"({first[:200]})",
            "unset JAX_PLATFORMS, or name a backend this machine has (e.g. JAX_PLATFORMS=cpu)",
        ) from None


def _hours(text: str) -> float:
    """--budget's value: hours > 0, or inf."""
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of hours > 0 (or inf)")
    return value


def _config_path(args) -> Path | None:
    """The config the command will load, for jgsmc.config.xla_loops to read first."""
    if getattr(args, "config", None):
        return Path(args.config)
    if getattr(args, "resume", False) and getattr(args, "out", None):
        return partial_path(Path(args.out)) / RESOLVED_CONFIG
    return None


class _Parser(argparse.ArgumentParser):
    """argparse, with usage errors in one line (the usage is in --help)."""

    def error(self, message: str):
        print(f"{self.prog}: error: {message}; see {self.prog} --help", file=sys.stderr)
        raise SystemExit(2)


def build_parser(argv: list[str]) -> argparse.ArgumentParser:
    """The parser; a command's options are added only when argv names it."""
    parser = _Parser(
        prog="jgsmc",
        description=DESCRIPTION,
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"jgsmc {__version__}")
    parser.set_defaults(_command=None)
    sub = parser.add_subparsers(title="commands", metavar="COMMAND", parser_class=_Parser)
    chosen = next((a for a in argv if not a.startswith("-")), None)
    for name, (module, help_text) in COMMANDS.items():
        p = sub.add_parser(
            name,
            help=help_text,
            description=help_text,
            epilog=EPILOG,
            formatter_class=argparse.RawDescriptionHelpFormatter,
        )
        if name == chosen:
            command = importlib.import_module(module)
            command.add_arguments(p)
            if name in RUNS:
                p.add_argument(
                    "--budget",
                    type=_hours,
                    default=DEFAULT_BUDGET_HOURS,
                    metavar="HOURS",
                    help="refuse a run estimated to take longer than HOURS "
                    f"(default {DEFAULT_BUDGET_HOURS:g}; inf: no limit; docs/cli.md)",
                )
            p.set_defaults(_command=command.run, _name=name)
    return parser


if __name__ == "__main__":
    sys.exit(main())
