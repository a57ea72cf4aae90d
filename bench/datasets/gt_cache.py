"""Ground truth of a whole keyframe list in one columnar file, instead of one ``meta.mat`` read per keyframe.

``cached_frames(dataset)`` returns the same :class:`Frame` objects as ``[dataset.frame(i) for i in
range(len(dataset))]`` (same keys, indices, intrinsics, depth factors, object class ids and pose bits). The file,
``<cache>/gt/<sha256>.npz`` (``$ARC6D_CACHE`` or ``~/.cache/arc6d``), is named by a hash of every input: this
format's version, the dataset root, ``classes.txt``, the keyframe keys and their indices, and the sha256 of every
``meta.mat`` (:func:`bench.file_digests.file_digests`: files whose ``stat`` is unchanged are not read again). Any
change of an input names
another file, so a stale cache is never read; the first run with new
inputs reads the ``meta.mat`` files (with all their checks) and writes the cache atomically. A missing or
unreadable ``meta.mat`` skips the cache, so the reader reports it as usual. Arrays in the file: ``counts`` (F,)
objects per frame, ``class_ids`` (M,), ``T`` (M, 4, 4) float64 metres, ``K`` (F, 3, 3), ``factor_depth`` (F,).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np

from bench.atomic import default_cache_dir, load_npz_cache, mark_used, save_npz_cache
from bench.datasets.ycbv import Frame, GTObject
from bench.file_digests import file_digests

FORMAT_VERSION = b"arc6d-gt-cache-2"


def cache_path(dataset) -> Path | None:
    """Where the cache of ``dataset``'s keyframe list lives, or None when a ``meta.mat`` cannot be read."""
    h = hashlib.sha256(FORMAT_VERSION)
    for part in (str(Path(dataset.root).resolve()), "\n".join(dataset.keys)):
        h.update(len(part).to_bytes(8, "little") + part.encode("utf-8"))
    h.update(np.asarray([dataset.frame_index(k) for k in dataset.keys], dtype=np.int64).tobytes())
    digests = file_digests(
        [Path(dataset.root) / "image_sets" / "classes.txt"] + [dataset.meta_path(k) for k in dataset.keys]
    )
    if digests is None:
        return None
    h.update(b"".join(digests))
    return default_cache_dir() / "gt" / f"{h.hexdigest()}.npz"


def cached_frames(dataset) -> list[Frame]:
    """All frames of ``dataset`` in list order, from the cache when it matches the inputs (written on a miss)."""
    path = cache_path(dataset)
    if path is not None and path.is_file():
        frames = _read(path, dataset)
        if frames is not None:
            mark_used(path)
            return frames
    frames = [dataset.frame(i) for i in range(len(dataset))]
    if path is not None:
        _write(path, frames)
    return frames


def _read(path: Path, dataset) -> list[Frame] | None:
    arrays = load_npz_cache(path, ("counts", "class_ids", "T", "K", "factor_depth"))
    if arrays is None:
        return None  # unreadable: read the meta files again
    counts, class_ids, T, K, factor = (arrays[n] for n in ("counts", "class_ids", "T", "K", "factor_depth"))
    F = len(dataset)
    if (
        counts.shape != (F,)
        or counts.dtype.kind not in "iu"
        or (counts < 0).any()
        or K.shape != (F, 3, 3)
        or factor.shape != (F,)
        or class_ids.shape != (int(counts.sum()),)
        or T.shape != (len(class_ids), 4, 4)
    ):
        return None
    T.setflags(write=False)
    frames = []
    start = 0
    for i, key in enumerate(dataset.keys):
        stop = start + int(counts[i])
        objects = [GTObject(int(class_ids[m]), T[m]) for m in range(start, stop)]
        frames.append(dataset.make_frame(key, K[i], float(factor[i]), objects))
        start = stop
    return frames


def _write(path: Path, frames: list[Frame]) -> None:
    objects = [o for f in frames for o in f.objects]
    arrays = {
        "counts": np.asarray([len(f.objects) for f in frames], dtype=np.int64),
        "class_ids": np.asarray([o.class_id for o in objects], dtype=np.int64),
        "T": np.asarray([o.T_cam_obj for o in objects], dtype=np.float64).reshape(-1, 4, 4),
        "K": np.asarray([f.K for f in frames], dtype=np.float64).reshape(-1, 3, 3),
        "factor_depth": np.asarray([f.factor_depth for f in frames], dtype=np.float64),
    }
    save_npz_cache(path, arrays)
