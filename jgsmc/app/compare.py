"""``jgsmc compare [CONFIG] [--out DIR] [--force]``: gradient tuning against CMA-ES and
random search, same loss, samples and budget (the study is ``tuning.compare``).

Writes compare.json (``tuning.compare.run_comparison``'s curves and summary),
compare.png (best training loss so far against rollouts and against wall time)
and ecdf.png (the held-out per-arm losses of each method's gains and of the
starting gains), and prints the summary and one line per budget.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np


def comparison_figure(doc: dict):
    """Best training loss so far against rollouts (left) and wall time (right)."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 3.6), layout="constrained")
    axes = fig.subplots(1, 2, sharey=True)
    for name, style in (("gradient", "-"), ("cma-es", "--"), ("random", ":")):
        if name not in doc:
            continue
        curve = doc[name]["curve"]
        best = [p["best"] for p in curve]
        axes[0].plot([p["rollouts"] for p in curve], best, style, label=name)
        axes[1].plot([p["wall"] for p in curve], best, style, label=name)
    axes[0].set_xlabel("rollouts spent (a gradient counted at its measured cost)", fontsize=9)
    axes[1].set_xlabel("wall time [s] (compiled before the clock starts)", fontsize=9)
    axes[0].set_ylabel("best training loss so far", fontsize=9)
    for ax in axes:
        ax.set_yscale("log")
        ax.grid(True, lw=0.4, alpha=0.5, which="both")
    axes[0].legend(fontsize=8)
    return fig


ECDF_LABELS = {
    "start": "start (the config's gains)",
    "gradient": "gradient",
    "cma-es": "CMA-ES",
    "random": "random search",
}


def ecdf_figure(doc: dict, title: str = ""):
    """The empirical CDF of the held-out per-arm loss of each method's best point
    and of the starting gains: the fraction of held-out arms at or below a loss.
    The right end of each curve is its worst arm."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 3.8), layout="constrained")
    ax = fig.add_subplot()
    for name, style in (("start", ":"), ("gradient", "-"), ("cma-es", "--"), ("random", "-.")):
        if name not in doc or "test_per_arm" not in doc[name]:
            continue
        x = np.sort(np.asarray(doc[name]["test_per_arm"], np.float64))
        y = np.arange(1, x.size + 1) / x.size
        label = f"{ECDF_LABELS[name]}: mean {np.mean(x):.4g}, worst {x[-1]:.4g}"
        ax.step(x, y, style, where="post", label=label)
    ax.set_xscale("log")
    ax.set_xlabel("held-out per-arm loss (log scale)", fontsize=9)
    ax.set_ylabel("fraction of held-out arms ≤ loss", fontsize=9)
    ax.grid(True, lw=0.4, alpha=0.5, which="both")
    ax.legend(fontsize=7, loc="lower right")
    if title:
        ax.set_title(title, fontsize=9)
    return fig


def budget_lines(doc: dict) -> list[str]:
    """One line per budget of ``by_budget``: each method's lowest training loss, its
    time to within 1 % and 0.1 % of the best either found, its held-out mean and
    worst arm, and with validation arms the check its point was picked at."""

    def when(hit):
        return "never" if hit is None else f"{hit['wall']:.1f} s"

    lines = []
    picks = doc.get("validation", {}).get("by_budget", [])
    for i, row in enumerate(doc["by_budget"]):
        parts = [f"{row['steps']} steps ({row['budget_rollouts']} rollouts):"]
        for name in ("gradient", "cma-es"):
            r = row.get(name)
            if r is None:
                parts.append(f"{name} not one generation")
                continue
            w = row["within_of_best"]
            pick = picks[i].get(name) if i < len(picks) else None
            at = "" if pick is None else f"; its point the check after {pick['evals']}"
            parts.append(
                f"{name} {r['best']:.7g} (1 % {when(w['0.01'].get(name))}, "
                f"0.1 % {when(w['0.001'].get(name))}; held out mean {r['test']:.5g}, "
                f"worst {r['test_worst']:.4g}{_draws_text(r)}{at})"
            )
        lower = worst_lower(row)
        if lower:
            parts.append(f"the gradient's worst arm the lower on {lower[0]} of {lower[1]} draws")
        lines.append(" ".join(parts))
        if i < len(doc.get("cma_seeds", [])):
            lines.append("  " + spread_text(doc["cma_seeds"][i]["summary"]))
    return lines


def spread_text(summary: dict) -> str:
    """One line of ``seed_spread``'s summary of a budget row."""
    names = {"test_worst": "test-set worst arm", "test_worst_median": "median worst arm"}
    parts = []
    for key, name in names.items():
        s = summary.get(key)
        if s:
            parts.append(
                f"{name} {s['median']:.6g} [{s['min']:.6g}, {s['max']:.6g}], "
                f"below the gradient's on {s['below_gradient']}"
            )
    runs = max((s["runs"] for s in summary.values()), default=0)
    return f"CMA-ES over {runs} seeds, median [least, most]: " + "; ".join(parts)


def _draws_text(r: dict) -> str:
    draws = r.get("test_worst_draws")
    if not draws:
        return ""
    return (
        f", median over {len(draws)} draws {r['test_worst_median']:.6g}, "
        f"worst of all {max(draws):.6g}"
    )


def worst_lower(row: dict):
    """(k, n): on k of the n held-out draws the gradient's worst arm is below
    CMA-ES's (strictly); None with one draw or without both methods."""
    g, c = row.get("gradient"), row.get("cma-es")
    if not (g and c and "test_worst_draws" in g):
        return None
    pairs = list(zip(g["test_worst_draws"], c["test_worst_draws"], strict=True))
    return sum(a < b for a, b in pairs), len(pairs)


def add_arguments(parser) -> None:
    from jgsmc.app.tuning import add_study_arguments

    add_study_arguments(parser, "compare", "compare.json, compare.png and ecdf.png")


def run(args) -> int:
    from jgsmc import config as C
    from jgsmc.app import guards, interrupt
    from jgsmc.app.mc_plots import save
    from jgsmc.app.runs import RunFolder, fingerprint
    from jgsmc.app.tuning import say_diagonal_start
    from jgsmc.app.writes import write_json
    from jgsmc.config.errors import config_errors
    from jgsmc.config.tuning import build_problem, parse_tuning
    from tuning.compare import run_comparison

    out = Path(args.out)
    folder = RunFolder("compare", out, force=args.force, config=args.config)
    folder.check()
    cfg = C.load_config(args.config or C.builtin_config_path("tune.toml"))
    settings = parse_tuning(cfg)
    guards.check_tune(cfg, settings)
    C.apply_precision(cfg)
    problem = build_problem(cfg, settings)
    interrupt.set_message("interrupted; nothing was written")
    with folder.staged({"fingerprint": fingerprint(cfg)}) as work:
        say_diagonal_start(problem)
        with config_errors():  # a budget too small for one population of a search
            doc = run_comparison(problem, settings, log=lambda s: print(s, file=sys.stderr))
        interrupt.check()
        write_json(work / "compare.json", doc)
        save(comparison_figure(doc), work / "compare.png")
        save(ecdf_figure(doc, Path(args.config or "configs/tune.toml").name), work / "ecdf.png")
    for k in ("start", "gradient", "cma-es", "random"):
        if k not in doc:
            continue
        if k == "start":
            d = doc[k]
            print(
                f"start: test loss {d['test']:.7g} (median {d['test_median']:.7g}, "
                f"worst arm {d['test_worst']:.4g})"
            )
            continue
        print(
            f"{k}: training loss {doc[k]['best']:.7g}, test loss {doc[k]['test']:.7g} "
            f"(median {doc[k]['test_median']:.7g}, worst arm {doc[k]['test_worst']:.4g}"
            f"{_draws_text(doc[k])}), {doc[k]['wall']:.1f} s"
        )
    rej = doc["gradient"]["rejected"]
    nonfinite = sum(1 for r in rej if not r["finite"])
    print(
        f"gradient: {len(rej)} of {doc['gradient']['evaluations']} steps rejected "
        f"({nonfinite} for a non-finite loss or gradient)"
    )
    print(f"gradient reaches CMA-ES's final loss: {doc['gradient_reaches_cma_final']}")
    print(f"within a tolerance of the best loss found: {doc['within_of_best']}")
    for line in budget_lines(doc):
        print(line)
    print(f"results in {out}")
    return 0


__all__ = [
    "budget_lines",
    "comparison_figure",
    "ecdf_figure",
    "spread_text",
    "worst_lower",
]
