"""Atomic file writes: a temporary file in the target's folder, then ``os.replace`` (readers never see a partial
file; a killed writer leaves only a ``.tmp`` beside it). Files get the usual permissions (0666 less the umask),
not ``mkstemp``'s 0600."""

from __future__ import annotations

import logging
import os
import tempfile
from pathlib import Path
from typing import BinaryIO, Callable

log = logging.getLogger(__name__)


def atomic_write(path: str | Path, write: Callable[[BinaryIO], None]) -> None:
    """Call ``write(fh)`` on a binary temporary file beside ``path``, then move it into place."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            write(fh)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def default_cache_dir() -> Path:
    """The cache folder, :func:`bench.paths.cache_dir` (the caches of :func:`save_npz_cache` files live under it)."""
    from bench.paths import cache_dir

    return cache_dir()


def mark_used(path: str | Path) -> None:
    """Set a cache entry's modification time to now: ``bench cache`` removes the least recently used first. A
    folder that cannot be written is no error."""
    try:
        os.utime(path)
    except OSError:
        pass


def save_npz_cache(path: str | Path, arrays: dict) -> None:
    """Write a cache ``.npz`` atomically; a folder that cannot be written only costs speed (no error)."""
    import numpy as np

    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, lambda fh: np.savez(fh, **arrays))
    except OSError:
        pass


def load_npz_cache(path: str | Path, names: tuple[str, ...] | None = None) -> dict | None:
    """The arrays of the cache ``.npz`` at ``path`` (all, or ``names``), or None when it is missing. An entry
    that cannot be read (truncated, flipped bytes, empty, an array missing) is no error: one note on stderr, the
    entry is removed and None returned, so the caller rebuilds it from its inputs."""
    import numpy as np

    path = Path(path)
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if not isinstance(z, np.lib.npyio.NpzFile):
                raise ValueError("not an .npz archive")
            return {k: z[k] for k in (z.files if names is None else names)}
    except Exception as exc:  # noqa: BLE001  (BadZipFile, EOFError, ValueError, KeyError, OSError, zlib.error...)
        reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        log.warning(f"bench: rebuilding the unreadable cache entry {path} ({type(exc).__name__}: {reason})")
        try:
            path.unlink()
        except OSError:
            pass
        return None
