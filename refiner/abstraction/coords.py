"""The supervised ``coords`` objective's per-vertex target: normalised object coordinates.

Per class a fixed, smooth field that is unique on the surface: object coordinates (metres) normalised by the
mesh's axis-aligned bounding box to [-1, 1] per axis, then mapped affinely to [COORD_LOW, 1]^3, so every object
value stays away from the background value 0 (the G-buffer clears to 0). The same function annotates the meshes
for A_R (``bench.pipeline``), renders the per-pixel training target (G-buffer at the GT poses) and is what the
oracle diagnostic renders.
"""

from __future__ import annotations

import numpy as np

COORD_LOW = 0.2
"""Smallest coordinate-feature value per channel (background renders as 0)."""
COORD_DIM = 3


def _box(mesh) -> tuple[np.ndarray, np.ndarray]:
    """(centre (3,), half size (3,)) of the mesh's axis-aligned bounding box, metres."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    return 0.5 * (lo + hi), np.maximum(0.5 * (hi - lo), 1e-9)


def encode_coordinates(xyz_obj: np.ndarray, mesh) -> np.ndarray:
    """Object-frame points (..., 3) metres -> coordinate features (..., 3) float32 in [COORD_LOW, 1] on the box."""
    centre, half = _box(mesh)
    unit = (np.asarray(xyz_obj, dtype=np.float64) - centre) / half
    return (COORD_LOW + (1.0 - COORD_LOW) * 0.5 * (unit + 1.0)).astype(np.float32)


def decode_coordinates(features: np.ndarray, mesh) -> np.ndarray:
    """Coordinate features (..., 3) -> object-frame points (..., 3) float64 metres (inverse of encode)."""
    centre, half = _box(mesh)
    unit = 2.0 * (np.asarray(features, dtype=np.float64) - COORD_LOW) / (1.0 - COORD_LOW) - 1.0
    return centre + unit * half


def coordinate_features(mesh) -> np.ndarray:
    """(V, 3) float32 per-vertex coordinate features of ``mesh`` (see the module docstring)."""
    return encode_coordinates(mesh.vertices, mesh)


def coordinate_meshes(meshes) -> list:
    """The meshes annotated with :func:`coordinate_features` (new Mesh objects)."""
    return [m.with_features(coordinate_features(m)) for m in meshes]


def render_coordinate_target(
    renderer, coord_meshes, T_cam_obj: np.ndarray, K: np.ndarray, label_inst: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel training target: the G-buffer of ``coord_meshes`` (from :func:`coordinate_meshes`) at the GT poses
    ``T_cam_obj`` (N, 4, 4). Returns (target (H, W, 3) float32, 0 off objects; valid (H, W) bool).

    With ``label_inst`` (H, W) (instance ids i + 1 of the colour render, 0 = background / occluders such as a
    table), a pixel is valid only where both renders agree on the instance, so occluders stay background.
    """
    gbuf = renderer.render(list(coord_meshes), np.asarray(T_cam_obj, dtype=np.float64), K)
    valid = gbuf.inst > 0
    if label_inst is not None:
        valid &= gbuf.inst == label_inst
    target = np.where(valid[..., None], gbuf.feat, 0.0).astype(np.float32)
    return target, valid
