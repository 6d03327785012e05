"""A run folder's lock ``.<name>.lock``: who holds it, and whether that process is alive.

The lock is created exclusively by ``runs.RunFolder.begin`` and holds the process
id, host, command and start time; a lock whose process is gone on this host is
stale and taken over (docs/cli.md, "Run folders").
"""

from __future__ import annotations

import json
import os
import socket
import time
from pathlib import Path


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # alive, another user's
    return True


def live_owner(lock: Path) -> dict | None:
    """The lock's owner if that process may still be running, else None."""
    try:
        text = lock.read_text()
    except FileNotFoundError:
        return None
    except OSError:
        return {"pid": "?", "host": "?", "command": "?", "since": "?"}
    try:
        info = json.loads(text)
        pid, host = int(info["pid"]), str(info["host"])
    except (ValueError, KeyError, TypeError):
        # Being written by its owner right now, or damaged: stale after a minute.
        if time.time() - lock.stat().st_mtime > 60:
            return None
        return {"pid": "?", "host": "?", "command": "?", "since": "?"}
    if host == socket.gethostname() and (pid == os.getpid() or not pid_alive(pid)):
        return None
    return info


def in_use(out: Path, owner: dict) -> str:
    who = {k: owner.get(k, "?") for k in ("command", "pid", "host", "since")}
    return (
        f"{out} is in use by another jgsmc {who['command']} "
        f"(pid {who['pid']} on {who['host']}, since {who['since']})"
    )


def in_use_fix(lock: Path) -> str:
    return f"wait for it to finish, or delete {lock} if that process is gone"
