"""Level of detail: meshes decimated for the refinement's renders (quadric edge collapse, fast_simplification).

The G-buffer render of llvmpipe (Mesa's CPU rasteriser) pays per triangle, not only per pixel: a YCB-Video
model has 16384 faces, about one per covered pixel at 640×480, and at 160×120 most of them cover no pixel
centre but are still set up. :func:`decimated` gives a mesh with at most ``max_faces`` faces, with the per-vertex
features of the nearest original vertex. With 2048 faces the surfaces of the 21 YCB-Video models stay within
0.4-1.7 mm (p99, both ways; at most 0.6-3.7 mm, the largest at thin parts such as the clamps and the mug's
handle) of the originals (``benchmarks/bm_lod.py``).
"""

from __future__ import annotations

import weakref

import numpy as np

from .mesh import Mesh, welded_faces

_DECIMATED: "weakref.WeakKeyDictionary[Mesh, dict[int, Mesh]]" = weakref.WeakKeyDictionary()


def decimated(mesh: Mesh, max_faces: int) -> Mesh:
    """``mesh`` with at most ``max_faces`` faces (``mesh`` itself when it has no more; cached per Mesh object).

    The vertices are first welded (:func:`refiner.mesh.welded_faces`: textured OBJs repeat a vertex at every UV
    seam, which would decimate as open borders and crack), then collapsed by fast_simplification's quadric
    simplification. Positions: the collapses' quadric-optimal points (metres, object frame). Features (V', D):
    those of the nearest original vertex. UV and texture are dropped (the G-buffer does not use them).
    """
    max_faces = int(max_faces)
    if max_faces < 4:
        raise ValueError(f"max_faces must be >= 4, got {max_faces}")
    if len(mesh.faces) <= max_faces:
        return mesh
    per_mesh = _DECIMATED.setdefault(mesh, {})
    out = per_mesh.get(max_faces)
    if out is None:
        out = per_mesh[max_faces] = _decimate(mesh, max_faces)
    return out


def _decimate(mesh: Mesh, max_faces: int) -> Mesh:
    import fast_simplification
    from pykdtree.kdtree import KDTree

    V = np.asarray(mesh.vertices, dtype=np.float64)
    weld, n, F = welded_faces(V, mesh.faces)
    Vw = np.zeros((n, 3))
    np.add.at(Vw, weld, V)
    Vw /= np.bincount(weld, minlength=n)[:, None]
    verts: np.ndarray
    faces: np.ndarray
    if len(F) <= max_faces:
        verts, faces = Vw, F
    else:
        verts, faces = fast_simplification.simplify(
            Vw.astype(np.float32), F.astype(np.int32), target_reduction=1.0 - max_faces / len(F)
        )
    verts = np.asarray(verts, dtype=np.float64)
    features = None
    if mesh.features is not None:
        _, nearest = KDTree(V).query(verts, k=1)
        features = mesh.features[np.asarray(nearest, dtype=np.int64)]
    return Mesh(name=mesh.name, vertices=verts, faces=np.asarray(faces), features=features)
