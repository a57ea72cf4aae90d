"""Parsed per-keyframe result files of an init source in one columnar file (like the GT cache).

``cached_reads(source, paths)`` returns ``{path: (class_ids (N,), poses list of T (4, 4) | None)}``, the same
values as ``source.read(path)`` for every path, bit for bit. The file, ``<cache>/inits/<sha256>.npz``
(``$ARC6D_CACHE`` or ``~/.cache/arc6d``), is named by a hash of this format's version, the source's kind and
reading parameters (:meth:`PerKeyframeSource.read_parameters`), and the name and sha256 of every result file
(:func:`bench.file_digests.file_digests`: files whose ``stat`` is unchanged are not read again), so any change
reads the files again (with all their checks, errors naming the file) and writes a new cache. Arrays:
``counts`` (F,) rows per file, ``class_ids`` (M,), ``T`` (M, 4, 4) float64 metres (NaN rows where ``miss``),
``miss`` (M,) bool (an all-zero pose row).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np

from bench.atomic import default_cache_dir, load_npz_cache, mark_used, save_npz_cache
from bench.file_digests import file_digests

FORMAT_VERSION = b"arc6d-init-cache-2"


def cached_reads(source, paths: list[Path]) -> dict[Path, tuple[np.ndarray, list[np.ndarray | None]]]:
    """Parsed contents of the existing result files ``paths`` of ``source``, via the cache."""
    h = hashlib.sha256(FORMAT_VERSION)
    params = json.dumps({"kind": type(source).__name__, **source.read_parameters()}, sort_keys=True)
    h.update(len(params).to_bytes(8, "little") + params.encode())
    digests = file_digests(paths)
    if digests is None:  # unreadable: the reader reports it, naming the file
        return {p: source.read(p) for p in paths}
    for path, digest in zip(paths, digests):
        name = Path(path).name.encode()
        h.update(len(name).to_bytes(8, "little") + name + digest)
    cache = default_cache_dir() / "inits" / f"{h.hexdigest()}.npz"
    parsed = _read(cache, paths) if cache.is_file() else None
    if parsed is None:
        parsed = {path: source.read(path) for path in paths}
        _write(cache, [parsed[p] for p in paths])
    else:
        mark_used(cache)
    return parsed


def _read(cache: Path, paths: list[Path]):
    arrays = load_npz_cache(cache, ("counts", "class_ids", "T", "miss"))
    if arrays is None:
        return None
    counts, class_ids, T, miss = (arrays[n] for n in ("counts", "class_ids", "T", "miss"))
    if (
        counts.shape != (len(paths),)
        or counts.dtype.kind not in "iu"
        or (counts < 0).any()
        or class_ids.shape != (int(counts.sum()),)
        or T.shape != (len(class_ids), 4, 4)
        or miss.shape != class_ids.shape
    ):
        return None
    out, start = {}, 0
    for path, n in zip(paths, counts):
        stop = start + int(n)
        out[path] = (class_ids[start:stop], [None if miss[m] else T[m] for m in range(start, stop)])
        start = stop
    return out


def _write(cache: Path, parsed: list) -> None:
    rows = [(c, T) for class_ids, poses in parsed for c, T in zip(class_ids, poses)]
    nan_T = np.full((4, 4), np.nan)
    arrays = {
        "counts": np.asarray([len(class_ids) for class_ids, _ in parsed], dtype=np.int64),
        "class_ids": np.asarray([c for c, _ in rows], dtype=np.int64),
        "T": np.asarray([nan_T if T is None else T for _, T in rows], dtype=np.float64).reshape(-1, 4, 4),
        "miss": np.asarray([T is None for _, T in rows], dtype=bool),
    }
    save_npz_cache(cache, arrays)
