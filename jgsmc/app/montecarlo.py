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

The ``[montecarlo]`` section is read by ``jgsmc.config.montecarlo``; the chunk
files are written by ``jgsmc.app.mc_chunks``, the report by ``jgsmc.app.mc_report``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from jgsmc.app.mc_chunks import run_chunks
from jgsmc.app.mc_report import summary_markdown, write_report
from jgsmc.app.runs import RESOLVED_CONFIG, read_manifest
from jgsmc.app.writes import atomic_write
from jgsmc.config.errors import ConfigError
from jgsmc.config.montecarlo import load_study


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
        "controllers": study.labels,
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
