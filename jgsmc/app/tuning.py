"""What the tuning study commands (``tune``, ``compare``, ``pareto``) share on the
command line: their arguments and the note they print about the start.

The ``[tuning]`` section itself is read and built into a problem by the config
package (``jgsmc.config.tuning``).
"""

from __future__ import annotations

from tuning.problem import Problem, diagonal_start_note


def add_study_arguments(parser, command: str, files: str) -> None:
    """CONFIG, --out and --force of a tuning study command (compare, pareto)."""
    parser.add_argument(
        "config",
        nargs="?",
        metavar="CONFIG",
        help="TOML config with a [tuning] section (default: configs/tune.toml)",
    )
    parser.add_argument(
        "--out",
        metavar="DIR",
        default=f"runs/{command}",
        help=f"where {files} go (default: runs/{command})",
    )
    parser.add_argument(
        "--force", action="store_true", help="replace DIR if it is a jgsmc run folder"
    )


def say_diagonal_start(problem: Problem) -> None:
    """``diagonal_start_note`` on stderr, if any: after every input check, so that
    bad input stays one line."""
    import sys

    if note := diagonal_start_note(problem):
        print(f"jgsmc: note: {note}", file=sys.stderr)


__all__ = ["add_study_arguments", "say_diagonal_start"]
