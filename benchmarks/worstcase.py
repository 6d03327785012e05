"""The worst arm by gradient against Monte-Carlo, CMA-ES and PSY-TaLiRo (docs/worst-case.md).

    python benchmarks/worstcase.py --problems tune paper 4link panda eq16 --out worst.json

Per problem (a shipped config, its controller and uncertainty set, an
objective): ``jgsmc.worstcase.search`` from ``--starts`` starts for
``--steps`` steps; the Monte-Carlo worst of ``--mc`` arms (the issue's 10 000,
or what the machine allows); and Monte-Carlo, CMA-ES and PSY-TaLiRo at the
search's budget of rollouts from ``--seeds`` seeds each (``--mc-only``: the
Monte-Carlo worst alone). Every number is
written to ``--out`` (JSON) and printed as the doc's table rows. Wall times
include compilation and are of one shared machine: read them as ratios within
one run.

``--minmax`` compares instead mean-risk, CVaR and min-max tuning
(``tuning.minmax``) on configs/tune.toml and configs/tune-4link.toml
(``--configs``): each tuned for ``--tune-steps`` steps, then scored by a fresh
search from ``--score-seed`` (``--starts`` x ``--steps``, the same for all
three) on the per-arm tuning loss, and by the held-out mean of the test set;
the wall time is the tuning's, compilation included.

``--cost`` times instead, alternated, ``jgsmc tune configs/tune.toml`` and a
64-start, 100-step search of the same config (the issue's cost target).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
# name -> (config, where its uncertainty set is, controller, objective metric, k_sigma)
PROBLEMS = {
    "paper": ("montecarlo.toml", "montecarlo", "GSMC", "max_window", 3.0),
    "tune": ("tune.toml", "tuning", "GSMC", "max_window", None),
    "4link": ("tune-4link.toml", "tuning", "GSMC", "max_window", None),
    "panda": ("panda-montecarlo.toml", "montecarlo", "GSMC", "max_window", 3.0),
    "eq16": ("montecarlo.toml", "montecarlo", "GSMC", "eq16_margin", 3.0),
}


def load(name: str):
    from jgsmc import config as C
    from jgsmc.config.distributions import parse_distributions
    from jgsmc.sim import Checkpoint

    path, section, label, _, _ = PROBLEMS[name]
    cfg = C.load_config(ROOT / "configs" / path)
    C.apply_precision(cfg)
    spec = next(s for s in C.build_controllers(cfg) if s.label == label)
    table = cfg.sections[section]["distributions"]
    sampler = parse_distributions(table, C.build_scenario(cfg), f"{section}.distributions")
    plant, sim = C.build_plant(cfg), C.run_sim(cfg)
    return plant, spec, sampler, sim._replace(checkpoint=Checkpoint(1))


def timed(f):
    start = time.perf_counter()
    out = jax.block_until_ready(f())
    return out, time.perf_counter() - start


def arm_metrics(law, scenario, sim) -> dict:
    """Every ``Metrics`` field of one rollout of the found arm (which joint, Eq. 16, ...)."""
    from jgsmc.scan import rollout
    from jgsmc.sim import SaveAt

    m = jax.device_get(rollout(*law, scenario, sim._replace(save=SaveAt(None))).metrics)
    return {k: np.asarray(v).tolist() for k, v in m._asdict().items()}


def monte_carlo(law, sampler, sim, obj, k_sigma, name: str, args) -> dict:
    """{'mc_big': ...}: the worst of ``args.mc`` sampled arms, from ``args.seed``."""
    from jgsmc.worstcase_baselines import baselines

    (mc,), wall = timed(
        lambda: baselines(
            *law,
            sampler,
            sim,
            obj,
            budget=args.mc,
            seeds=[args.seed],
            methods=("monte-carlo",),
            batch=500,
            k_sigma=k_sigma,
        )["monte-carlo"]
    )
    print(f"{name}: Monte-Carlo worst of {args.mc}: {mc.value:.6g}, {wall:.0f} s", flush=True)
    return {"mc_big": {"n": args.mc, "value": mc.value, "wall": wall, "diverged": mc.diverged}}


def problem(name: str, args) -> dict:
    from jgsmc.worstcase import Objective, arm_values, best_so_far, box, search
    from jgsmc.worstcase_baselines import METHODS, baselines, installed

    plant, spec, sampler, sim = load(name)
    _, _, _, metric, k_sigma = PROBLEMS[name]
    obj = Objective(metric)
    law = (plant, spec.controller, spec.gains)
    if args.mc_only:
        out = {"problem": name, "config": PROBLEMS[name][0], "objective": metric}
        return out | monte_carlo(law, sampler, sim, obj, k_sigma, name, args)
    key = jax.random.key(args.seed)
    wc, wall = timed(
        lambda: search(*law, sampler, sim, obj, key, args.starts, args.steps, k_sigma=k_sigma)
    )
    wc = jax.device_get(wc)
    budget = int(wc.rollouts[-1])
    curve = best_so_far(obj, wc.trace)
    out = {
        "problem": name,
        "config": PROBLEMS[name][0],
        "objective": metric,
        "search": {
            "starts": args.starts,
            "steps": args.steps,
            "rollouts": budget,
            "value": float(wc.value),
            "wall": wall,
            "first_row": float(curve[0]),
            "diverged_starts": int(np.sum(wc.diverged)),
            "curve": [[int(r), float(v)] for r, v in zip(wc.rollouts, curve, strict=True)],
        },
        "arm": arm_values(box(sampler, k_sigma), wc.u),
        "u": np.asarray(wc.u).tolist(),
        "metrics": arm_metrics(law, wc.scenario, sim),
    }
    print(f"{name}: search {out['search']['value']:.6g} at {budget} rollouts, {wall:.0f} s")
    if args.mc:
        out |= monte_carlo(law, sampler, sim, obj, k_sigma, name, args)
    methods = tuple(m for m in METHODS if installed(m)) if args.seeds else ()
    out["baselines"] = {}
    for m in methods:
        found, wall = timed(
            lambda m=m: baselines(
                *law,
                sampler,
                sim,
                obj,
                budget=budget,
                seeds=range(args.seeds),
                methods=(m,),
                batch=min(256, budget),
                k_sigma=k_sigma,
            )[m]
        )
        values = [f.value for f in found]
        out["baselines"][m] = {
            "values": values,
            "median": statistics.median(values),
            "rollouts": [int(f.rollouts[-1]) for f in found],
            "wall": wall,
        }
        print(f"{name}: {m} over {args.seeds} seeds: {values} ({wall:.0f} s)")
    return out


def cost(args) -> dict:
    """Wall time of `jgsmc tune configs/tune.toml` and of a 64 x 100 search, alternated."""
    import tomllib

    from jgsmc.config.toml import to_toml

    doc = tomllib.loads((ROOT / "configs" / "tune.toml").read_text())
    doc["controller"] = [c for c in doc["controller"] if c["name"] == "GSMC"]
    doc["worst"] = {"starts": 64, "steps": 100, "baselines": {"methods": []}}
    times = {"tune": [], "worst": []}
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "worst.toml"
        cfg.write_text(to_toml(doc))
        for k in range(args.repeats):
            for command, config in (("tune", ROOT / "configs" / "tune.toml"), ("worst", cfg)):
                start = time.perf_counter()
                argv = [sys.executable, "-m", "jgsmc", command, str(config), "--out"]
                subprocess.run([*argv, f"{tmp}/{command}-{k}"], check=True, capture_output=True)
                times[command].append(time.perf_counter() - start)
                print(f"{command}: {times[command][-1]:.0f} s")
    med = {k: statistics.median(v) for k, v in times.items()}
    return {"times": times, "median": med, "ratio": med["worst"] / med["tune"]}


MINMAX_CONFIGS = {"tune": "tune.toml", "4link": "tune-4link.toml"}


def minmax_study(args) -> list:
    """Rows of docs/worst-case.md's min-max table: per config and risk, the found
    worst case, the held-out mean and the tuning's wall time."""
    from jgsmc import config as C
    from tuning.minmax import found_worst, tune_minmax
    from tuning.problem import AdversarySpec, datasets, objective, solve

    rows = []
    for name in args.configs:
        cfg = C.load_config(ROOT / "configs" / MINMAX_CONFIGS[name])
        C.apply_precision(cfg)
        settings = C.parse_tuning(cfg)
        settings = settings._replace(loop=settings.loop._replace(steps=args.tune_steps))
        problem = C.build_problem(cfg, settings)
        adversary = AdversarySpec(
            arms=args.arms, every=args.every, starts=args.adv_starts, steps=args.adv_steps
        )
        mean_loss = settings.loss._replace(risk="mean")
        evaluate = objective(problem, mean_loss, settings.checkpoint)[1]
        _, test = datasets(problem, settings.data)
        lam = settings.loss.effort_weight
        score = AdversarySpec(starts=args.starts, steps=args.steps, seed=args.score_seed)
        tuned = {}
        for risk in ("mean", "cvar", "worst"):  # all three tuned before any scoring search
            s = settings._replace(loss=settings.loss._replace(risk=risk), adversary=adversary)
            start = time.perf_counter()
            if risk == "worst":
                result = tune_minmax(problem, s)
            else:
                result = solve(problem, s)
            tuned[risk] = (result, time.perf_counter() - start)
            print(f"{name} {risk}: tuned in {tuned[risk][1]:.0f} s", flush=True)
        for risk, (result, wall) in tuned.items():
            theta = result.best_theta
            wc = jax.device_get(found_worst(problem, mean_loss, settings.checkpoint, theta, score))
            held = float(evaluate(jax.numpy.asarray(theta), test, lam)[0])
            row = {
                "config": MINMAX_CONFIGS[name],
                "risk": risk,
                "found_worst": float(wc.value),
                "held_out_mean": held,
                "wall": wall,
                "theta": np.asarray(theta).tolist(),
                "rounds": getattr(result, "rounds", None),
            }
            rows.append(row)
            print(
                f"| {row['config']} | {risk} | {row['found_worst']:.4g} | "
                f"{held:.4g} | {wall:.0f} s |",
                flush=True,
            )
            args.out.write_text(json.dumps(rows, indent=1))
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--problems", nargs="+", choices=list(PROBLEMS), default=["tune"])
    p.add_argument("--starts", type=int, default=16)
    p.add_argument("--steps", type=int, default=60)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--mc", type=int, default=10_000, help="Monte-Carlo arms (0: none)")
    p.add_argument("--mc-only", action="store_true", help="only the Monte-Carlo worst of --mc")
    p.add_argument("--cost", action="store_true", help="the cost target instead")
    p.add_argument("--repeats", type=int, default=1)
    p.add_argument("--minmax", action="store_true", help="the min-max tuning study instead")
    p.add_argument("--configs", nargs="+", choices=list(MINMAX_CONFIGS), default=["tune", "4link"])
    p.add_argument("--tune-steps", type=int, default=40, help="--minmax: each tuning's steps")
    p.add_argument("--arms", type=int, default=4, help="--minmax: adversarial arms kept")
    p.add_argument("--every", type=int, default=10, help="--minmax: steps between refreshes")
    p.add_argument("--adv-starts", type=int, default=8, help="--minmax: each refresh's starts")
    p.add_argument("--adv-steps", type=int, default=10, help="--minmax: each refresh's steps")
    p.add_argument("--score-seed", type=int, default=1, help="--minmax: the scoring search's")
    p.add_argument("--out", type=Path, required=True)
    args = p.parse_args()
    if args.mc_only and args.mc < 1:
        p.error("--mc-only needs --mc >= 1 (the Monte-Carlo arms to draw)")
    jax.config.update("jax_enable_x64", True)
    if args.minmax:
        minmax_study(args)
        return
    result = cost(args) if args.cost else [problem(name, args) for name in args.problems]
    args.out.write_text(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
