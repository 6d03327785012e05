"""Run folders: validated before any work, staged, locked, and replaced only when complete.

The discipline every command follows (``RunFolder``), stated for users in
docs/cli.md ("Run folders") and checked by tests/test_app_runs.py:

1. ``check()`` refuses, before any work and without writing anything: an
   --out whose parent cannot be written (read-only, a file, /proc), an --out
   that is a file, a non-empty --out without --force, --force on a folder
   that is not a jgsmc run folder (one with a ``manifest.json`` naming its
   command), that holds CONFIG or files its manifest does not list (a user's
   notes), an --out that is a symbolic link, a folder in use by another jgsmc process
   (its lock), --resume where there is no interrupted run, and a fresh start
   over an interrupted resumable run without --force.
2. ``begin()`` takes the lock ``.<name>.lock`` beside the target (created
   exclusively; it holds the process id, host and command; a lock whose
   process is gone on this host is taken over) and creates the staging
   folder ``.<name>.partial`` beside the target, with its manifest.
3. Everything is written into the staging folder, each file through
   ``atomic_write`` (a temporary file and a rename, under
   ``interrupt.WRITE_LOCK``), so no file is ever half-written.
4. ``publish()``: the manifest lists the run's files and the staging folder
   is renamed into place; an old run is first renamed aside
   (``.<name>.old-<pid>``) and deleted only after (a kill in between: the
   next ``check()`` deletes it, or puts it back if nothing replaced it).
5. Interrupted or failed: a non-resumable command's staging folder is
   removed; a resumable one (montecarlo, tune) keeps it when it holds finished
   work, and ``--resume`` continues there (its fingerprint: the whole resolved
   config and the versions; without CONFIG, the saved config). The old run,
   if any, is untouched either way.
"""

from __future__ import annotations

import contextlib
import datetime
import glob
import hashlib
import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

from jgsmc.app import faults, interrupt, locks
from jgsmc.app.writes import DISK_ERRORS, write_json
from jgsmc.config.errors import ConfigError

MANIFEST = "manifest.json"
COMMANDS = ("simulate", "montecarlo", "tune", "compare", "pareto")


def default_run_dir(command: str, root: str | os.PathLike = "runs") -> Path:
    """runs/<command>-YYYYmmdd-HHMMSS, with a numeric suffix if that exists."""
    base = Path(root) / f"{command}-{time.strftime('%Y%m%d-%H%M%S')}"
    path, i = base, 1
    while path.exists() or partial_path(path).exists():
        path, i = base.with_name(f"{base.name}-{i}"), i + 1
    return path


RESOLVED_CONFIG = "config.resolved.toml"  # the config a run was made with, defaults filled in


def partial_path(out: Path) -> Path:
    """The staging folder of ``out``: ``.<name>.partial`` beside it."""
    out = Path(out)
    return out.parent / f".{out.name}.partial"


def lock_path(out: Path) -> Path:
    out = Path(out)
    return out.parent / f".{out.name}.lock"


def read_manifest(folder: Path) -> dict | None:
    """The folder's manifest.json as a dict, or None (missing, unreadable, not JSON)."""
    try:
        doc = json.loads((Path(folder) / MANIFEST).read_text())
    except (OSError, ValueError):
        return None
    return doc if isinstance(doc, dict) else None


def is_run_folder(folder: Path) -> bool:
    """A folder jgsmc wrote: its manifest.json names the command (older montecarlo
    runs: a manifest with the study's fingerprint and chunk size)."""
    m = read_manifest(folder)
    if m is None:
        return False
    return m.get("jgsmc_run") in COMMANDS or {"fingerprint", "chunk_size"} <= set(m)


def fingerprint(cfg) -> str:
    """What must not change between a run and its --resume: the whole resolved
    config (every section) and the versions of jgsmc and JAX."""
    import jax

    from jgsmc import __version__

    doc = {"config": cfg.raw, "jgsmc": __version__, "jax": jax.__version__}
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()


class RunFolder:
    """One command's output folder, from the first check to the rename into place.

    command: the command's name (written into the manifest); out: the target;
    force: replace an existing run folder; resume: continue the interrupted run
    kept in the staging folder; config: the CONFIG path given (refused as
    --force target's content); resumable: keep finished work when interrupted;
    keep: (staging folder) -> whether it holds work worth keeping."""

    def __init__(
        self,
        command: str,
        out: Path,
        *,
        force: bool = False,
        resume: bool = False,
        config: str | os.PathLike | None = None,
        resumable: bool = False,
        keep: Callable[[Path], bool] | None = None,
    ):
        self.command, self.out = command, Path(out)
        self.force, self.resume, self.resumable = force, resume, resumable
        self.config = Path(config) if config else None
        self.partial, self.lock = partial_path(self.out), lock_path(self.out)
        self._keep = keep or (lambda folder: False)
        self._locked = False
        self._created: list[Path] = []
        self._cleanup = None

    # -- before any work -------------------------------------------------

    def check(self) -> None:
        """Refuse every bad target (see the module docstring); writes nothing."""
        out = self.out
        _check_parent(out)
        if out.is_symlink():
            raise ConfigError(
                "--out",
                f"{out} is a symbolic link; a run folder is replaced by renaming, "
                "which would replace the link, not the folder it points to",
                f"pass the folder itself: --out {os.path.realpath(out)}",
            )
        if out.exists() and not out.is_dir():
            raise ConfigError("--out", f"{out} exists and is not a folder", "choose another path")
        owner = locks.live_owner(self.lock)
        if owner is not None:
            raise ConfigError("--out", locks.in_use(out, owner), locks.in_use_fix(self.lock))
        _recover_aside(out)
        if self.resume:
            self._check_resume()
            return
        if self.partial.exists():
            if read_manifest(self.partial) is None:
                raise ConfigError(
                    "--out",
                    f"{self.partial} exists and is not a jgsmc staging folder",
                    "move it away or choose another --out",
                )
            if self.resumable and not self.force:
                raise ConfigError(
                    "--out",
                    f"an interrupted run for {out} is kept in {self.partial}",
                    "continue it with --resume, or pass --force to discard it",
                )
        if out.is_dir() and any(out.iterdir()):
            if not self.force:
                raise ConfigError(
                    "--out",
                    f"{out} already holds results",
                    "pass --force to replace it (a jgsmc run folder) or choose another --out",
                )
            if not is_run_folder(out):
                raise ConfigError(
                    "--force",
                    f"{out} is not a jgsmc run folder (no {MANIFEST} of a run); "
                    "--force replaces only run folders",
                    "move its files away or choose another --out",
                )
            self._check_config_outside(out)
            _check_only_own_files(out)

    def _check_resume(self) -> None:
        out, m = self.out, read_manifest(self.partial)
        if m is None or m.get("jgsmc_run") != self.command:
            if is_run_folder(out):
                raise ConfigError(
                    "--resume",
                    f"{out} is a finished run: there is nothing to resume",
                    "run without --resume (with --force to replace it)",
                )
            raise ConfigError(
                "--resume",
                f"there is no interrupted {self.command} run for {out} "
                f"(no {self.partial.name} beside it)",
                "start the run without --resume",
            )
        if out.is_dir() and any(out.iterdir()):
            if not is_run_folder(out):
                raise ConfigError(
                    "--out",
                    f"{out} holds files that are not a jgsmc run; the resumed run "
                    "could not replace them",
                    "move them away first",
                )
            if not (self.force or m.get("force")):
                raise ConfigError(
                    "--out",
                    f"{out} holds a run and the interrupted one was not started with --force",
                    "pass --force to replace it when the resumed run is complete",
                )
            self._check_config_outside(out)
            _check_only_own_files(out)

    def _check_config_outside(self, out: Path) -> None:
        if self.config is None:
            return
        cfg, root = self.config.resolve(), out.resolve()
        if cfg == root or root in cfg.parents:
            raise ConfigError(
                "--force",
                f"{out} holds CONFIG {self.config}: replacing the folder would delete it",
                "copy the config out of the folder first, or choose another --out",
            )

    def saved_config(self) -> Path:
        """The interrupted run's config (for --resume without CONFIG)."""
        return self.partial / RESOLVED_CONFIG

    def as_final(self, cfg):
        """``cfg`` with its path as it will be once the run is in place: a --resume
        reads the saved config from the staging folder, which becomes --out."""
        import dataclasses

        path = Path(cfg.path) if cfg.path else None
        if path is None or Path(os.path.abspath(path.parent)) != Path(
            os.path.abspath(self.partial)
        ):
            return cfg
        return dataclasses.replace(cfg, path=self.out / path.name)

    def manifest(self) -> dict | None:
        """The staging folder's manifest (the interrupted run's, with --resume)."""
        return read_manifest(self.partial)

    # -- the run ---------------------------------------------------------

    def begin(self, extra: dict | None = None) -> Path:
        """Take the lock, create (or, with --resume, reuse) the staging folder; return it."""
        self._make_parents()
        self._acquire_lock()
        self._cleanup = interrupt.add_cleanup(self.abandon)
        if self.resume:
            return self.partial
        if self.partial.exists():  # checked: ours, and --force says discard it
            shutil.rmtree(self.partial)
        self.partial.mkdir()
        doc = {
            "jgsmc_run": self.command,
            "state": "running",
            "jgsmc": _version(),
            "started": _now(),
            "config": str(self.config) if self.config else None,
            "force": self.force,
            **(extra or {}),
        }
        write_json(self.partial / MANIFEST, doc)
        return self.partial

    def publish(self) -> Path:
        """Mark the run complete and move it into place (the old run aside, then deleted)."""
        with interrupt.WRITE_LOCK:
            if self.out.exists():  # files added to the old run while this one ran
                _check_only_own_files(self.out)
            doc = read_manifest(self.partial) or {"jgsmc_run": self.command}
            files = sorted({*own_files(self.partial), MANIFEST})
            doc.update(state="complete", finished=_now(), files=files)
            write_json(self.partial / MANIFEST, doc)
            faults.at("before-replace", self.out)
            interrupt.check()  # a stop asked by now leaves the old run in place
            if self.out.exists():
                aside = aside_path(self.out, os.getpid())
                self.out.rename(aside)
                self.partial.rename(self.out)
                shutil.rmtree(aside, ignore_errors=True)
            else:
                self.partial.rename(self.out)
            self._release()
        return self.out

    def abandon(self) -> None:
        """After an interruption or a failure: keep the staging folder only if the
        command is resumable and it holds finished work; release the lock."""
        with interrupt.WRITE_LOCK:
            if self.partial.exists() and not (self.resumable and self._keep(self.partial)):
                shutil.rmtree(self.partial, ignore_errors=True)
                for d in reversed(self._created):
                    with contextlib.suppress(OSError):
                        d.rmdir()  # only if still empty
            self._release()

    def kept(self) -> bool:
        return self.partial.exists()

    @contextlib.contextmanager
    def staged(self, extra: dict | None = None) -> Iterator[Path]:
        """``begin()``; on success ``publish()``, on any exception ``abandon()``."""
        work = self.begin(extra)
        try:
            yield work
            self.publish()
        except BaseException as e:
            self.abandon()
            if isinstance(e, OSError) and e.errno in DISK_ERRORS:
                e.add_note(self._kept_note())
            raise

    def _kept_note(self) -> str:
        """After a disk error: what was kept, and how to go on."""
        untouched = f" ({self.out} is untouched)" if self.out.exists() else ""
        if not self.kept():
            return f"nothing was kept{untouched}"
        return (
            f"the finished work is kept in {self.partial}{untouched}; free some space, "
            f"then continue with: jgsmc {self.command} --out {self.out} --resume"
        )

    def _make_parents(self) -> None:
        missing, p = [], self.out.parent
        while not p.exists():
            missing.append(p)
            p = p.parent
        for d in reversed(missing):
            d.mkdir()
            self._created.append(d)

    def _acquire_lock(self) -> None:
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": self.command,
            "since": _now(),
        }
        for _ in range(3):
            try:
                fd = os.open(self.lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                owner = locks.live_owner(self.lock)
                if owner is not None:
                    raise ConfigError(
                        "--out", locks.in_use(self.out, owner), locks.in_use_fix(self.lock)
                    ) from None
                with contextlib.suppress(FileNotFoundError):
                    self.lock.unlink()  # its process is gone
                continue
            with os.fdopen(fd, "w") as f:
                json.dump(info, f)
            self._locked = True
            return
        raise ConfigError(
            "--out", f"could not take the lock {self.lock}", locks.in_use_fix(self.lock)
        )

    def _release(self) -> None:
        if self._cleanup is not None:
            interrupt.remove_cleanup(self._cleanup)
            self._cleanup = None
        if self._locked:
            with contextlib.suppress(FileNotFoundError):
                self.lock.unlink()
            self._locked = False


def own_files(folder: Path) -> list[str]:
    """Every file under ``folder``, as paths relative to it (a symlink counts as a file)."""
    folder = Path(folder)
    paths = folder.rglob("*")  # not into a linked folder
    return [p.relative_to(folder).as_posix() for p in paths if p.is_symlink() or not p.is_dir()]


def foreign_files(folder: Path) -> list[str]:
    """The files of a run folder its manifest does not list: not written by jgsmc
    (a user's notes). A run from before manifests listed files has none."""
    listed = (read_manifest(folder) or {}).get("files")
    if not isinstance(listed, list):
        return []
    return sorted(set(own_files(folder)) - set(listed))


def _check_only_own_files(out: Path) -> None:
    """--force replaces only what jgsmc wrote: refuse a run holding other files."""
    other = foreign_files(out)
    if other:
        shown = ", ".join(other[:3]) + (f" and {len(other) - 3} more" if len(other) > 3 else "")
        raise ConfigError(
            "--force",
            f"{out} also holds files jgsmc did not write ({shown}); --force would delete them",
            "move them out of the run folder first",
        )


def aside_path(out: Path, pid: int) -> Path:
    """Where ``publish()`` puts the old run while the new one is moved in."""
    return out.with_name(f".{out.name}.old-{pid}")


def _recover_aside(out: Path) -> None:
    """A process killed inside ``publish()`` leaves the old run renamed aside: delete
    it if the new run is in place, else put it back (the new one stays staged)."""
    for aside in out.parent.glob(f".{glob.escape(out.name)}.old-*"):
        pid = aside.name.rpartition("-")[2]
        if not pid.isdigit() or locks.pid_alive(int(pid)) or not is_run_folder(aside):
            continue
        if out.exists() or out.is_symlink():
            shutil.rmtree(aside, ignore_errors=True)
        else:
            aside.rename(out)


def _check_parent(out: Path) -> None:
    """The folder the run folder will be created in must exist or be creatable, and
    be writable: found out now, not after minutes of simulation."""
    parent = Path(os.path.abspath(out)).parent
    p = parent
    while not p.exists() and not p.is_symlink():
        p = p.parent
    if not p.is_dir():
        raise ConfigError("--out", f"{p} is a file, not a folder", "choose an --out in a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise ConfigError(
            "--out", f"cannot write in {p} (permission denied)", "choose a folder you can write to"
        )
    try:  # what access() cannot tell: read-only mounts, /proc, /sys
        os.rmdir(tempfile.mkdtemp(prefix=".jgsmc-probe-", dir=p))
    except OSError as e:
        raise ConfigError(
            "--out", f"cannot write in {p} ({e.strerror})", "choose a folder you can write to"
        ) from None


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")


def _version() -> str:
    from jgsmc import __version__

    return __version__


def add_resumable_arguments(parser, command: str, config_help: str, resume_help: str) -> None:
    """CONFIG, --out, --resume and --force of a resumable command (montecarlo, tune)."""
    parser.add_argument(
        "config",
        nargs="?",
        metavar="CONFIG",
        help=f"{config_help}; with --resume, the interrupted run's saved config",
    )
    parser.add_argument("--out", metavar="DIR", help=f"run folder (default: runs/{command}-<time>)")
    parser.add_argument("--resume", action="store_true", help=resume_help)
    parser.add_argument(
        "--force",
        action="store_true",
        help="replace DIR if it is a jgsmc run folder (or discard an interrupted run of DIR)",
    )


def resumable_folder(command: str, args, keep) -> RunFolder:
    """The checked ``RunFolder`` of a resumable command (montecarlo, tune) from its
    --out, --force, --resume and CONFIG arguments; ``keep(work)`` says whether an
    interrupted run left something worth resuming."""
    if args.resume and not args.out:
        raise ConfigError("--resume", "needs the run folder", "pass --out DIR of the run")
    out = Path(args.out) if args.out else default_run_dir(command)
    folder = RunFolder(
        command,
        out,
        force=args.force,
        resume=args.resume,
        config=args.config,
        resumable=True,
        keep=keep,
    )
    folder.check()  # before anything is built, and before anything is written
    return folder
