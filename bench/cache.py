"""``bench cache``: what the cache folder (``$ARC6D_CACHE`` or ``~/.cache/arc6d``) holds, and trimming it.

Everything there is rebuilt from its inputs when missing, so removing an entry costs only the time of the run
that next needs it; no score depends on it. Entries: the ``.npz`` files of the caches in :data:`KINDS` and each
generated default dataset (``synth-mini-v<N>``; an older generator version is never read again). An entry's
last use is its modification time: the readers touch what they use (:func:`bench.atomic.mark_used`).

Python API: :func:`entries`, :func:`to_remove`, :func:`remove`. CLI: ``bench cache`` reports;
``--older-than DAYS`` / ``--max-size MIB`` remove (``--dry-run`` lists instead).
"""

from __future__ import annotations

import argparse
import fcntl
import logging
import os
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

from bench.atomic import default_cache_dir
from bench.errors import InputError
from bench.synth import DEFAULT_DATASET_PREFIX, generation_lock

log = logging.getLogger(__name__)

KINDS = {
    "gt": "ground truth of a keyframe list (bench.datasets.gt_cache)",
    "inits": "parsed per-keyframe result files (bench.inits.result_cache)",
    "trees": "nearest-neighbour grids of model points (bench.scoring)",
    "meshes": "parsed OBJ geometry (bench.mesh_cache)",
    "digests": "sha256 of data files, remembered by their stat (bench.file_digests)",
}
"""Sub-folder -> what its ``.npz`` files hold."""
DATASETS = "datasets"
"""The kind of the generated default datasets (folders ``synth-mini-v<N>`` in the cache folder itself)."""
DATASET_FOLDER = re.compile(re.escape(DEFAULT_DATASET_PREFIX) + r"\d+")
ENTRY_NAME = re.compile(r"[0-9a-f]{64}\.npz")
"""An entry's file name: the sha256 of its inputs (every cache of :data:`KINDS` names its files so). Other files in
those folders are not arc6d's and are never listed or removed."""
LEFTOVER_NAME = re.compile(r"\.[0-9a-f]{64}\.npz\..+\.tmp")
"""A killed writer's temporary file of an entry (:func:`bench.atomic.atomic_write`)."""
LEFTOVER_AGE_S = 3600.0
"""A writer's temporary file (``.<name>.*.tmp``, :func:`bench.atomic.atomic_write`) older than this is the
leftover of a killed process; removed by any trimming."""
MIB = 1024 * 1024
DAY_S = 86400.0


@dataclass(frozen=True)
class Entry:
    kind: str  # a KINDS key or DATASETS
    path: Path
    size: int  # bytes (a dataset: all its files)
    last_used: float  # modification time, seconds since the epoch


def _tree_size(folder: Path) -> int:
    total = 0
    for dirpath, _, files in os.walk(folder):
        for name in files:
            try:
                total += os.lstat(os.path.join(dirpath, name)).st_size
            except OSError:
                pass
    return total


def entries(root: str | Path | None = None) -> list[Entry]:
    """The entries under ``root`` (default :func:`default_cache_dir`), oldest use first; files and folders that are
    not arc6d's are left out."""
    root = Path(root) if root is not None else default_cache_dir()
    out = []
    for kind in _kind_folders(root):
        try:
            with os.scandir(root / kind) as it:
                for e in it:
                    if ENTRY_NAME.fullmatch(e.name) and e.is_file(follow_symlinks=False):
                        st = e.stat(follow_symlinks=False)
                        out.append(Entry(kind, Path(e.path), st.st_size, st.st_mtime))
        except OSError:
            continue
    try:
        with os.scandir(root) as it:
            for e in it:
                if e.is_dir(follow_symlinks=False) and DATASET_FOLDER.fullmatch(e.name):
                    out.append(
                        Entry(DATASETS, Path(e.path), _tree_size(Path(e.path)), e.stat(follow_symlinks=False).st_mtime)
                    )
    except OSError:
        pass
    return sorted(out, key=lambda e: (e.last_used, str(e.path)))


def _kind_folders(root: Path) -> list[str]:
    """The :data:`KINDS` sub-folders of ``root`` that are real folders in it: a symbolic link (to a folder
    elsewhere) is never followed, so nothing outside the cache folder is listed or removed."""
    return [kind for kind in KINDS if (root / kind).is_dir() and not (root / kind).is_symlink()]


def leftovers(root: str | Path | None = None, now: float | None = None) -> list[Path]:
    """Temporary files of killed writers in the cache's sub-folders (older than :data:`LEFTOVER_AGE_S`)."""
    root = Path(root) if root is not None else default_cache_dir()
    now = time.time() if now is None else now
    out = []
    for kind in _kind_folders(root):
        for path in sorted((root / kind).glob(".*.tmp")):
            try:
                if (
                    LEFTOVER_NAME.fullmatch(path.name)
                    and not path.is_symlink()
                    and path.is_file()
                    and now - path.stat().st_mtime > LEFTOVER_AGE_S
                ):
                    out.append(path)
            except OSError:
                pass
    return out


def to_remove(
    found: list[Entry], *, older_than_days: float | None = None, max_mib: float | None = None, now: float | None = None
) -> list[Entry]:
    """Which of ``found`` to remove: those unused for more than ``older_than_days`` days, then the least recently
    used ones until the rest holds at most ``max_mib`` MiB. Oldest use first: both rules take the oldest, so the
    result is the shortest run of oldest entries that leaves none of either kind."""
    now = time.time() if now is None else now
    rest = sum(e.size for e in found)
    chosen = []
    for e in sorted(found, key=lambda e: (e.last_used, str(e.path))):
        too_old = older_than_days is not None and now - e.last_used > older_than_days * DAY_S
        too_big = max_mib is not None and rest > max_mib * MIB
        if not (too_old or too_big):
            break
        chosen.append(e)
        rest -= e.size
    return chosen


def remove(entry: Entry) -> bool:
    """Delete ``entry``; False (nothing deleted) when it is gone already or a dataset is being generated.
    :class:`InputError` naming the path when it cannot be deleted."""
    try:
        if entry.kind != DATASETS:
            entry.path.unlink()
            return True
        with open(generation_lock(entry.path), "w") as lock:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                return False
            shutil.rmtree(entry.path)
            return True
    except FileNotFoundError:
        return False
    except OSError as err:
        raise InputError(entry.path, f"cannot remove it: {err.strerror or err}") from err


def _when(t: float) -> str:
    return time.strftime("%Y-%m-%d %H:%M", time.localtime(t))


def _size(n: float) -> str:
    return f"{n / MIB:.1f} MiB" if n >= MIB / 10 else f"{n / 1024:.0f} KiB"


def report(found: list[Entry], root: Path) -> str:
    """A table: per kind, entries, MiB and the oldest and newest use."""
    lines = [f"cache folder {root}", f"{'kind':<9} {'entries':>7} {'MiB':>8}  last used (oldest .. newest)"]
    for kind in [*KINDS, DATASETS]:
        mine = [e for e in found if e.kind == kind]
        if mine:
            used = f"{_when(min(e.last_used for e in mine))} .. {_when(max(e.last_used for e in mine))}"
            lines.append(f"{kind:<9} {len(mine):>7} {sum(e.size for e in mine) / MIB:>8.1f}  {used}")
    lines.append(f"{'total':<9} {len(found):>7} {sum(e.size for e in found) / MIB:>8.1f}")
    return "\n".join(lines)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """Options of ``bench cache``."""
    p.add_argument(
        "--older-than",
        type=float,
        default=None,
        metavar="DAYS",
        help="remove the entries not used for more than DAYS days (0: all of them)",
    )
    p.add_argument(
        "--max-size",
        type=float,
        default=None,
        metavar="MIB",
        help="then remove the least recently used entries until the rest holds at most MIB MiB",
    )
    p.add_argument("--dry-run", action="store_true", help="list what would be removed; remove nothing")


def main(args) -> int:
    for flag, value in (("--older-than", args.older_than), ("--max-size", args.max_size)):
        if value is not None and not value >= 0:
            raise InputError(None, f"must be a number >= 0, got {value}", flag)
    trimming = args.older_than is not None or args.max_size is not None
    if args.dry_run and not trimming:
        raise InputError(None, "says what --older-than or --max-size would remove; give one of them", "--dry-run")
    root = default_cache_dir()
    found = entries(root)
    if not trimming:
        log.info(report(found, root))
        return 0
    now = time.time()
    chosen = to_remove(found, older_than_days=args.older_than, max_mib=args.max_size, now=now)
    stale = leftovers(root, now)
    if args.dry_run:
        for e in chosen:
            log.info(f"would remove {e.path.relative_to(root)}  {_size(e.size)}, last used {_when(e.last_used)}")
        log.info(
            f"would remove {len(chosen)} entries ({_size(sum(e.size for e in chosen))}) "
            f"and {len(stale)} leftover temporary files"
        )
        return 0
    removed = []
    for e in chosen:
        if remove(e):
            removed.append(e)
        elif e.path.exists():
            log.info(f"kept {e.path.relative_to(root)}: its generation is running")
    for path in stale:
        path.unlink(missing_ok=True)
    freed = sum(e.size for e in removed)
    log.info(
        f"removed {len(removed)} entries ({_size(freed)}) and {len(stale)} leftover temporary files; "
        f"{_size(sum(e.size for e in found) - freed)} left in {root}"
    )
    return 0
