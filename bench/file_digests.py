"""sha256 digests of many small input files, remembered between runs by each file's ``stat``.

The caches of a full evaluation are named by the bytes of about 6000 ``meta.mat`` and result files (the GT
cache, the result-file cache, the init's provenance digest); reading and hashing them all on every run costs
a few tenths of a second. :func:`file_digests` returns the same digests as hashing every file, but reads only
the files whose ``stat`` changed since they were last hashed: a memo per folder,
``<cache>/digests/<sha256 of the folder's path>.npz`` (``$ARC6D_CACHE`` or ``~/.cache/arc6d``), holds for each
file its name, ``(device, inode, size, mtime_ns, ctime_ns)`` and sha256. Writing a file changes its ``ctime``
(which no program can set back; ``utime`` also moves it), replacing it changes its inode, so a changed file
hashes again. A file changed within :data:`RACY_NS` of being hashed is not remembered (a second write in the
same timestamp tick could keep its ``stat``; git's "racy" rule), so it hashes again on the next run too.
Arrays of a memo: ``names`` (N,) str, ``stat`` (N, 5) uint64, ``sha256`` (N, 32) uint8.
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path

import numpy as np

from bench.atomic import default_cache_dir, load_npz_cache, mark_used, save_npz_cache

MEMO_VERSION = b"arc6d-digests-1"

RACY_NS = 2_000_000_000
"""A file whose mtime or ctime is this close to (or after) the moment it was hashed is not remembered
(nanoseconds; covers file systems with timestamps of up to 2 s resolution)."""


def file_digests(paths: list[str | Path]) -> list[bytes] | None:
    """The sha256 (32 bytes) of each file's contents, in order; None when one cannot be read."""
    by_folder: dict[str, list[int]] = {}
    paths = [os.fspath(p) for p in paths]
    for i, p in enumerate(paths):
        by_folder.setdefault(os.path.dirname(os.path.abspath(p)), []).append(i)
    out: list[bytes | None] = [None] * len(paths)
    for folder, rows in by_folder.items():
        digests = _folder_digests(folder, [os.path.basename(paths[i]) for i in rows])
        if digests is None:
            return None
        for i, d in zip(rows, digests):
            out[i] = d
    return out


def _memo_path(folder: str) -> Path:
    return default_cache_dir() / "digests" / f"{hashlib.sha256(MEMO_VERSION + folder.encode()).hexdigest()}.npz"


def _stat_row(st: os.stat_result) -> tuple[int, ...]:
    """The remembered fields, each as its low 64 bits (stored as uint64)."""
    return tuple(v & 0xFFFF_FFFF_FFFF_FFFF for v in (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns))


def _folder_digests(folder: str, names: list[str]) -> list[bytes] | None:
    memo_path = _memo_path(folder)
    memo = _read_memo(memo_path)
    out, changed = [], False
    for name in names:
        path = os.path.join(folder, name)
        try:
            st = os.stat(path)
        except OSError:
            return None
        row = _stat_row(st)
        known = memo.get(name)
        if known is not None and known[0] == row:
            out.append(known[1])
            continue
        now = time.time_ns()
        try:
            digest = _hash_file(path)
            st_after = os.stat(path)
        except OSError:
            return None
        out.append(digest)
        if _stat_row(st_after) == row and max(st.st_mtime_ns, st.st_ctime_ns) < now - RACY_NS:
            memo[name] = (row, digest)
            changed = True
        elif name in memo:
            del memo[name]
            changed = True
    if changed:
        _write_memo(memo_path, memo)
    elif memo:
        mark_used(memo_path)
    return out


def _hash_file(path: str) -> bytes:
    with open(path, "rb") as f:
        return hashlib.sha256(f.read()).digest()


def _read_memo(path: Path) -> dict[str, tuple[tuple[int, ...], bytes]]:
    arrays = load_npz_cache(path, ("names", "stat", "sha256"))
    if arrays is None:
        return {}
    names, stat, sha = arrays["names"], arrays["stat"], arrays["sha256"]
    if names.ndim != 1 or stat.shape != (len(names), 5) or sha.shape != (len(names), 32):
        return {}
    stat_rows = [tuple(r) for r in stat.tolist()]
    sha_bytes = sha.tobytes()
    return {str(n): (stat_rows[i], sha_bytes[32 * i : 32 * i + 32]) for i, n in enumerate(names.tolist())}


def _write_memo(path: Path, memo: dict[str, tuple[tuple[int, ...], bytes]]) -> None:
    names = sorted(memo)
    save_npz_cache(
        path,
        {
            "names": np.asarray(names, dtype=str),
            "stat": np.asarray([memo[n][0] for n in names], dtype=np.uint64).reshape(-1, 5),
            "sha256": np.frombuffer(b"".join(memo[n][1] for n in names), dtype=np.uint8).reshape(-1, 32),
        },
    )
