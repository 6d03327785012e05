"""Reading a finished run's files back (``jgsmc report``, ``jgsmc plot``).

A run folder may have been damaged since it was written: a file truncated, or
edited by hand (a number turned into a string), or replaced by a symlink to
something else. Each reader here either returns what the file holds, checked,
or raises ``ConfigError`` naming the damaged file in one line (exit 2).
"""

from __future__ import annotations

import json
import os
import stat
import zipfile
from pathlib import Path

import numpy as np

from jgsmc.config.errors import ConfigError
from jgsmc.config.limits import read_config_text

# trajectories.npz (jgsmc.app.simulate.run_arrays): per controller (C), per saved
# point (T), per joint (n).
_PER_POINT = ("q", "dq", "e", "tau", "surface")


def damaged(path: Path, why: str) -> ConfigError:
    return ConfigError(
        str(path),
        f"is damaged ({why})",
        "rerun the command that wrote the run (e.g. jgsmc simulate CONFIG --out RUN --force)",
    )


def read_json(path: Path) -> dict:
    """A JSON object from a run's file (a regular file of bounded size)."""
    try:
        doc = json.loads(read_config_text(path))
    except ConfigError as e:
        raise damaged(path, e.problem) from None
    except ValueError as e:
        raise damaged(path, f"not JSON: {' '.join(str(e).split())[:200]}") from None
    except RecursionError:
        raise damaged(path, "nested too deep to be a run's JSON") from None
    if not isinstance(doc, dict):
        raise damaged(path, f"holds {type(doc).__name__}, not a JSON object")
    return doc


def read_trajectories(path: Path) -> dict[str, np.ndarray]:
    """trajectories.npz's arrays, their names, dtypes and shapes checked."""
    if not stat.S_ISREG(os.stat(path).st_mode):  # a FIFO or a device would block
        raise damaged(path, "not a regular file")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise damaged(path, f"not a readable .npz: {' '.join(str(e).split())[:200]}") from None
    check_trajectories(arrays, path)
    return arrays


def check_trajectories(arrays: dict, path: Path) -> None:
    need = ("names", "laws", "t", "q_ref", "t_window", "diverged_time", *_PER_POINT)
    missing = [k for k in need if k not in arrays]
    if missing:
        raise damaged(path, f"no {', '.join(missing)}")
    for k in need[2:]:
        if arrays[k].dtype.kind not in "fiu":
            raise damaged(path, f"{k} holds {arrays[k].dtype}, not numbers")
    names, q_ref = arrays["names"], arrays["q_ref"]
    if names.ndim != 1 or not names.size or q_ref.ndim != 2 or 0 in q_ref.shape:
        raise damaged(path, f"names {names.shape} and q_ref {q_ref.shape} are not (C,), (T, n)")
    c, (t, n) = names.shape[0], q_ref.shape
    shapes = {"laws": (c,), "t": (t,), "diverged_time": (c,)}
    shapes.update({k: (c, t, n) for k in _PER_POINT})
    for k, shape in shapes.items():
        if arrays[k].shape != shape:
            raise damaged(path, f"{k} has shape {arrays[k].shape}, expected {shape}")
