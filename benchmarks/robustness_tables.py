"""The tables of docs/robustness.md, from two finished ``jgsmc montecarlo`` runs.

    jgsmc montecarlo configs/montecarlo.toml      --out runs/robustness-montecarlo
    jgsmc montecarlo configs/montecarlo-hard.toml --out runs/robustness-montecarlo-hard
    python benchmarks/robustness_tables.py runs/robustness-montecarlo \
        runs/robustness-montecarlo-hard

Reads each run's summary.json (statistics, tolerances, paired wins), its
chunk files (the decimated error trajectories, for the settling time) and
samples.npz with metrics.csv (for the correlations the page quotes), and
prints the page's tables in markdown, then the figures its text quotes.
"""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np

MODELS = ("paper-centred", "hard")
LAWS = ("GSMC", "SMC", "Robust")


def g(x: float) -> str:
    return f"{x:.3g}"


def stats(run: Path) -> dict:
    return json.loads((run / "summary.json").read_text())


def metric(s: dict, law: str, name: str) -> dict:
    return s["controllers"][law]["metrics"][name]


def settle(run: Path, law: str, tol: float = 0.5) -> tuple[float, float, float]:
    """Median and p95 of the time from which |e| < tol on both joints, and the
    fraction of samples that never get there."""
    times = []
    for f in sorted((run / "chunks").glob(f"*-{law}-*.npz")):
        z = np.load(f)
        t, e = z["t"], np.abs(z["e_deg"]).max(axis=2)  # (samples, time)
        outside = e >= tol
        last = np.where(outside.any(axis=1), outside.shape[1] - np.argmax(outside[:, ::-1], 1), 0)
        times.append(np.where(last >= len(t), np.inf, t[np.minimum(last, len(t) - 1)]))
    times = np.concatenate(times)
    finite = times[np.isfinite(times)]  # inf: never inside the band
    never = 1.0 - finite.size / times.size
    if finite.size == 0:
        return np.inf, np.inf, never
    with np.errstate(invalid="ignore"):  # percentiles that reach the never-settled samples
        return float(np.median(times)), float(np.percentile(times, 95)), never


def columns(run: Path, law: str) -> dict[str, np.ndarray]:
    with open(run / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["controller"] == law]
    rows.sort(key=lambda r: int(r["sample"]))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0] if k != "controller"}


def main(runs: list[Path]) -> None:
    summaries = dict(zip(MODELS, map(stats, runs), strict=True))
    w = next(iter(summaries.values()))["study"]["t_window"]
    print(f"Answer: max error t >= {w:g} s [deg], median / p95 / worst per joint, P(> 0.2)\n")
    print("| model | controller | median, joint 1 / 2 | p95, joint 1 / 2 "
          "| worst, joint 1 / 2 | P(> 0.2°) |")  # fmt: skip
    print("|---|---|---|---|---|---|")
    for model, s in summaries.items():
        for i, law in enumerate(LAWS):
            m1, m2 = metric(s, law, "max_window_j1"), metric(s, law, "max_window_j2")
            p = s["controllers"][law]["tolerances"][0]["p_exceed"]
            print(
                f"| {model if i == 0 else ''} | {law} | {g(m1['p50'])} / {g(m2['p50'])} | "
                f"{g(m1['p95'])} / {g(m2['p95'])} | {g(m1['worst'])} / {g(m2['worst'])} | {p:g} |"
            )
    print(f"\nSteady state (t >= {w:g} s): maximum tracking error [deg]\n")
    print("| model | controller | joint | p5 | p50 | p95 | p99 | worst |")
    print("|---|---|---|---|---|---|---|---|")
    for model, s in summaries.items():
        first = True
        for j in (1, 2):
            for law in LAWS:
                m = metric(s, law, f"max_window_j{j}")
                cells = " | ".join(g(m[k]) for k in ("p5", "p50", "p95", "p99", "worst"))
                print(f"| {model if first else ''} | {law} | {j} | {cells} |")
                first = False
    print("\nPaired: fraction of the same samples where GSMC is better\n")
    print("| model | metric | GSMC vs SMC | GSMC vs Robust |")
    print("|---|---|---|---|")
    for model, s in summaries.items():
        pw = s["paired"]
        for i, (label, names) in enumerate(
            (
                (f"max error t ≥ {w:g} s, joint 1 / joint 2", ("max_window_j1", "max_window_j2")),
                (f"RMS error t ≥ {w:g} s, joint 1 / joint 2", ("rms_window_j1", "rms_window_j2")),
                ("effort ∫‖τ‖² dt", ("effort",)),
                ("peak torque, joint 1 / joint 2", ("peak_tau_j1", "peak_tau_j2")),
            )
        ):
            vs = [
                " / ".join(f"{pw[n][f'GSMC vs {o}']:.4g}" for n in names) for o in ("SMC", "Robust")
            ]
            print(f"| {model if i == 0 else ''} | {label} | {vs[0]} | {vs[1]} |")
    print("\nTransient and effort: medians (p95)\n")
    print("| model | controller | IAE joint 1 [deg s] | |e| < 0.5° on both joints from [s] "
          "| effort [N² m² s] | peak τ₁ [N m] | peak τ₂ [N m] |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for (model, s), run in zip(summaries.items(), runs, strict=True):
        for i, law in enumerate(LAWS):
            cells = []
            for n in ("iae_j1",):
                m = metric(s, law, n)
                cells.append(f"{g(m['p50'])} ({g(m['p95'])})")
            med, p95, never = settle(run, law)
            cells.append(
                f"never in {never:.0%} of samples" if never > 0.5 else f"{med:.1f} ({p95:.1f})"
            )
            for n in ("effort", "peak_tau_j1", "peak_tau_j2"):
                m = metric(s, law, n)
                cells.append(f"{g(m['p50'])} ({g(m['p95'])})")
            print(f"| {model if i == 0 else ''} | {law} | " + " | ".join(cells) + " |")
    print("\nFigures the text quotes\n")
    for model, run in zip(MODELS, runs, strict=True):
        z = np.load(run / "samples.npz")
        cols = {law: columns(run, law) for law in LAWS}
        chat = ", ".join(f"{law} {np.median(cols[law]['chattering_j1']):.3g}" for law in LAWS)
        print(f"- {model}: median total variation of tau_1 [N m/s]: {chat}")
        payload = z["uncertainty.payload"]
        if np.ptp(payload) > 0:
            for law in ("SMC", "Robust"):
                c = np.corrcoef(payload, cols[law]["max_window_j2"])[0, 1]
                print(f"- {model}: corr(payload, {law} max error joint 2) = {c:.2f}")
        m1 = z["uncertainty.mass_offset"][:, 0]
        c = np.corrcoef(m1, cols["SMC"]["max_window_j1"])[0, 1]
        print(f"- {model}: corr(joint-1 mass offset, SMC max error joint 1) = {c:.2f}")
        d2 = z["uncertainty.dist_amp"][:, 1]
        c = np.corrcoef(d2, cols["GSMC"]["max_window_j2"])[0, 1]
        print(f"- {model}: corr(joint-2 disturbance amplitude, GSMC max error joint 2) = {c:.2f}")
        held, inside = cols["GSMC"]["eq16_held"], cols["GSMC"]["sigma_in_zeta"]
        worst = int(np.argmax(cols["GSMC"]["max_window_j2"]))
        print(
            f"- {model}: GSMC Eq. 16 held on {held.mean():.1%} of the steps on average "
            f"({held[worst]:.1%} in the worst joint-2 sample); sigma inside the layer on "
            f"{inside.min():.1%} of the steps in the sample where it is least"
        )
        ratio = np.median(cols["GSMC"]["iae_j1"]) / np.median(cols["SMC"]["iae_j1"])
        print(f"- {model}: median IAE joint 1, GSMC / SMC = {ratio:.2f}")


if __name__ == "__main__":
    main([Path(a) for a in sys.argv[1:3]])
