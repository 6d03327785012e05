"""``jgsmc simulate [CONFIG] [--out DIR] [--force]``: one rollout per controller.

load -> validate -> build -> one rollout per controller -> write the run
folder: metrics.json/.csv/.md, config.resolved.toml, trajectories.npz and the
figures (the paper's Figs. 1-6 for the built-in configs/paper.toml).
"""

from __future__ import annotations

import io
import sys
import time
from pathlib import Path

from jgsmc import __version__

TRAJECTORY_FIELDS = ("q", "dq", "e", "tau", "surface")


def add_arguments(parser) -> None:
    parser.add_argument(
        "config",
        nargs="?",
        metavar="CONFIG",
        help="TOML config (default: the built-in configs/paper.toml)",
    )
    parser.add_argument("--out", metavar="DIR", help="run folder (default: runs/simulate-<time>)")
    parser.add_argument(
        "--force", action="store_true", help="replace DIR if it is a jgsmc run folder"
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="validate CONFIG and DIR, print the run's size, and stop (writes nothing)",
    )


def run(args) -> int:
    from jgsmc import config as C
    from jgsmc.app import guards, interrupt
    from jgsmc.app.runs import RunFolder, default_run_dir

    cfg = C.load_config(args.config)
    out = Path(args.out) if args.out else default_run_dir("simulate")
    folder = RunFolder("simulate", out, force=args.force, config=args.config)
    folder.check()  # refuse before minutes of simulation, not after
    guards.check_simulate(cfg, len(cfg.controllers))
    if args.check:
        return _print_check(cfg, out)
    C.apply_precision(cfg)
    interrupt.set_message("interrupted; nothing was written")
    with folder.staged({"fingerprint": _fingerprint(cfg)}) as stage:
        runs = run_controllers(cfg)
        rows = [_row(spec, res) for spec, res in runs]
        interrupt.check()
        write_run(stage, cfg, runs, rows)
    _print_summary(rows, cfg, out)
    return 0


def _fingerprint(cfg) -> str:
    from jgsmc.app.runs import fingerprint

    return fingerprint(cfg)


def _print_check(cfg, out: Path) -> int:
    sim = cfg.simulation
    print(
        f"ok: {len(cfg.controllers)} controllers x {sim.steps:,} steps of dt = {sim.dt:g} s "
        f"({sim.horizon:g} s), {sim.steps // sim.save.every + 1:,} saved points each, "
        f"divergence bound {_bound(cfg):.4g}; would write {out}"
    )
    return 0


def _bound(cfg) -> float:
    from jgsmc.config.build import blowup_bound

    return blowup_bound(cfg)


# Steps per rollout segment: a few tenths of a second of a 2-link run, so
# progress, its ETA and Ctrl-C's check come about every second at most.
SEGMENT_STEPS = 2**15


def run_controllers(cfg) -> list:
    """[(ControllerSpec, Result as numpy)] for every controller of ``cfg``, in order."""
    import jax

    from jgsmc import config as C
    from jgsmc.app import interrupt
    from jgsmc.app.progress import Progress
    from jgsmc.config.build import run_sim

    plant, scenario, sim = C.build_plant(cfg), C.build_scenario(cfg), run_sim(cfg)
    specs = C.build_controllers(cfg)
    runs = []
    total = sim.steps * len(specs)
    with Progress(total, "simulate", "step", "simulation.horizon") as progress:
        for spec in specs:
            interrupt.check()
            start = time.perf_counter()
            progress.say(f"  {spec.label}: {sim.steps:,} steps ...")
            args = (plant, spec.controller, spec.gains, scenario, sim)
            result = jax.device_get(_rollout_in_segments(args, progress))
            progress.say(f"  {spec.label}: {time.perf_counter() - start:.1f} s")
            runs.append((spec, result))
    return runs


def _rollout_in_segments(args, progress):
    """``rollout(*args)``, in segments of about ``SEGMENT_STEPS`` for a long run:
    progress after each, and a stop between them."""
    from jgsmc import rollout, segments
    from jgsmc.app import interrupt

    sim = args[-1]
    if sim.steps <= SEGMENT_STEPS:
        result = rollout(*args)
        progress.update(sim.steps)
        return result
    seg = segments(*args)
    state, saved = seg.init(), []
    for length in segment_lengths(sim.steps, sim.save.every, SEGMENT_STEPS):
        interrupt.check()
        state, part = seg.update(state, length)
        saved.append(part)
        progress.update(length)
    return seg.finish(state, saved)


def segment_lengths(steps: int, every: int | None, target: int):
    """Lengths (multiples of ``every``) that add up to ``steps``, near ``target``:
    all equal where a divisor of the run lies within a factor 2 below ``target``
    (one program compiles), else equal but the last (two)."""
    unit = every or 1
    blocks = steps // unit
    per = max(1, min(blocks, round(target / unit)))
    per = next((d for d in range(per, per // 2, -1) if blocks % d == 0), per)
    full, rest = divmod(blocks, per)
    yield from [per * unit] * full
    if rest:
        yield rest * unit


def _row(spec, result):
    from jgsmc.app.report import make_row

    return make_row(spec, result)


def run_arrays(runs, t_window: float) -> dict:
    """The trajectories.npz layout (see ``jgsmc.app.plots``): controllers stacked on axis 0."""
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
    from jgsmc.app import plots, report
    from jgsmc.app.runs import RESOLVED_CONFIG
    from jgsmc.app.writes import atomic_write, write_json

    sim = cfg.simulation
    meta = {
        "jgsmc": __version__,
        "config": str(cfg.path),
        "precision": cfg.precision,
        "steps": sim.steps,
        **cfg.simulation_table,
    }
    write_json(folder / "metrics.json", report.metrics_document(rows, meta))
    atomic_write(folder / "metrics.csv", report.to_csv(rows))
    atomic_write(folder / "metrics.md", report.markdown_report(rows, sim.t_window))
    atomic_write(folder / RESOLVED_CONFIG, C.resolved_toml(cfg))
    arrays = run_arrays(runs, sim.t_window)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    atomic_write(folder / "trajectories.npz", buf.getvalue())
    plots.write_figures(folder, arrays)


def _print_summary(rows, cfg, out: Path) -> None:
    from jgsmc.app.report import terminal_table

    print(terminal_table(rows, cfg.simulation.t_window))
    for r in rows:
        if r.diverged:
            print(
                f"jgsmc: warning: {r.name} DIVERGED at t = {r.diverged_time:.4g} s "
                f"(|q| or |dq| past {_bound(cfg):.4g}); its metrics are not meaningful",
                file=sys.stderr,
            )
        elif r.flags:
            print(
                f"jgsmc: warning: {r.name}: non-finite {', '.join(r.flags)}; "
                "its metrics are not meaningful",
                file=sys.stderr,
            )
    print(f"results in {out}")
