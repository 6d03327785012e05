"""``jgsmc plot RUN [--only NAMES] [--out DIR] [--force] [--title TEXT]``: a finished
run's figures drawn again.

A simulate run (a folder holding trajectories.npz) gets ``jgsmc.app.plots``'
figures, for all or some of its controllers; a compare run (a folder holding
compare.json) gets ecdf.png, and compare.png where it has the baselines' curves
(``jgsmc.app.compare``'s figures, as ``jgsmc compare`` draws them).
"""

from __future__ import annotations

from pathlib import Path

from jgsmc.app.plots import save, select, write_figures


def add_arguments(parser) -> None:
    parser.add_argument(
        "run",
        type=Path,
        metavar="RUN",
        help="a finished simulate run folder (it holds trajectories.npz), or a compare "
        "run folder (it holds compare.json)",
    )
    parser.add_argument(
        "--only", metavar="NAMES", help="comma-separated controller names (default: all)"
    )
    parser.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="where to write the figures (default: the run folder); a folder that "
        "holds files is refused without --force",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="write the figures into a --out DIR that holds files (replacing figures of "
        "the same names, keeping every other file)",
    )
    parser.add_argument(
        "--title",
        metavar="TEXT",
        help="a compare run's ecdf.png title (default: the run folder's name)",
    )


def run(args) -> int:
    """Redraw a run's figures."""
    from jgsmc.app.runfiles import read_trajectories
    from jgsmc.config.errors import ConfigError

    if (args.run / "compare.json").is_file():
        return _compare_run(args)
    path = args.run / "trajectories.npz"
    if not path.is_file():
        raise ConfigError(
            "RUN", f"{args.run} holds no trajectories.npz", "give a simulate run folder"
        )
    arrays = read_trajectories(path)
    if args.only:
        names = [s.strip() for s in args.only.split(",")]
        known = [str(n) for n in arrays["names"]]
        for n in names:
            if n not in known:
                raise ConfigError("--only", f"no controller named {n!r}", f"choose from {known}")
        arrays = select(arrays, names)
    out = args.out or args.run
    if args.out is not None:
        _check_out(args.out, args.force)
    for p in write_figures(out, arrays):
        print(p)
    return 0


def _compare_run(args) -> int:
    """Redraw a compare run's ecdf.png, and its compare.png where it has the baselines'
    curves (a gradient-only study's compare.json has none)."""
    import json

    from jgsmc.app.compare import comparison_figure, ecdf_figure
    from jgsmc.config.errors import ConfigError

    if args.only:
        raise ConfigError("--only", "names a simulate run's controllers", "leave it out")
    try:
        doc = json.loads((args.run / "compare.json").read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ConfigError(
            "RUN", f"{args.run}/compare.json cannot be read ({type(e).__name__})", "rerun compare"
        ) from None
    out = args.out or args.run
    if args.out is not None:
        _check_out(args.out, args.force)
        out.mkdir(parents=True, exist_ok=True)
    save(ecdf_figure(doc, args.title or args.run.resolve().name), out / "ecdf.png")
    print(out / "ecdf.png")
    if "cma-es" in doc:
        save(comparison_figure(doc), out / "compare.png")
        print(out / "compare.png")
    return 0


def _check_out(out: Path, force: bool) -> None:
    """--out DIR follows the run folders' rule: a folder holding files is not
    written into without --force, and --force deletes nothing."""
    from jgsmc.config.errors import ConfigError

    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} exists and is not a folder", "choose another path")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ConfigError(
            "--out",
            f"{out} already holds files",
            "pass --force to write the figures among them (other files are kept), "
            "or choose another --out",
        )
