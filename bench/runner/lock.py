"""The lock of a run directory: one ``bench run`` (or one ``--shard i/N`` slice) at a time per ``--out``.

``RUN_DIR/run.lock`` (a whole run) or ``RUN_DIR/run.slice-I-of-N.lock`` (one slice) holds the owner's PID,
host and process start time as JSON. A whole run refuses while any lock is held; a slice refuses while the
whole-run lock or its own slice's lock is held (slices of one run may run at once). A lock whose process is
gone (same host: no such PID, or the PID was reused by a younger process) is stale: it is removed with a note.
A lock held on another host cannot be checked and is respected; its message says how to remove it.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import time
from pathlib import Path

from bench.errors import InputError
from bench.tables_io import ensure_out_dir

log = logging.getLogger(__name__)

WHOLE_RUN_LOCK = "run.lock"


def lock_name(part: tuple[int, int] | None) -> str:
    return WHOLE_RUN_LOCK if part is None else f"run.slice-{part[0]}-of-{part[1]}.lock"


def _start_time(pid: int) -> str | None:
    """The kernel's start time of ``pid`` (clock ticks since boot, ``/proc/PID/stat`` field 22), None if unknown."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def _alive(owner: dict) -> bool:
    """True unless the lock's owner is known to be gone (another host's process is assumed alive)."""
    if owner.get("host") != socket.gethostname():
        return True
    pid = owner.get("pid")
    if not isinstance(pid, int) or pid <= 0:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    started = owner.get("start_time")
    return started is None or _start_time(pid) in (None, started)


def _read_owner(path: Path) -> dict:
    try:
        owner = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return owner if isinstance(owner, dict) else {}


def _conflicts(run_dir: Path, part: tuple[int, int] | None) -> list[Path]:
    if part is None:
        return sorted(run_dir.glob("run*.lock"))
    return [p for p in (run_dir / WHOLE_RUN_LOCK, run_dir / lock_name(part)) if p.exists()]


@contextlib.contextmanager
def run_lock(run_dir: Path, part: tuple[int, int] | None = None, *, command: str = "run", field: str = "--out"):
    """Hold the lock of ``run_dir`` (created if needed) for the block; :class:`InputError` (``field``) when the
    directory cannot be written or another live process holds it. ``command`` names the holder in notes
    (``bench merge``, ``bench basin``, ... take the same lock as ``bench run``)."""
    run_dir = ensure_out_dir(run_dir, field)
    for path in _conflicts(run_dir, part):
        if path.is_dir() or (path.exists() and not path.is_file()):
            raise InputError(path, "is not a lock file (a folder?); remove it if no run uses this directory", field)
        owner = _read_owner(path)
        if owner and _alive(owner):
            raise InputError(
                path,
                f"run directory in use by PID {owner.get('pid')} on {owner.get('host')} "
                f"(since {owner.get('started', '?')}); wait for it, use another {field}, or delete "
                "this file if that process is gone",
                field,
            )
        log.warning(f"bench {command}: removed a stale lock {path} (PID {owner.get('pid', '?')} is gone)")
        try:
            path.unlink()
        except FileNotFoundError:
            pass
        except OSError as exc:
            raise InputError(path, f"cannot remove the stale lock ({exc.strerror or exc})", field) from None
    path = run_dir / lock_name(part)
    me = {
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "start_time": _start_time(os.getpid()),
        "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "command": command,
    }
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:
        raise InputError(
            path, f"run directory was just locked by another process; use another {field}", field
        ) from None
    except OSError as exc:
        raise InputError(run_dir, f"cannot write the run directory ({exc.strerror or exc})", field) from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(json.dumps(me) + "\n")
    except OSError as exc:  # a full disk
        with contextlib.suppress(OSError):
            path.unlink()
        raise InputError(path, f"cannot write the lock ({exc.strerror or exc})", field) from None
    try:
        yield path
    finally:
        if _read_owner(path).get("pid") == os.getpid():
            with contextlib.suppress(FileNotFoundError):
                path.unlink()
