"""Run folders and atomic writes: results are never overwritten or half-written.

A finished run folder is created by ``staged_run_dir``: everything is written
into a hidden staging folder beside the target, which is renamed into place
only when the run succeeds (with ``force``, the old folder is removed only
then). Resumable commands (montecarlo, tune) write into their folder directly,
each file through ``atomic_write``, so an interrupted run leaves only complete
files behind.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from jgsmc.app.errors import ConfigError


def default_run_dir(command: str, root: str | os.PathLike = "runs") -> Path:
    """runs/<command>-YYYYmmdd-HHMMSS, with a numeric suffix if that exists."""
    base = Path(root) / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}"
    path, i = base, 1
    while path.exists():
        path, i = base.with_name(f"{base.name}-{i}"), i + 1
    return path


def check_target(out: Path, force: bool) -> None:
    """Refuse an existing, non-empty output folder unless ``force``."""
    if out.exists() and not out.is_dir():
        raise ConfigError("--out", f"{out} exists and is not a folder", "choose another path")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ConfigError(
            "--out", f"{out} already holds results", "pass --force to replace it or choose another"
        )


@contextlib.contextmanager
def staged_run_dir(out: Path, force: bool = False) -> Iterator[Path]:
    """Yield a staging folder; on success it becomes ``out``, on failure it is removed."""
    out = Path(out)
    check_target(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    stage.chmod(0o777 & ~_umask())  # mkdtemp makes 0700; results are for others to read
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    if out.exists():
        trash = out.with_name(f".{out.name}.old-{os.getpid()}")
        out.rename(trash)
        stage.rename(out)
        shutil.rmtree(trash, ignore_errors=True)
    else:
        stage.rename(out)


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: Path, obj) -> None:
    """JSON with NaN/inf written as null (strict JSON readers reject NaN)."""
    atomic_write(path, json.dumps(_finite_or_none(obj), indent=2) + "\n")


def _finite_or_none(obj):
    if isinstance(obj, float):
        return obj if obj == obj and abs(obj) != float("inf") else None
    if isinstance(obj, dict):
        return {k: _finite_or_none(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite_or_none(v) for v in obj]
    return obj
