"""Model geometry parsed once, not once per process: the refinement's meshes from a cache file.

A YCB-Video ``textured.obj`` (16384 faces) parses in about 0.1 s with trimesh, and importing trimesh costs about
0.8 s more; every ``bench run`` process (each pool worker too) paid both for every model it met. The refinement
renders per-vertex features only, so it needs the geometry alone: vertices, faces and UVs, never the texture.
:func:`load_refinement_mesh` returns exactly the arrays :func:`refiner.mesh.load_mesh` gives (same dtypes, same
bits, same name), without the texture, from ``<cache>/meshes/<sha256>.npz`` (``$ARC6D_CACHE`` or
``~/.cache/arc6d``). The file is named by this format's version, the OBJ's resolved path and the sha256 of its
bytes (:func:`bench.file_digests.file_digests`: not read again while its ``stat`` is unchanged). It also records
the material files the OBJ names (``mtllib``), with their sha256 (zeros where absent), checked on every read: a
changed, added or removed material file parses the OBJ again. A missing or unreadable OBJ skips the cache, so
the loader reports it as usual; an unreadable cache file is parsed and written again.
Arrays of a file: ``vertices`` (V, 3) float32 metres, ``faces`` (F, 3) int32, ``uv`` (V, 2) float32 (absent when
the OBJ has none), ``name`` () str, ``materials`` (M,) str (names relative to the OBJ's folder), ``material_sha256``
(M, 32) uint8.
"""

from __future__ import annotations

import hashlib
import logging
import threading
from pathlib import Path

import numpy as np

from bench.atomic import default_cache_dir, load_npz_cache, mark_used, save_npz_cache
from bench.file_digests import file_digests
from refiner.mesh import Mesh, material_libraries, parse_mesh

log = logging.getLogger(__name__)

FORMAT_VERSION = b"arc6d-mesh-cache-1"
_NO_FILE = bytes(32)

_LOADED: dict[tuple[str, bytes], Mesh] = {}  # this process: one Mesh object per (path, OBJ digest)
_LOCK = threading.Lock()


def load_refinement_mesh(path: str | Path) -> Mesh:
    """The mesh at ``path`` (OBJ: vertices in the file's units, metres for YCB-Video) without its texture: from
    the cache when it holds this file's bytes, else parsed by :func:`refiner.mesh.parse_mesh` and cached. Repeated
    calls return the same object while the file is unchanged (the renderers cache GPU buffers per Mesh)."""
    path = Path(path).resolve()
    digest = file_digests([path])
    if digest is None:  # missing or unreadable: the loader's error names the file
        return _geometry(parse_mesh(path))
    key = (str(path), digest[0])
    with _LOCK:
        mesh = _LOADED.get(key)
    if mesh is not None:
        return mesh
    entry = cache_file(path, digest[0])
    mesh = _read(entry, path)
    if mesh is None:
        mesh = _geometry(parse_mesh(path))  # not load_mesh's memo: it may hold this path before a change
        _write(entry, path, mesh)
    else:
        mark_used(entry)
    with _LOCK:
        return _LOADED.setdefault(key, mesh)


def cache_file(path: Path, obj_sha256: bytes) -> Path:
    """``<cache>/meshes/<sha256 of version, resolved path and the OBJ's sha256>.npz``."""
    h = hashlib.sha256(FORMAT_VERSION)
    p = str(path).encode("utf-8")
    h.update(len(p).to_bytes(8, "little") + p + obj_sha256)
    return default_cache_dir() / "meshes" / f"{h.hexdigest()}.npz"


def _geometry(mesh: Mesh) -> Mesh:
    return Mesh(name=mesh.name, vertices=mesh.vertices, faces=mesh.faces, uv=mesh.uv)


def _material_digests(folder: Path, names: list[str]) -> bytes:
    out = []
    for name in names:
        d = file_digests([folder / name]) if (folder / name).is_file() else None
        out.append(d[0] if d else _NO_FILE)
    return b"".join(out)


def _read(entry: Path, obj: Path) -> Mesh | None:
    arrays = load_npz_cache(entry)
    if arrays is None:
        return None
    try:
        names = [str(n) for n in arrays["materials"].tolist()]
        stored = arrays["material_sha256"].tobytes()
        vertices, faces, uv = arrays["vertices"], arrays["faces"], arrays.get("uv")
        if (
            vertices.ndim != 2
            or vertices.shape[1:] != (3,)
            or faces.ndim != 2
            or faces.shape[1:] != (3,)
            or (uv is not None and uv.shape != (len(vertices), 2))
            or (faces.size and (faces.min() < 0 or faces.max() >= len(vertices)))
        ):
            raise ValueError("arrays of the wrong shape")
        if _material_digests(obj.parent, names) != stored:
            return None  # a material file changed: parse again
        return Mesh(name=str(arrays["name"]), vertices=vertices, faces=faces, uv=uv)
    except (ValueError, KeyError, TypeError) as exc:
        log.warning(f"bench: rebuilding the unreadable cache entry {entry} ({type(exc).__name__}: {exc})")
        entry.unlink(missing_ok=True)
        return None


def _write(entry: Path, obj: Path, mesh: Mesh) -> None:
    names = material_libraries(obj)
    arrays = {
        "vertices": mesh.vertices,
        "faces": mesh.faces,
        "name": np.asarray(mesh.name),
        "materials": np.asarray(names, dtype=str),
        "material_sha256": np.frombuffer(_material_digests(obj.parent, names), np.uint8).reshape(-1, 32),
    }
    if mesh.uv is not None:
        arrays["uv"] = mesh.uv
    save_npz_cache(entry, arrays)
