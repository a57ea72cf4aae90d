"""Versioned facts about the YCB-Video test set that a run records (regenerate with ``scripts/make_manifests.py``).

Files here:
- ``ycbv_test_keyframes.txt``: the 2949 test keyframes (``00SS/FFFFFF``), toolbox order.
- ``classes.txt``: the 21 class names (class id = 1-based line number).
- ``ycbv_test.json``: keyframe count, per-scene counts and sha256 of the keyframe list, class names,
  symmetric sets (PoseCNN and BOP, 1-based ids), camera intrinsics per video range, depth factor.
- ``checksums.sha256``: sha256 of the ``../shared`` files the golden test reads (``sha256sum -c`` format,
  paths relative to ``../shared``).
"""

from __future__ import annotations

import json
from functools import lru_cache
from pathlib import Path

import numpy as np

MANIFEST_DIR = Path(__file__).resolve().parent
DEFAULT_MANIFEST = "ycbv_test.json"


def manifest_path(name: str = DEFAULT_MANIFEST) -> Path:
    """Path of a manifest file shipped in this package (e.g. ``"ycbv_test_keyframes.txt"``)."""
    path = MANIFEST_DIR / name
    if not path.is_file():
        from bench.errors import InputError

        raise InputError(path, "no such manifest file in data_manifests/")
    return path


@lru_cache(maxsize=4)
def _load_json(name: str) -> dict:
    with open(manifest_path(name), encoding="utf-8") as f:
        return json.load(f)


def load_manifest(name: str = DEFAULT_MANIFEST) -> dict:
    """The parsed JSON manifest (a fresh copy; see the module docstring for its keys)."""
    return json.loads(json.dumps(_load_json(name)))


def class_names(name: str = DEFAULT_MANIFEST) -> list[str]:
    """The 21 YCB-Video class names in class-id order (class id = position + 1)."""
    return list(_load_json(name)["classes"])


def symmetric_classes(set_name: str, name: str = DEFAULT_MANIFEST) -> frozenset[int]:
    """The 1-based class ids of a symmetric set of the manifest (``"posecnn"`` or ``"bop"``)."""
    sets = _load_json(name)["symmetric"]
    if set_name not in sets or not isinstance(sets[set_name], list):
        from bench.errors import InputError

        raise InputError(manifest_path(name), f"no symmetric set {set_name!r}", field="symmetric")
    return frozenset(int(c) for c in sets[set_name])


def camera_for_video(video: int, name: str = DEFAULT_MANIFEST) -> tuple[np.ndarray, float]:
    """Default intrinsics ``K`` (3, 3) in pixels and depth factor (PNG units per metre) of a YCB-Video video.

    Videos 0..59 (and data_syn) use the first camera, videos >= 60 the second (DenseFusion/PoseCNN loaders).
    """
    manifest = _load_json(name)
    for cam in manifest["cameras"]:
        lo, hi = cam["videos"]
        if lo <= video <= hi:
            K = np.array([[cam["fx"], 0.0, cam["cx"]], [0.0, cam["fy"], cam["cy"]], [0.0, 0.0, 1.0]])
            return K, float(manifest["factor_depth"])
    from bench.errors import InputError

    raise InputError(manifest_path(name), f"no camera listed for video {video}", field="cameras")


def file_sha256(path: str | Path) -> str:
    """Hex sha256 of one file's bytes."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def tree_sha256(root: str | Path, pattern: str = "**/*", digests=None) -> tuple[str, int]:
    """(hex sha256, file count) of the files under ``root`` matching ``pattern``: the sha256 of the sorted
    lines ``"<sha256>  <path relative to root>\\n"`` (what ``sha256sum`` prints), so one digest names a folder.
    ``digests(paths)``, when given, returns the files' sha256 (32 bytes each, or None when one cannot be read)
    in place of reading every file here."""
    import hashlib
    import os

    root = Path(root)
    # (relative path's parts, path): sorted like the paths themselves (pathlib compares parts), but cheaper
    prefix = "" if str(root) == "." else str(root).rstrip("/") + "/"

    def parts(p: Path) -> list[str]:
        s = str(p)
        return (s[len(prefix) :] if s.startswith(prefix) else p.relative_to(root).as_posix()).split("/")

    files = sorted((parts(p), p) for p in root.glob(pattern) if os.path.isfile(p))
    paths = [p for _, p in files]
    hexes = None if digests is None else digests(paths)
    hexes = [file_sha256(p) for p in paths] if hexes is None else [d.hex() for d in hexes]
    lines = "".join(f"{h}  {'/'.join(parts)}\n" for h, (parts, _) in zip(hexes, files))
    return hashlib.sha256(lines.encode()).hexdigest(), len(files)
