"""``jgsmc worst [CONFIG] [--out DIR] [--resume] [--force]``: the worst arm of the uncertainty set.

Per controller of the config: ``jgsmc.worstcase.search`` over the box of the
``[worst]`` distributions (or, without them, ``[montecarlo.distributions]``,
then ``[tuning.distributions]``), then the baselines of
``jgsmc.worstcase_baselines`` at the same budget of rollouts, from several
seeds. Each finished controller is one file written with ``atomic_write``, so
Ctrl-C keeps the finished ones and ``--resume`` runs only the rest. The run
folder:

    manifest.json, config.resolved.toml
    controllers/LABEL.json   the worst arm, its value, every trace
    worst-LABEL.toml         the worst arm as a config: jgsmc simulate runs it as it stands
    tracking-LABEL.png       the worst arm's tracking error against the nominal arm's
    convergence-LABEL.png    worst value against rollouts: the search and each baseline
    report.md

The ``[worst]`` section (all optional): controllers, objective (a metric,
default 'max_window'), joint, threshold (the specification "objective below
threshold": the value is then the robustness threshold - objective), starts,
steps, learning_rate, seed, k_sigma (normal fields' bound), max_corners, remat,
distributions, and ``[worst.baselines]``: methods, seeds, budget (0: the
search's rollouts), batch.
"""

from __future__ import annotations

import argparse
import json
import time
import tomllib
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jgsmc.app.runs import RESOLVED_CONFIG
from jgsmc.app.writes import atomic_write
from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import Field, check_keys, choice, integer, number
from jgsmc.config.limits import check_seed

KEYS = (
    "controllers",
    "objective",
    "joint",
    "threshold",
    "starts",
    "steps",
    "learning_rate",
    "seed",
    "k_sigma",
    "max_corners",
    "remat",
    "distributions",
    "baselines",
)
BASELINE_KEYS = ("methods", "seeds", "budget", "batch")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from jgsmc.app.runs import add_resumable_arguments

    add_resumable_arguments(
        parser,
        "worst",
        "TOML config (default: configs/tune.toml)",
        "complete the interrupted run of DIR (only the controllers not finished)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="validate CONFIG and DIR, print the search's size, and stop (writes nothing)",
    )


class Study(NamedTuple):
    cfg: object
    plant: object
    controllers: list
    sampler: object
    objective: object
    starts: int
    steps: int
    learning_rate: float
    seed: int
    k_sigma: float | None
    max_corners: int
    remat: int
    methods: tuple[str, ...]
    seeds: int
    budget: int
    batch: int

    @property
    def rollouts(self) -> int:
        return self.starts * (self.steps + 1)


def run(args) -> int:
    """The command. 0 done; 2 bad input (nothing run); 130 interrupted."""
    from jgsmc import config as C
    from jgsmc.app import interrupt
    from jgsmc.app.montecarlo import _check_same_study
    from jgsmc.app.runs import fingerprint, resumable_folder

    folder = resumable_folder("worst", args, lambda w: any((w / "controllers").glob("*.json")))
    cfg = C.load_config(_config_path(args, folder))
    C.apply_precision(cfg)
    study = load_study(cfg)
    _check_time(study)
    manifest = {
        "fingerprint": fingerprint(cfg),
        "controllers": [s.label for s in study.controllers],
    }
    if args.resume:
        _check_same_study(folder, manifest)
    if args.check:
        print(
            f"ok: {len(study.controllers)} controllers x {study.starts} starts x {study.steps} "
            f"steps, baselines {', '.join(study.methods) or 'none'} x {study.seeds} seeds at "
            f"{study.budget or study.rollouts:,} rollouts; would write {folder.out}"
        )
        return 0
    total = len(study.controllers)

    def interrupted() -> str:
        kept = len(list((folder.partial / "controllers").glob("*.json")))
        if not folder.kept():
            return "interrupted; nothing was kept"
        return (
            f"interrupted; {kept} of {total} controllers are kept in {folder.partial}; "
            f"finish with: jgsmc worst --out {folder.out} --resume"
        )

    interrupt.set_message(interrupted)
    with folder.staged(manifest) as work:
        if not args.resume:
            atomic_write(work / RESOLVED_CONFIG, C.resolved_toml(cfg))
        (work / "controllers").mkdir(exist_ok=True)
        records = []
        for spec in study.controllers:
            path = work / "controllers" / f"{spec.label}.json"
            if not path.exists():
                interrupt.check()
                write_controller(study, spec, work)
            records.append(json.loads(path.read_text()))
        interrupt.check()
        atomic_write(work / "report.md", report_markdown(study, records))
    print(report_markdown(study, records))
    print(f"results in {folder.out}")
    return 0


def _config_path(args, folder):
    from jgsmc.config.load import builtin_config_path

    if args.config:
        return args.config
    if args.resume:
        return folder.saved_config()
    return builtin_config_path("tune.toml")


# ---------------------------------------------------------------------------
# The [worst] section, validated before anything runs


def _distributions(cfg, t: dict) -> tuple[dict, str]:
    if "distributions" in t:
        return t["distributions"], "worst.distributions"
    for section in ("montecarlo", "tuning"):
        d = cfg.sections.get(section, {})
        if isinstance(d, dict) and isinstance(d.get("distributions"), dict):
            return d["distributions"], f"{section}.distributions"
    raise ConfigError(
        "worst.distributions",
        "the config has no uncertainty set to search",
        "add a [worst.distributions] table (the format of [montecarlo.distributions])",
    )


def _objective(t: dict, n: int):
    from jgsmc.montecarlo import base_name
    from jgsmc.worstcase import PER_JOINT, Objective

    names = tuple(f for f in _metric_names())
    metric = t.get("objective", "max_window")
    if not isinstance(metric, str) or base_name(metric) not in names or metric != base_name(metric):
        raise ConfigError(
            "worst.objective", f"unknown metric {metric!r}", f"use one of {', '.join(names)}"
        )
    joint, threshold = t.get("joint"), t.get("threshold")
    if joint is not None:
        if metric not in PER_JOINT:
            raise ConfigError("worst.joint", f"{metric} is not per joint", "leave joint out")
        joint = integer(joint, "worst.joint", 1)
        if joint > n:
            raise ConfigError("worst.joint", f"is {joint}, the arm has {n} joints", f"use 1 to {n}")
        joint -= 1
    if threshold is not None:
        threshold = number(threshold, "worst.threshold", Field(False))
    return Objective(metric, joint, threshold)


def _metric_names() -> tuple[str, ...]:
    from jgsmc.config.montecarlo import metric_names as names

    return names()


def load_study(cfg) -> Study:
    """Validate ``cfg.sections['worst']`` and build everything a run needs."""
    from jgsmc import config as C
    from jgsmc.config.distributions import parse_distributions
    from jgsmc.config.montecarlo import select_controllers
    from jgsmc.worstcase import box
    from jgsmc.worstcase_baselines import METHODS, installed

    t = cfg.sections.get("worst", {})
    if not isinstance(t, dict):
        raise ConfigError("worst", "is not a table", "write it as a [worst] table")
    check_keys(t, KEYS, "worst")
    table, where = _distributions(cfg, t)
    sampler = parse_distributions(table, C.build_scenario(cfg), where)
    k_sigma = t.get("k_sigma")
    k_sigma = (
        None if k_sigma is None else number(k_sigma, "worst.k_sigma", Field(False, bound="> 0"))
    )
    try:
        box(sampler, k_sigma)
    except ValueError as e:
        raise ConfigError("worst.k_sigma", str(e)) from None
    b = t.get("baselines", {})
    if not isinstance(b, dict):
        raise ConfigError("worst.baselines", "is not a table", "write it as [worst.baselines]")
    check_keys(b, BASELINE_KEYS, "worst.baselines")
    methods = b.get("methods", list(METHODS))
    if not isinstance(methods, list):
        raise ConfigError("worst.baselines.methods", "expected an array", f"choose from {METHODS}")
    methods = tuple(
        choice(m, f"worst.baselines.methods[{i}]", METHODS) for i, m in enumerate(methods)
    )
    for m in methods:
        if not installed(m):
            extra = "cma" if m == "cma-es" else "taliro"
            raise ConfigError(
                "worst.baselines.methods", f"{m} is not installed", f"pip install 'jgsmc[{extra}]'"
            )
    return Study(
        cfg=cfg,
        plant=C.build_plant(cfg),
        controllers=select_controllers(C.build_controllers(cfg), t.get("controllers")),
        sampler=sampler,
        objective=_objective(t, cfg.n_joints),
        starts=integer(t.get("starts", 64), "worst.starts", 1),
        steps=integer(t.get("steps", 100), "worst.steps", 0),
        learning_rate=number(
            t.get("learning_rate", 0.05), "worst.learning_rate", Field(False, bound="> 0")
        ),
        seed=check_seed(integer(t.get("seed", 0), "worst.seed", 0), "worst.seed"),
        k_sigma=k_sigma,
        max_corners=integer(t.get("max_corners", 16), "worst.max_corners", 0),
        remat=integer(t.get("remat", 1), "worst.remat", 0),
        methods=methods,
        seeds=integer(b.get("seeds", 3), "worst.baselines.seeds", 1),
        budget=integer(b.get("budget", 0), "worst.baselines.budget", 0),
        batch=integer(b.get("batch", 256), "worst.baselines.batch", 1),
    )


def _check_time(study: Study) -> None:
    """Refuse, before any work, a search that cannot end within --budget even at this
    machine's peak rate: each of its starts x (steps + 1) rollouts is a gradient of
    the run's steps (jgsmc.app.bounds, docs/cli.md "Size bounds and input limits")."""
    from jgsmc.app import bounds

    per_rollout = bounds.step_flops(study.cfg.n_joints, gradient=True) * study_sim(study).steps
    rollouts = len(study.controllers) * study.starts * (study.steps + 1)
    bounds.check_time_floor(
        rollouts * per_rollout, "worst.steps", f"a search of {rollouts:,} rollouts"
    )


# ---------------------------------------------------------------------------
# One controller


def study_sim(study: Study):
    from jgsmc.config.build import run_sim
    from jgsmc.sim import Checkpoint

    sim = run_sim(study.cfg)
    segment = study.remat if study.remat and sim.steps % study.remat == 0 else 0
    return sim._replace(checkpoint=Checkpoint(segment))


def write_controller(study: Study, spec, work: Path) -> None:
    """Search, baselines, the worst-arm config and the two figures of one controller;
    its record last (what --resume looks for)."""
    import jax

    from jgsmc.app import interrupt
    from jgsmc.worstcase import arm_values, best_so_far, box, search
    from jgsmc.worstcase_baselines import baselines

    sim, obj = study_sim(study), study.objective
    start = time.perf_counter()
    wc = jax.device_get(
        search(
            study.plant,
            spec.controller,
            spec.gains,
            study.sampler,
            sim,
            obj,
            jax.random.key(study.seed),
            study.starts,
            study.steps,
            learning_rate=study.learning_rate,
            k_sigma=study.k_sigma,
            max_corners=study.max_corners,
        )
    )
    search_wall = time.perf_counter() - start
    interrupt.check()
    budget = study.budget or study.rollouts
    start = time.perf_counter()
    found = baselines(
        study.plant,
        spec.controller,
        spec.gains,
        study.sampler,
        sim,
        obj,
        budget=budget,
        seeds=range(study.seeds),
        methods=study.methods,
        batch=study.batch,
        k_sigma=study.k_sigma,
    )
    baseline_wall = time.perf_counter() - start
    b = box(study.sampler, study.k_sigma)
    nominal, arrays = tracking_arrays(study, spec, wc.scenario)
    record = {
        "controller": spec.label,
        "objective": {k: v for k, v in obj._asdict().items() if k != "of"},
        "value": float(wc.value),
        "nominal": nominal,
        "arm": arm_values(b, wc.u),
        "u": np.asarray(wc.u).tolist(),
        "diverged_starts": int(np.sum(wc.diverged)),
        "search": {
            "rollouts": np.asarray(wc.rollouts).tolist(),
            "worst": best_so_far(obj, wc.trace).tolist(),
            "wall": search_wall,
        },
        "baselines": {
            m: [
                {
                    "seed": f.seed,
                    "rollouts": f.rollouts.tolist(),
                    "worst": f.worst.tolist(),
                    "value": f.value,
                    "diverged": f.diverged,
                }
                for f in fs
            ]
            for m, fs in found.items()
        },
        "baseline_wall": baseline_wall,
    }
    atomic_write(work / f"worst-{spec.label}.toml", worst_config(study, spec, b, wc.u))
    from jgsmc.app import worst_plots

    worst_plots.tracking(arrays, spec.label, work / f"tracking-{spec.label}.png")
    worst_plots.convergence(record, work / f"convergence-{spec.label}.png")
    from jgsmc.app import faults
    from jgsmc.app.writes import write_json

    write_json(work / "controllers" / f"{spec.label}.json", record)
    faults.at("after-chunk")  # this controller is durable: a test's Ctrl-C lands here


def worst_config(study: Study, spec, b, u) -> str:
    """The config with the worst arm as its [scenario] and this controller alone."""
    from jgsmc.config.toml import resolved_toml, to_toml
    from jgsmc.worstcase import arm_values

    doc = tomllib.loads(resolved_toml(study.cfg))
    for section in ("montecarlo", "tuning", "worst"):
        doc.pop(section, None)
    doc["controller"] = [c for c in doc["controller"] if c["name"] == spec.label]
    for field, v in arm_values(b, u).items():
        owner = doc["scenario"] if field in ("q0", "dq0") else doc["scenario"]["uncertainty"]
        owner[field] = v["value"]
    head = (
        f"# The worst arm jgsmc worst found for {spec.label} ({study.objective.metric}); "
        "run it with jgsmc simulate.\n"
    )
    return head + to_toml(doc)


def tracking_arrays(study: Study, spec, worst_scn):
    """The nominal arm's objective value, and {t, e_nominal, e_worst} [deg] for the figure."""
    import jax

    from jgsmc.scan import rollout
    from jgsmc.sim import SaveAt
    from jgsmc.worstcase import objective_value

    sim = study_sim(study)
    sim = sim._replace(save=SaveAt(sim.save.every or 1))
    base = study.sampler.base
    out = {}
    for name, scn in (("nominal", base), ("worst", worst_scn)):
        res = jax.device_get(rollout(study.plant, spec.controller, spec.gains, scn, sim))
        out[f"e_{name}"] = np.degrees(np.asarray(res.traj.e))
        out["t"] = np.asarray(res.traj.t)
        out[f"v_{name}"] = float(objective_value(study.objective, res.metrics))
    return out["v_nominal"], out


# ---------------------------------------------------------------------------
# report.md


def _stats(values: list[float]) -> str:
    v = np.asarray(values, float)
    if v.size == 1:
        return f"{v[0]:.4g}"
    return f"{np.median(v):.4g} ({v.min():.4g} to {v.max():.4g})"


def report_markdown(study: Study, records: list[dict]) -> str:
    obj = study.objective
    what = obj.metric + (f", joint {obj.joint + 1}" if obj.joint is not None else "")
    if obj.threshold is not None:
        what = f"robustness {obj.threshold:g} - {what} (negative: the specification fails)"
    worse = "lowest" if obj.lower_is_worse else "highest"
    lines = [f"# Worst arm: {what}", "", f"The worst arm has the {worse} value.", ""]
    for r in records:
        lines += [
            f"## {r['controller']}",
            "",
            f"nominal arm {r['nominal']:.6g}; worst arm found {r['value']:.12g} "
            f"(worst-{r['controller']}.toml)",
            "",
            "| search | seeds | worst value (median, range over seeds) | rollouts |",
            "|---|---|---|---|",
            f"| gradient ascent, {study.starts} starts x {study.steps} steps | 1 | "
            f"{r['value']:.4g} | {r['search']['rollouts'][-1]:,} |",
        ]
        for m, fs in r["baselines"].items():
            spent = max(f["rollouts"][-1] for f in fs)
            lines.append(f"| {m} | {len(fs)} | {_stats([f['value'] for f in fs])} | {spent:,} |")
        at = [
            f"{k}[{i}] {b}" if np.ndim(v["value"]) else f"{k} {b}"
            for k, v in r["arm"].items()
            for i, b in enumerate(np.ravel(v["at_bound"]))
            if b
        ]
        lines += ["", "At a bound of the box: " + (", ".join(at) or "none"), ""]
        if r["diverged_starts"]:
            lines += [f"{r['diverged_starts']} starts met a diverged arm (not ranked).", ""]
    return "\n".join(lines)
