"""``jgsmc tune [CONFIG] [--out DIR] [--resume] [--force]``: tune one controller's gains.

load -> validate -> build -> tune (snapshots into DIR) -> judge on the test
set -> write DIR: tuned.toml (the tuned ``[[controller]]``, as ``jgsmc simulate``
and ``jgsmc montecarlo`` read it), config.tuned.toml (the config with the tuned
controller added, ready to simulate), gains.json, history.json, report.md,
loss.png and the before/after figures. The run folder is written file by file
through ``atomic_write`` so that ``--resume`` can continue an interrupted run.
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from jgsmc.config.errors import ConfigError

SNAPSHOT = "snapshot.json"  # the loop's state, for --resume


def add_arguments(parser) -> None:
    from jgsmc.app.runs import add_resumable_arguments

    add_resumable_arguments(
        parser,
        "tune",
        "TOML config with a [tuning] section (default: configs/tune.toml)",
        "continue the interrupted run of DIR from its last snapshot",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress bar")
    parser.add_argument(
        "--check",
        action="store_true",
        help="validate CONFIG and DIR, print the problem's size, and stop (writes nothing)",
    )


def run(args) -> int:
    from jgsmc import config as C
    from jgsmc.app import faults, guards, interrupt
    from jgsmc.app.runs import RESOLVED_CONFIG, fingerprint, resumable_folder
    from jgsmc.app.tuning import say_diagonal_start
    from jgsmc.app.writes import atomic_write
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.problem import solve

    if args.resume and args.config:
        _refuse_minmax_resume(C.parse_tuning(C.load_config(args.config)), args.out)
    folder = resumable_folder("tune", args, lambda work: (work / SNAPSHOT).is_file())
    out = folder.out
    if args.config:
        path = args.config
    else:
        path = folder.saved_config() if args.resume else C.builtin_config_path("tune.toml")
    cfg = folder.as_final(C.load_config(path))
    settings = parse_tuning(cfg)
    if args.resume:
        _refuse_minmax_resume(settings, out)
    guards.check_tune(cfg, settings)
    C.apply_precision(cfg)
    problem = build_problem(cfg, settings)
    minmax = settings.loss.risk == "worst"
    if minmax:
        _check_box(problem)
    fp = fingerprint(cfg)
    if args.resume and (folder.manifest() or {}).get("fingerprint") != fp:
        raise ConfigError(
            "--resume",
            f"{folder.partial} was tuned with another config (or version)",
            "resume with the same config (or without CONFIG: the saved one), "
            "or start over with --force",
        )
    if args.resume:
        _check_snapshot(folder.partial / SNAPSHOT, out)
    if args.check:
        say_diagonal_start(problem)
        print(
            f"ok: {problem.spec.label}: {problem.gm.size} free gains "
            f"({', '.join(problem.gm.free_names)}), {settings.loop.steps} steps of "
            f"{settings.data.train_batch} x {settings.steps:,}-step rollouts; would write {out}"
        )
        return 0
    steps = settings.loop.steps
    saved = {"step": None}

    def interrupted() -> str:
        snap = folder.partial / SNAPSHOT
        if not folder.kept() or not snap.is_file():
            return "interrupted before the first snapshot; nothing was kept" + _untouched(out)
        step = saved["step"] if saved["step"] is not None else _snapshot_step(snap)
        return (
            f"interrupted; the snapshot after step {step} of {steps} is kept in "
            f"{folder.partial}{_untouched(out)}; continue with: jgsmc tune --out {out} --resume"
        )

    def on_snapshot(text: str) -> None:
        atomic_write(snap, text)
        saved["step"] = _snapshot_step(snap)
        faults.at("after-snapshot")

    interrupt.set_message(interrupted)
    with folder.staged({"fingerprint": fp}) as work:
        say_diagonal_start(problem)
        snap = work / SNAPSHOT
        if not args.resume:
            atomic_write(work / RESOLVED_CONFIG, C.resolved_toml(cfg))
        warn = lambda s: print(f"jgsmc: warning: {s}", file=sys.stderr)  # noqa: E731
        with progress_bar(steps, args.quiet) as on_step:
            if minmax:
                result = _minmax(problem, settings, on_step, warn)
            else:
                result = solve(
                    problem,
                    settings,
                    resume_from=snap.read_text() if snap.is_file() else None,
                    on_step=on_step,
                    on_snapshot=on_snapshot,
                    log=warn,
                )
        interrupt.check()
        write_outputs(work, cfg, settings, problem, result)
    pick = picked_check(result)
    said = "" if pick is None else f"; {_pick_text(pick)}"
    print(
        f"tuned {problem.spec.label}: loss {result.best_loss:.6g} ({result.stopped}{said}); "
        f"results in {out}"
    )
    return 0


def _minmax(problem, settings, on_step, log):
    """Min-max tuning (``[tuning.loss] risk = "worst"``, ``tuning.minmax``)."""
    from tuning.minmax import tune_minmax

    return tune_minmax(problem, settings, on_step=on_step, log=log)


def _refuse_minmax_resume(settings, out) -> None:
    """Min-max tuning keeps its adversarial arms in memory and writes no checkpoint,
    so an interrupted run has nothing to continue from."""
    if settings.loss.risk == "worst":
        raise ConfigError(
            "--resume",
            'min-max tuning (risk = "worst") writes no checkpoint to resume from',
            f"run it again from the start: jgsmc tune CONFIG --out {out} --force",
        )


def _check_box(problem) -> None:
    """Min-max tuning searches the box of the sampler's support: a normal field has none."""
    for d in problem.sampler.dists:
        if d.kind == "normal":
            raise ConfigError(
                f"tuning.distributions.{d.field}",
                'is normal: min-max tuning (risk = "worst") searches the box of the '
                "support, and a normal field has none",
                'make it uniform or truncnormal (dist = "truncnormal" with low and high)',
            )


def picked_check(result):
    """The validation check whose point ``result`` returns, or None (no validation
    arms, or no finite check)."""
    from tuning.optimize import best_check

    return best_check(result.validations)


def _pick_text(pick: dict) -> str:
    return (
        f"picked on the validation arms after {pick['evals']} steps: validation loss "
        f"{pick['loss']:.6g}, training loss {pick['train']:.6g}"
    )


def _untouched(out: Path) -> str:
    return f" ({out} is untouched)" if out.exists() else ""


def _check_snapshot(path: Path, out: Path) -> None:
    """A damaged snapshot (truncated, edited) is refused before any work: the
    steps it held cannot be recomputed from anything else in the folder."""
    import json

    if not path.exists():
        return  # interrupted before the first snapshot: --resume starts at step 0
    try:
        doc = json.loads(path.read_text())
        ok = isinstance(doc, dict) and {"loop", "state", "best_theta", "step"} <= set(doc)
        why = "" if ok else "not a tuning snapshot"
    except (OSError, ValueError) as e:
        why = " ".join(str(e).split())
    if why:
        raise ConfigError(
            "--resume",
            f"the snapshot {path} is damaged ({why})",
            f"start the run over with: jgsmc tune CONFIG --out {out} --force",
        )


def _snapshot_step(path: Path):
    import json

    try:
        return json.loads(path.read_text()).get("step")
    except (OSError, ValueError):
        return "?"


@contextlib.contextmanager
def progress_bar(steps: int, quiet: bool):
    """An ``on_step`` callback showing progress (``jgsmc.app.progress``: a bar, or lines in a log);
    it also stops the loop between steps once Ctrl-C or SIGTERM asked."""
    from jgsmc.app import interrupt
    from jgsmc.app.progress import Progress

    bar = None

    def on_step(rec: dict) -> None:
        nonlocal bar
        if bar is None:  # a resumed run starts at its snapshot's step
            bar = Progress(steps, "tune", "step", "tuning.optimizer.steps", rec["step"], quiet)
        bar.set_postfix(loss=f"{rec['loss']:.4g}", best=f"{rec['best']:.4g}")
        bar.update(rec["step"] + 1 - bar.done)
        interrupt.check()

    try:
        yield on_step
    finally:
        if bar is not None:
            bar.bar.close()


def tuned_spec(problem, theta):
    """The tuned ``ControllerSpec``: the start's law and options, the tuned gains."""
    import jax

    from tuning.params import constrain

    gains = jax.device_get(constrain(problem.gm, theta))
    return problem.spec._replace(label=f"{problem.spec.label} tuned", gains=gains)


def write_outputs(out: Path, cfg, settings, problem, result) -> None:
    """Everything but the snapshot: TOML, JSON, the report and its figures."""
    from jgsmc import config as C
    from jgsmc.app.writes import atomic_write, write_json

    spec = tuned_spec(problem, result.best_theta)
    fragment = C.controllers_to_toml([spec])
    atomic_write(out / "tuned.toml", fragment)
    doc = {k: v for k, v in cfg.raw.items() if k != "tuning"}
    doc["controller"] = [C.controller_to_dict(problem.spec), C.controller_to_dict(spec)]
    atomic_write(out / "config.tuned.toml", C.to_toml(doc))
    gains = {
        "start": C.gains_to_dict(problem.spec.gains),
        "tuned": C.gains_to_dict(spec.gains),
        "free": list(problem.gm.free_names),
        "theta": list(result.best_theta),
    }
    write_json(out / "gains.json", gains)
    write_json(
        out / "history.json",
        {
            "stopped": result.stopped,
            "best_loss": result.best_loss,
            "history": result.history,
            "tests": result.tests,
            "validations": result.validations,
            "adversary_rounds": getattr(result, "rounds", None),
        },
    )
    figures = _figures(out, cfg, problem, spec, result)
    atomic_write(
        out / "report.md", _report(cfg, settings, problem, spec, result, figures, fragment)
    )


def _report(cfg, settings, problem, spec, result, figures, fragment) -> str:
    import numpy as np

    from jgsmc.app import tuning_report as report

    t_window = _report_window(cfg, settings)
    before, after, half = _test_metrics(problem, settings, spec, t_window)
    data = settings.data
    meta = {
        "config": cfg.path,
        "controller": f"{problem.spec.label} ({problem.spec.law})",
        "horizon": f"{settings.horizon:g} s at dt = {settings.dt:g} s",
        "loss": _loss_line(settings),
        "optimizer": _optim_line(settings),
        "training samples": f"{data.train_batch} "
        f"({'fresh each step' if data.fresh else 'fixed'}, seed {data.seed})",
        "test samples": f"{data.test_batch} (seed {data.test_seed})",
        "best training loss": f"{result.best_loss:.6g}",
    }
    pick = picked_check(result)
    if pick is not None:
        meta["tuned point"] = (
            f"{_pick_text(pick)} ({data.validation_batch} arms, seed {data.validation_seed})"
        )
    gm, tuned = problem.gm, np.concatenate([np.ravel(v) for v in spec.gains])
    return report.report_markdown(
        title=f"Tuning {problem.spec.label}",
        meta=meta,
        gains=report.gains_table(gm.names, gm.base, tuned, gm.free),
        table=report.before_after_table(before, after, t_window, half),
        stopped=result.stopped,
        figures=figures,
        fragment=fragment,
    )


def _report_window(cfg, settings) -> float:
    """The report's post-transient window: [simulation].t_window if inside the tuning
    horizon, else half of it."""
    t_w = cfg.simulation.t_window
    return t_w if t_w < settings.horizon else settings.horizon / 2


def _test_metrics(problem, settings, spec, t_window):
    """Per-sample columns on the test set: the start, the tuned gains, and the tuned
    gains at half the step (a check that they do not rely on the integrator)."""
    from jgsmc.app.tuning_report import columns
    from jgsmc.montecarlo import evaluate
    from tuning.problem import datasets

    _, test = datasets(problem, settings.data)
    task = problem.task
    cols = []
    for gains, halve in ((problem.spec.gains, 1), (spec.gains, 1), (spec.gains, 2)):
        sim = task.sim._replace(
            dt=task.sim.dt / halve, steps=task.sim.steps * halve, t_window=t_window
        )
        m = evaluate(task.plant, task.controller, gains, test, sim, chunk_size=64)
        cols.append(columns(m))
    return cols


def _figures(out: Path, cfg, problem, spec, result) -> list[str]:
    """loss.png, and before/after on the config's own scenario (the distribution's centre)."""
    import jax

    from jgsmc import config as C
    from jgsmc.app import plots
    from jgsmc.app.mc_plots import save
    from jgsmc.app.simulate import run_arrays
    from jgsmc.app.tuning_report import loss_figure
    from jgsmc.scan import rollout

    save(loss_figure(result.history, result.tests), out / "loss.png")
    from jgsmc.config.build import run_sim

    scenario, s = C.build_scenario(cfg), run_sim(cfg)
    runs = []
    for label, sp in (("before", problem.spec), ("after", spec)):
        noisy = problem.task.sim.control.measurement_noise
        sim = s._replace(control=s.control._replace(measurement_noise=noisy))
        res = rollout(problem.task.plant, sp.controller, sp.gains, scenario, sim)
        runs.append((sp._replace(label=f"{label}: {sp.label}"), jax.device_get(res)))
    arrays = run_arrays(runs, s.t_window)
    names = ["loss.png"]
    for j in range(arrays["q_ref"].shape[1]):
        for kind, make in (("error", plots.error_figure), ("torque", plots.torque_figure)):
            name = f"{kind}_joint{j + 1}.png"
            save(make(arrays, j), out / name)
            names.append(name)
    save(plots.overview_figure(arrays), out / "before_after.png")
    return names + ["before_after.png"]


def _loss_line(settings) -> str:
    ls = settings.loss
    track = f"{ls.tracking} after {ls.t_window:g} s" if ls.t_window else ls.tracking
    extra = [
        f"{w} x {name}"
        for name, w in (
            ("chattering", ls.chattering_weight),
            ("torque over limit", ls.torque_weight),
            (f"sigma outside {ls.sigma_margin:g} zeta", ls.sigma_weight),
            (f"loop rates over {ls.margin:g} of RK4's limit", ls.margin_weight),
        )
        if w
    ]
    risk = {
        "mean": "mean",
        "cvar": f"CVaR at alpha = {ls.alpha}",
        "smoothmax": f"smooth max at T = {ls.temperature}",
        "worst": _minmax_line(settings),
    }[ls.risk]
    return " + ".join([track, f"{ls.effort_weight:g} x {ls.effort}"] + extra) + f", {risk}"


def _minmax_line(settings) -> str:
    a = settings.adversary
    return (
        f"min-max: {1 - a.weight:g} x the mean over the sampled arms + {a.weight:g} x the mean "
        f"over {a.arms} adversarial arms (worst {a.objective}, a {a.starts} x {a.steps} "
        f"search every {a.every} steps, seed {a.seed})"
    )


def _optim_line(settings) -> str:
    o = settings.optim
    return (
        f"{o.optimizer}, lr {o.learning_rate:g} ({o.schedule}), {settings.loop.steps} steps, "
        "reverse-mode gradients"
    )


__all__ = ["add_arguments", "run", "tuned_spec", "write_outputs"]
