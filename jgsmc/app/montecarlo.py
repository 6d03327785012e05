# Longer than 500 lines: the study's run folder, resumable chunks, summaries and report in one
# command; other branches edit it now, so its split waits for their merge.
"""``jgsmc montecarlo [CONFIG] [--out DIR] [--resume] [--force]``: a robustness study.

Every configured controller runs on the same sampled scenarios (a paired
comparison), chunk by chunk. Each finished chunk is one file written with
``atomic_write``, so Ctrl-C or SIGTERM keeps every finished chunk and
``--resume`` computes only the missing ones; chunks are deterministic (same
samples, same padded shape, same program), so a resumed run ends with results
identical to an uninterrupted one. The run folder:

    manifest.json            what was run (fingerprint checked by --resume)
    config.resolved.toml     the config, defaults filled in
    samples.npz              every sampled scenario leaf, one row per sample
    chunks/*.npz             per controller and chunk: metrics, decimated e and tau
    metrics.csv              per sample and controller
    summary.json, summary.md statistics, worst cases, tolerances, bad samples
    bands.png, ecdf.png      figures

The ``[montecarlo]`` section (all optional; see configs/montecarlo.toml):
samples, seed, chunk_size, save_every, controllers (labels to run),
headline (metrics for the ECDFs and tables), tolerance = [{metric, value}],
measurement_noise (default: on when a noise level can be > 0), distributions.
"""

from __future__ import annotations

import argparse
import csv
import hashlib
import io
import json
import sys
import warnings
from pathlib import Path
from typing import NamedTuple

import numpy as np

from jgsmc.app.bounds import file_stem
from jgsmc.app.runs import RESOLVED_CONFIG, read_manifest
from jgsmc.app.writes import atomic_write
from jgsmc.config.errors import ConfigError
from jgsmc.config.fields import check_keys, integer, type_name
from jgsmc.config.limits import check_seed

KEYS = (
    "samples",
    "seed",
    "chunk_size",
    "save_every",
    "controllers",
    "headline",
    "tolerance",
    "measurement_noise",
    "distributions",
)
DEFAULT_HEADLINE = ("max_window", "rms_window", "effort", "peak_tau")
DEFAULT_TOLERANCE = ({"metric": "max_window", "value": 0.2},)  # deg: the paper's Fig. 10-11 claim
DEG = 180.0 / np.pi


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from jgsmc.app.runs import add_resumable_arguments

    add_resumable_arguments(
        parser,
        "montecarlo",
        "TOML config (default: configs/montecarlo.toml)",
        "complete the interrupted run of DIR (only the missing chunks)",
    )
    parser.add_argument(
        "--check",
        action="store_true",
        help="validate CONFIG and DIR, print the study's size, and stop (writes nothing)",
    )
    # Test hook: stop as if interrupted after this many newly computed chunks.
    parser.add_argument("--max-chunks", type=int, default=None, help=argparse.SUPPRESS)


def run(args) -> int:
    """The command. 0 done; 2 bad input (ConfigError, nothing run); 130 interrupted."""
    from jgsmc import config as C
    from jgsmc.app import guards, interrupt
    from jgsmc.app.runs import fingerprint, resumable_folder

    folder = resumable_folder("montecarlo", args, lambda work: any((work / "chunks").glob("*.npz")))
    out = folder.out
    cfg = folder.as_final(C.load_config(_config_path(args, folder)))
    C.apply_precision(cfg)
    study = load_study(cfg)
    guards.check_montecarlo(
        cfg, study.samples, study.chunk_size, study.save_every, len(study.controllers)
    )
    if study.samples > 1 and not study.sampler.dists and not study.noise:
        print(
            f"jgsmc: warning: montecarlo.distributions: nothing varies between samples (no "
            f"distributions, no measurement noise): the {study.samples:,} samples are one "
            "scenario; add [montecarlo.distributions], or set samples = 1",
            file=sys.stderr,
        )
    manifest = {
        "fingerprint": fingerprint(cfg),
        "samples": study.samples,
        "chunk_size": study.chunk_size,
        "controllers": _labels(study),
    }
    if args.resume:
        _check_same_study(folder, manifest)
    if args.check:
        print(
            f"ok: {study.samples:,} samples x {len(study.controllers)} controllers in "
            f"{len(study.chunks)} chunks, {cfg.simulation.steps:,} steps each; would write {out}"
        )
        return 0
    total = len(study.chunks) * len(study.controllers)

    def interrupted() -> str:
        kept = len(list((folder.partial / "chunks").glob("*.npz")))
        if not folder.kept():
            return "interrupted; nothing was kept" + _untouched(out)
        return (
            f"interrupted; {kept} of {total} chunks are kept in {folder.partial}"
            f"{_untouched(out)}; finish with: jgsmc montecarlo --out {out} --resume"
        )

    interrupt.set_message(interrupted)
    with folder.staged(manifest) as work:
        if not args.resume:
            atomic_write(work / RESOLVED_CONFIG, C.resolved_toml(cfg))
        run_chunks(study, work, read_manifest(work), max_chunks=args.max_chunks)
        interrupt.check()
        summary = write_report(study, work)
    print(summary_markdown(summary, study.headline, brief=True))
    print(f"results in {out}")
    return 0


def _untouched(out: Path) -> str:
    return f" ({out} is untouched)" if out.exists() else ""


def _check_same_study(folder, manifest: dict) -> None:
    old = folder.manifest() or {}
    if old.get("fingerprint") != manifest["fingerprint"]:
        raise ConfigError(
            "--resume",
            f"{folder.partial} holds a different study (config or version changed)",
            "resume with the same config (or without CONFIG: the saved one), or start over "
            "with --force",
        )


def _config_path(args, folder):
    from jgsmc.config.load import builtin_config_path

    if args.config:
        return args.config
    if args.resume:
        return folder.saved_config()
    return builtin_config_path("montecarlo.toml")


# ---------------------------------------------------------------------------
# The study: the [montecarlo] section, validated before anything runs


class Study(NamedTuple):
    cfg: object  # jgsmc.config.Config
    plant: object
    controllers: list  # [ControllerSpec]
    sampler: object  # jgsmc.distributions.Sampler
    samples: int
    seed: int
    chunk_size: int
    save_every: int
    headline: tuple[str, ...]
    tolerances: tuple[tuple[str, float], ...]
    noise: bool

    @property
    def chunks(self) -> list[tuple[int, int]]:
        c = self.chunk_size
        return [(s, min(s + c, self.samples)) for s in range(0, self.samples, c)]


def load_study(cfg) -> Study:
    """Validate ``cfg.sections['montecarlo']`` and build everything a run needs."""
    from jgsmc import config as C
    from jgsmc.config.distributions import parse_distributions

    t = cfg.sections.get("montecarlo", {})
    if not isinstance(t, dict):
        raise ConfigError("montecarlo", "is not a table", "write it as a [montecarlo] table")
    check_keys(t, KEYS, "montecarlo")
    steps = cfg.simulation.steps
    save_every = integer(t.get("save_every", _divisor(steps, 100)), "montecarlo.save_every", 1)
    if steps % save_every:
        fix = f"use a divisor, e.g. {_divisor(steps, 100)}"
        raise ConfigError("montecarlo.save_every", f"{save_every} does not divide {steps}", fix)
    sampler = parse_distributions(t.get("distributions", {}), C.build_scenario(cfg))
    controllers = _select(C.build_controllers(cfg), t.get("controllers"))
    return Study(
        cfg=cfg,
        plant=C.build_plant(cfg),
        controllers=controllers,
        sampler=sampler,
        samples=integer(t.get("samples", 1000), "montecarlo.samples", 1),
        seed=check_seed(integer(t.get("seed", 0), "montecarlo.seed", 0), "montecarlo.seed"),
        chunk_size=integer(t.get("chunk_size", 500), "montecarlo.chunk_size", 1),
        save_every=save_every,
        headline=_headline(t.get("headline", DEFAULT_HEADLINE)),
        tolerances=_tolerances(t.get("tolerance", DEFAULT_TOLERANCE)),
        noise=_noise(t, sampler, cfg),
    )


def _divisor(steps: int, target: int) -> int:
    from jgsmc.config.load import divisor_near

    return divisor_near(steps, target)


def _select(specs: list, labels) -> list:
    if labels is None:
        return specs
    known = {s.label: s for s in specs}
    if not isinstance(labels, list) or not labels:
        raise ConfigError(
            "montecarlo.controllers",
            "expected a non-empty array of names",
            f"choose from {list(known)}",
        )
    for name in labels:
        if name not in known:
            raise ConfigError(
                "montecarlo.controllers",
                f"no controller named {name!r}",
                f"choose from {list(known)}",
            )
    return [known[name] for name in labels]


def _metric_names() -> tuple[str, ...]:
    from jgsmc.metrics import Metrics

    return tuple(f for f in Metrics._fields if f != "diverged")


def _metric(name, where: str) -> str:
    from jgsmc.montecarlo import base_name

    if not isinstance(name, str) or base_name(name) not in _metric_names():
        names = ", ".join(_metric_names())
        raise ConfigError(where, f"unknown metric {name!r}", f"use one of {names} (or e.g. rms_j1)")
    return name


def _headline(names) -> tuple[str, ...]:
    if not isinstance(names, (list, tuple)) or not names:
        raise ConfigError(
            "montecarlo.headline",
            "expected a non-empty array of metric names",
            'write e.g. headline = ["max_window", "effort"]',
        )
    return tuple(_metric(n, f"montecarlo.headline[{i}]") for i, n in enumerate(names))


def _tolerances(items) -> tuple[tuple[str, float], ...]:
    from jgsmc.config.fields import Field, check_keys, number

    if not isinstance(items, (list, tuple)):
        raise ConfigError(
            "montecarlo.tolerance",
            "expected an array of tables",
            'write tolerance = [{ metric = "max_window", value = 0.2 }]',
        )
    out = []
    for i, item in enumerate(items):
        where = f"montecarlo.tolerance[{i}]"
        if not isinstance(item, dict) or set(item) != {"metric", "value"}:
            raise ConfigError(
                where,
                "expected a table with 'metric' and 'value'",
                '{ metric = "max_window", value = 0.2 }',
            )
        check_keys(item, ("metric", "value"), where)
        value = number(item["value"], f"{where}.value", Field(False))
        out.append((_metric(item["metric"], f"{where}.metric"), value))
    return tuple(out)


def _noise(t: dict, sampler, cfg) -> bool:
    from jgsmc.config.noise import measurement_noise

    given = t.get("measurement_noise")
    if given is not None and not isinstance(given, bool):
        raise ConfigError(
            "montecarlo.measurement_noise",
            f"is {type_name(given)} {given!r}, expected true or false",
            "write measurement_noise = true or measurement_noise = false",
        )
    return measurement_noise(cfg.scenario, sampler, override=given)


# ---------------------------------------------------------------------------
# The run folder


def fingerprint(study: Study) -> str:
    """What must not change between a run and its --resume: config, versions."""
    from jgsmc.app.runs import fingerprint as config_fingerprint

    return config_fingerprint(study.cfg)


def _labels(study: Study) -> list[str]:
    return [s.label for s in study.controllers]


def draw_samples(study: Study):
    """The study's samples as a batched ``Scenario`` of NumPy arrays (seeded)."""
    import jax

    return jax.device_get(study.sampler.sample(jax.random.key(study.seed), study.samples))


def flat_leaves(tree) -> dict[str, np.ndarray]:
    """A pytree as {'uncertainty.mass_offset': array, ...}."""
    import jax

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(p, simple=True, separator="."): np.asarray(v) for p, v in leaves}


def sampled_params(study: Study, flat: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Only the sampled fields, for the worst and bad samples' listings."""
    names = {
        d.field: (d.field if d.field in ("q0", "dq0") else f"uncertainty.{d.field}")
        for d in study.sampler.dists
    }
    return {field: flat[key] for field, key in names.items()}


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def chunk_path(out: Path, k: int, label: str, index: int) -> Path:
    return out / "chunks" / f"c{k}-{file_stem(label)}-{index:05d}.npz"


# ---------------------------------------------------------------------------
# Running the chunks


def run_chunks(study: Study, out: Path, manifest: dict, *, max_chunks=None, on_chunk=None):
    """Compute every missing chunk file, one (chunk, controller) at a time.

    max_chunks: stop, as Ctrl-C would, after computing that many; on_chunk(k,
    index) is called after each chunk written (a test hook)."""
    from jgsmc.app import faults, interrupt
    from jgsmc.app.progress import Progress
    from jgsmc.app.writes import atomic_write, write_json

    scn = draw_samples(study)
    flat = flat_leaves(scn)
    digest = hashlib.sha256(b"".join(v.tobytes() for v in flat.values())).hexdigest()
    if manifest.setdefault("samples_sha256", digest) != digest:
        raise ConfigError(
            "--resume",
            "the samples drawn now differ from the saved ones",
            "rerun without --resume (with --force)",
        )
    if not _whole(out / "samples.npz"):
        atomic_write(out / "samples.npz", _npz_bytes(flat))
        write_json(out / "manifest.json", manifest)
    todo = [(i, k) for i in range(len(study.chunks)) for k in range(len(study.controllers))]
    missing = [(i, k) for i, k in todo if not _whole(chunk_path(out, k, _labels(study)[k], i))]
    done = len(todo) - len(missing)
    with Progress(len(todo), "montecarlo", "chunk", "montecarlo.samples", initial=done) as bar:
        for count, (i, k) in enumerate(missing):
            if max_chunks is not None and count >= max_chunks:
                interrupt.request()
            interrupt.check()
            arrays = compute_chunk(study, study.controllers[k], scn, *study.chunks[i])
            atomic_write(chunk_path(out, k, study.controllers[k].label, i), _npz_bytes(arrays))
            faults.at("after-chunk")
            bar.update()
            if on_chunk is not None:
                on_chunk(k, i)


def _whole(path: Path) -> bool:
    """Whether ``path`` is a readable .npz. A damaged one (truncated, edited) is
    deleted, with one warning line, and computed again: chunks are deterministic."""
    import zipfile

    if not path.is_file():
        return False
    try:
        with np.load(path) as z:
            for name in z.files:
                z[name]  # reads it: a truncated or altered member fails its CRC here
        return True
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        why = " ".join(str(e).split()) or type(e).__name__
        print(
            f"jgsmc montecarlo: warning: {path} is damaged ({why}); computing it again",
            file=sys.stderr,
        )
        path.unlink()
        return False


def compute_chunk(study: Study, spec, scn, start: int, stop: int) -> dict[str, np.ndarray]:
    """One controller on samples [start, stop), padded to the chunk size so every
    chunk runs the same compiled program; the padding is dropped."""
    import jax

    from jgsmc.montecarlo import metric_columns, simulate

    size = study.chunk_size if len(study.chunks) > 1 else stop - start
    idx = np.minimum(np.arange(start, start + size), stop - 1)
    chunk = jax.tree.map(lambda a: a[idx], scn)
    varying = study.sampler.varying()  # unsampled leaves once, unbatched
    res = simulate(
        study.plant, spec.controller, spec.gains, chunk, study_sim(study), varying=varying
    )
    res = _gather(res)
    m = stop - start
    arrays = {f"metric.{k}": v[:m] for k, v in metric_columns(res.metrics).items()}
    arrays["diverged_time"] = np.asarray(res.diverged_time)[:m]
    arrays["t"] = np.asarray(res.traj.t)[0]
    # Decimated trajectories for the band figures; float32 halves the disk they take.
    arrays["e_deg"] = (DEG * np.asarray(res.traj.e)[:m]).astype(np.float32)
    arrays["tau"] = np.asarray(res.traj.tau)[:m].astype(np.float32)
    return arrays


def study_sim(study: Study):
    """The ``Sim`` of every rollout of the study: the config's, with the study's
    save interval and measurement noise."""
    from jgsmc.config.build import run_sim
    from jgsmc.sim import SaveAt

    sim = run_sim(study.cfg)
    control = sim.control._replace(measurement_noise=study.noise)
    return sim._replace(save=SaveAt(study.save_every), control=control)


def _gather(tree):
    """Host copies; across processes (jax.distributed) every host gets every sample."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)


# ---------------------------------------------------------------------------
# Report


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
        "controllers": _labels(study),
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
