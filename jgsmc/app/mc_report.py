"""A Monte-Carlo study's report, from its chunk files: metrics.csv (per sample and
controller), summary.json and summary.md (statistics, worst cases, tolerances,
paired wins, bad samples), and the band and ECDF figures."""

from __future__ import annotations

import csv
import io
import json
import warnings
from pathlib import Path

import numpy as np

from jgsmc.app.mc_chunks import chunk_path
from jgsmc.app.writes import atomic_write
from jgsmc.config.montecarlo import Study


def sampled_params(study: Study, flat: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Only the sampled fields, for the worst and bad samples' listings."""
    names = {
        d.field: (d.field if d.field in ("q0", "dq0") else f"uncertainty.{d.field}")
        for d in study.sampler.dists
    }
    return {field: flat[key] for field, key in names.items()}


def collect(study: Study, out: Path) -> dict[str, dict[str, np.ndarray]]:
    """Per controller: the chunk files concatenated in sample order."""
    result = {}
    for k, spec in enumerate(study.controllers):
        parts = []
        for i in range(len(study.chunks)):
            with np.load(chunk_path(out, k, spec.label, i)) as z:
                parts.append({name: z[name] for name in z.files})
        joined = {
            name: np.concatenate([p[name] for p in parts]) for name in parts[0] if name != "t"
        }
        joined["t"] = parts[0]["t"]
        result[spec.label] = joined
    return result


def _columns(arrays: dict) -> dict[str, np.ndarray]:
    cols = {k.removeprefix("metric."): v for k, v in arrays.items() if k.startswith("metric.")}
    cols["diverged_time"] = arrays["diverged_time"]
    return cols


def headline_columns(study: Study, cols: dict[str, np.ndarray]) -> list[str]:
    from jgsmc.montecarlo import base_name

    return [c for h in study.headline for c in cols if c == h or base_name(c) == h]


def write_report(study: Study, out: Path) -> dict:
    """metrics.csv, summary.json, summary.md and the figures, from the chunk files."""
    with np.errstate(all="ignore"), warnings.catch_warnings():
        # Overflow in a diverged sample's metrics is counted in the tables (bad
        # samples), not printed as NumPy warnings with source paths.
        warnings.simplefilter("ignore", RuntimeWarning)
        return _write_report(study, out)


def _write_report(study: Study, out: Path) -> dict:
    from jgsmc import montecarlo as mc
    from jgsmc.app import mc_plots
    from jgsmc.app.writes import write_json
    from jgsmc.distributions import describe

    data = collect(study, out)
    with np.load(out / "samples.npz") as z:
        params = sampled_params(study, {k: z[k] for k in z.files})
    cols = {label: _columns(a) for label, a in data.items()}
    bad = {label: mc.bad_samples(c) for label, c in cols.items()}
    heads = headline_columns(study, next(iter(cols.values())))
    summary = {
        "study": _study_meta(study, [describe(d) for d in study.sampler.dists]),
        "controllers": {
            label: mc.summarize(c, params, study.tolerances) for label, c in cols.items()
        },
        "paired": {h: mc.paired_wins(cols, bad, h) for h in heads} if len(cols) > 1 else {},
    }
    write_json(out / "summary.json", summary)
    atomic_write(out / "summary.md", summary_markdown(summary, study.headline))
    atomic_write(out / "metrics.csv", metrics_csv(cols, bad))
    write_figures(study, out, data, cols, bad, heads, mc_plots)
    return summary


def _study_meta(study: Study, distributions: list[str]) -> dict:
    import jax

    from jgsmc import __version__

    sim = study.cfg.simulation
    return {
        "config": str(study.cfg.path),
        "samples": study.samples,
        "seed": study.seed,
        "chunk_size": study.chunk_size,
        "precision": study.cfg.precision,
        "dt": sim.dt,
        "horizon": sim.horizon,
        "steps": sim.steps,
        "t_window": sim.t_window,
        "hold": sim.control.held,
        "measurement_noise": study.noise,
        "distributions": distributions,
        "controllers": study.labels,
        "jgsmc": __version__,
        "jax": jax.__version__,
        "devices": [str(d) for d in jax.devices()],
    }


def write_figures(study, out, data, cols, bad, heads, mc_plots) -> None:
    t = next(iter(data.values()))["t"]
    series = {}
    for label, a in data.items():
        good = ~bad[label]
        series[label] = {
            "error [deg]": mc_plots.percentile_bands(a["e_deg"], good),
            "|error| [deg]": mc_plots.percentile_bands(np.abs(a["e_deg"]), good),
            "torque [N m]": mc_plots.percentile_bands(a["tau"], good),
        }
    sim = study.cfg.simulation
    title = f"{study.samples} samples, {sim.horizon:g} s, dt = {sim.dt:g} s, {study.cfg.precision}"
    fig = mc_plots.bands_figure(t, series, title, log=("|error| [deg]",))
    mc_plots.save(fig, out / "bands.png")
    ecdf = {h: {label: c[h][~bad[label]] for label, c in cols.items()} for h in heads}
    mc_plots.save(mc_plots.ecdf_figure(ecdf, title), out / "ecdf.png")


def metrics_csv(cols: dict[str, dict], bad: dict[str, np.ndarray]) -> str:
    """One row per (sample, controller): sample, controller, bad, then every metric."""
    names = list(next(iter(cols.values())))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["sample", "controller", "bad", *names])
    for label, c in cols.items():
        for i in range(bad[label].size):
            w.writerow([i, label, int(bad[label][i]), *(_cell(c[n][i]) for n in names)])
    return buf.getvalue()


def _cell(x) -> str:
    if isinstance(x, (bool, np.bool_)):
        return str(int(x))
    return repr(float(x))


def summary_markdown(summary: dict, headline: tuple[str, ...], brief: bool = False) -> str:
    """The study's tables: headline statistics, tolerances, paired wins, bad samples."""
    from jgsmc.montecarlo import base_name

    meta, ctrls = summary["study"], summary["controllers"]
    lines = [
        f"# Monte-Carlo study: {meta['samples']} samples, {meta['horizon']} s at "
        f"dt = {meta['dt']} s, {meta['precision']}",
        "",
    ]
    if not brief:
        lines += ["Distributions (around the configured scenario):", ""]
        lines += [f"- {d}" for d in meta["distributions"]] or ["- none (every sample the same)"]
        lines += [""]
    stats = ("mean", "std", "p5", "p50", "p95", "p99", "worst")
    lines += [
        "| controller | metric | " + " | ".join(stats) + " | good |",
        "|---" * (len(stats) + 3) + "|",
    ]
    for label, s in ctrls.items():
        for col, st in s["metrics"].items():
            if base_name(col) in headline:
                cells = " | ".join(_num(st.get(k)) for k in stats)
                lines.append(f"| {label} | {col} | {cells} | {st['n']} |")
    lines += [
        "",
        "| controller | tolerance | P(beyond), bad as beyond | P(beyond), good only | bad |",
        "|---|---|---|---|---|",
    ]
    for label, s in ctrls.items():
        for tol in s["tolerances"]:
            what = f"{tol['metric']} {'>' if tol['direction'] == 'above' else '<'} {tol['value']:g}"
            lines.append(
                f"| {label} | {what} | {_num(tol['p_exceed'])} | "
                f"{_num(tol['p_exceed_finite'])} | {tol['bad']} |"
            )
    if summary["paired"] and not brief:
        lines += ["", "Paired comparison, P(first better than second) on the same samples:", ""]
        lines += ["| metric | pair | P |", "|---|---|---|"]
        for col, pairs in summary["paired"].items():
            lines += [f"| {col} | {pair} | {_num(p)} |" for pair, p in pairs.items()]
    lines += ["", *_bad_lines(ctrls, brief)]
    return "\n".join(lines) + "\n"


def _bad_lines(ctrls: dict, brief: bool) -> list[str]:
    lines = []
    for label, s in ctrls.items():
        lines.append(
            f"- {label}: {s['bad']} of {s['samples']} samples diverged or non-finite"
            + (" (listed in summary.json)" if s["bad"] else "")
        )
        if not brief:
            for b in s["bad_samples"][:20]:
                lines.append(
                    f"  - sample {b['sample']}: diverged at t = {_num(b['diverged_time'])}"
                    f" s, {json.dumps(b['params'])}"
                )
    return lines


def _num(x) -> str:
    if x is None:
        return "-"
    return f"{x:.4g}"
