"""A Monte-Carlo study's chunk files: the samples drawn once (seeded), each
(chunk, controller) computed and written whole, so an interrupted run keeps every
finished chunk and ``--resume`` computes only the missing ones.

Chunks are deterministic (same samples, same padded shape, same program), so a
resumed run ends with results identical to an uninterrupted one; a damaged chunk
file is computed again.
"""

from __future__ import annotations

import hashlib
import io
import sys
from pathlib import Path

import numpy as np

from jgsmc.app.bounds import file_stem
from jgsmc.app.writes import atomic_write
from jgsmc.config.errors import ConfigError
from jgsmc.config.montecarlo import Study, study_sim

DEG = 180.0 / np.pi


def draw_samples(study: Study):
    """The study's samples as a batched ``Scenario`` of NumPy arrays (seeded)."""
    import jax

    return jax.device_get(study.sampler.sample(jax.random.key(study.seed), study.samples))


def flat_leaves(tree) -> dict[str, np.ndarray]:
    """A pytree as {'uncertainty.mass_offset': array, ...}."""
    import jax

    leaves, _ = jax.tree_util.tree_flatten_with_path(tree)
    return {jax.tree_util.keystr(p, simple=True, separator="."): np.asarray(v) for p, v in leaves}


def _npz_bytes(arrays: dict) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def chunk_path(out: Path, k: int, label: str, index: int) -> Path:
    return out / "chunks" / f"c{k}-{file_stem(label)}-{index:05d}.npz"


def run_chunks(study: Study, out: Path, manifest: dict, *, max_chunks=None, on_chunk=None):
    """Compute every missing chunk file, one (chunk, controller) at a time.

    max_chunks: stop, as Ctrl-C would, after computing that many; on_chunk(k,
    index) is called after each chunk written (a test hook)."""
    from jgsmc.app import faults, interrupt
    from jgsmc.app.progress import Progress
    from jgsmc.app.writes import write_json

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
    missing = [(i, k) for i, k in todo if not _whole(chunk_path(out, k, study.labels[k], i))]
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


def _gather(tree):
    """Host copies; across processes (jax.distributed) every host gets every sample."""
    import jax

    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        return multihost_utils.process_allgather(tree, tiled=True)
    return jax.device_get(tree)
