"""Writing a run's files: whole or not at all, and a disk error said in one line.

Every file of a run goes through ``atomic_write``: a temporary file in the same
folder, fsynced, then renamed over the target, so a reader never sees half a
file and a symbolic link in the target's place is replaced, never written
through (docs/cli.md, "Run folders").
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import tempfile
from pathlib import Path

from jgsmc.app import faults, interrupt

# A full disk, a file-size limit (ulimit -f), a quota, a failing disk: said in one
# line (jgsmc.app.cli), never a traceback, and the run is not marked finished.
DISK_ERRORS = frozenset({errno.ENOSPC, errno.EFBIG, errno.EDQUOT, errno.EIO})


def atomic_write(path: Path, data: str | bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and an atomic rename,
    holding ``interrupt.WRITE_LOCK`` (an interruption waits for it). Once a stop
    was requested nothing more is written (``Interrupted``). A disk error is
    raised as an ``OSError`` naming ``path``, with no temporary file left."""
    with interrupt.WRITE_LOCK:
        interrupt.check()
        try:
            _atomic_write(Path(path), data)
        except OSError as e:
            if e.errno not in DISK_ERRORS:
                raise
            raise OSError(e.errno, e.strerror, str(path)) from None


def _atomic_write(path: Path, data: str | bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    mode = "wb" if isinstance(data, bytes) else "w"
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, mode) as f:
            half = len(data) // 2
            f.write(data[:half])
            faults.at("write", path)  # a test's fault lands inside the write
            f.write(data[half:])
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600
        os.replace(tmp, path)  # a symlink at path is replaced, never followed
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
