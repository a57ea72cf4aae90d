"""Fusion of learned descriptors onto a mesh (paper Sec. III-C).

Point-feature pairs collected from many rendered views (object frame) are voxel-grid downsampled (positions and
descriptors averaged per voxel) with a voxel size chosen so that about ``num_voxels`` voxels are occupied, and
each mesh vertex gets the inverse-distance-weighted descriptor of its ``k`` nearest voxels.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from refiner.geometry import basis_with_z
from refiner.training_defaults import FUSION_VIEWS, FUSION_VOXELS

DEFAULT_NUM_VOXELS = FUSION_VOXELS
DEFAULT_NEIGHBOURS = 4


def _cell_keys(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """One int64 key per point naming its voxel."""
    cells = np.floor((points - points.min(axis=0)) / voxel_size).astype(np.int64)
    dims = cells.max(axis=0) + 1
    return (cells[:, 0] * dims[1] + cells[:, 1]) * dims[2] + cells[:, 2]


def voxel_downsample(points: np.ndarray, features: np.ndarray, voxel_size: float) -> tuple[np.ndarray, np.ndarray]:
    """Average points (P, 3) metres and features (P, D) within each cubic voxel of edge ``voxel_size`` metres.

    Returns (centroids (Q, 3), mean features (Q, D)) for the Q occupied voxels.
    """
    if voxel_size <= 0:
        raise ValueError(f"voxel_size must be positive, got {voxel_size}")
    _, inverse, counts = np.unique(_cell_keys(points, voxel_size), return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    q = counts.size
    sum_p = np.zeros((q, 3))
    sum_f = np.zeros((q, features.shape[1]))
    np.add.at(sum_p, inverse, points)
    np.add.at(sum_f, inverse, features)
    return sum_p / counts[:, None], sum_f / counts[:, None]


def occupied_voxels(points: np.ndarray, voxel_size: float) -> int:
    """Number of occupied voxels of edge ``voxel_size`` for points (P, 3)."""
    return int(np.unique(_cell_keys(points, voxel_size)).size)


def voxel_size_for_count(points: np.ndarray, num_voxels: int = DEFAULT_NUM_VOXELS, iterations: int = 12) -> float:
    """Voxel edge (metres) giving about ``num_voxels`` occupied voxels for the surface points (P, 3).

    Starts from the bounding box (its surface area split into ``num_voxels`` squares) and refines by bisection
    in log space on the actual occupied count, so every object gets a near-constant voxel count.
    """
    extent = np.ptp(points, axis=0).astype(np.float64)
    area = 2.0 * (extent[0] * extent[1] + extent[1] * extent[2] + extent[0] * extent[2])
    guess = max(np.sqrt(area / num_voxels), 1e-6)
    lo, hi = guess / 8.0, guess * 8.0
    for _ in range(iterations):
        mid = np.sqrt(lo * hi)
        if occupied_voxels(points, mid) > num_voxels:
            lo = mid
        else:
            hi = mid
    return float(np.sqrt(lo * hi))


def interpolate_to_vertices(
    voxel_points: np.ndarray, voxel_features: np.ndarray, vertices: np.ndarray, k: int = DEFAULT_NEIGHBOURS
) -> np.ndarray:
    """Inverse-distance-weighted features (V, D) of the ``k`` nearest voxels of each vertex (V, 3)."""
    k = min(k, len(voxel_points))
    dist, idx = cKDTree(voxel_points).query(vertices, k=k)
    if k == 1:
        dist, idx = dist[:, None], idx[:, None]
    weights = 1.0 / np.maximum(dist, 1e-9)
    weights /= weights.sum(axis=1, keepdims=True)
    return np.einsum("vk,vkd->vd", weights, voxel_features[idx]).astype(np.float32)


def fuse_point_features(
    points: np.ndarray,
    features: np.ndarray,
    vertices: np.ndarray,
    num_voxels: int = DEFAULT_NUM_VOXELS,
    k: int = DEFAULT_NEIGHBOURS,
) -> tuple[np.ndarray, dict]:
    """Per-vertex descriptors (V, D) float32 from point-feature pairs (P, 3) / (P, D) in the object frame.

    Returns (features, info) with info = {'voxel_size_m', 'voxels', 'points'}.
    """
    points = np.asarray(points, np.float64)
    features = np.asarray(features, np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or len(points) != len(features) or len(points) == 0:
        raise ValueError(f"need (P, 3) points and (P, D) features with P > 0, got {points.shape}, {features.shape}")
    size = voxel_size_for_count(points, num_voxels)
    vox_p, vox_f = voxel_downsample(points, features, size)
    per_vertex = interpolate_to_vertices(vox_p, vox_f, np.asarray(vertices, np.float64), k)
    return per_vertex, {"voxel_size_m": size, "voxels": int(len(vox_p)), "points": int(len(points))}


def views_to_point_features(
    depth: np.ndarray, inst: np.ndarray, desc: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray, instance: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Object-frame points and descriptors of one rendered view.

    depth (H, W) metres (0 = none), inst (H, W) int, desc (D, H, W) network output, K (3, 3), T_cam_obj (4, 4)
    of the object drawn as ``instance``. Returns ((P, 3), (P, D)).
    """
    ys, xs = np.nonzero((inst == instance) & (depth > 0))
    z = depth[ys, xs].astype(np.float64)
    p_cam = np.stack([(xs - K[0, 2]) / K[0, 0] * z, (ys - K[1, 2]) / K[1, 1] * z, z], axis=1)
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    p_obj = (p_cam - t) @ R  # R^T (p - t) for row vectors
    return p_obj, desc[:, ys, xs].T.astype(np.float64)


def sample_view_poses(
    rng: np.random.Generator, num_views: int, distance_range_m: tuple[float, float] = (0.45, 0.9)
) -> np.ndarray:
    """(N, 4, 4) object-to-camera poses looking at the object origin from uniformly random directions, at
    distances uniform in ``distance_range_m`` metres, with a random roll about the optical axis."""
    poses = np.zeros((num_views, 4, 4))
    for i in range(num_views):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        eye = d * rng.uniform(*distance_range_m)
        R_obj_cam = basis_with_z(-d, preferred_axis=2)  # camera axes in the object frame, looking at 0
        roll = rng.uniform(-np.pi, np.pi)
        c, s = np.cos(roll), np.sin(roll)
        R_obj_cam = R_obj_cam @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
        poses[i, :3, :3] = R_obj_cam.T
        poses[i, :3, 3] = -R_obj_cam.T @ eye
        poses[i, 3, 3] = 1.0
    return poses


def fuse_object(
    describe,
    mesh,
    K: np.ndarray,
    width: int,
    height: int,
    rng: np.random.Generator,
    num_views: int = FUSION_VIEWS,
    num_voxels: int = DEFAULT_NUM_VOXELS,
    distance_range_m: tuple[float, float] = (0.45, 0.9),
    render=None,
    background=None,
    extra: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, dict]:
    """Fused per-vertex descriptors (V, D) of one mesh.

    describe: ``rgb (H, W, 3) uint8 -> (D, H, W)`` descriptors (e.g. ``LearnedAbstraction(..., mask_background=
    False)``); render: ``render_rgb``-like (default :func:`refiner.render.render_rgb`); background:
    ``rng -> (H, W, 3) uint8`` or None (black). Views whose object pixels are empty are skipped.
    extra: more object-frame point-feature pairs ((P, 3), (P, D)) fused with the rendered views' (e.g. from
    annotated dataset frames, :func:`frame_point_features`); ``num_views=0`` fuses only those.
    """
    if render is None:
        from refiner.render import render_rgb as render
    poses = sample_view_poses(rng, num_views, distance_range_m)
    pts, feats = [], []
    has_extra = extra is not None and len(extra[0]) > 0
    if extra is not None and has_extra:
        pts.append(np.asarray(extra[0], np.float64))
        feats.append(np.asarray(extra[1], np.float64))
    for T in poses:
        bg = background(rng) if background is not None else None
        out = render([mesh], T[None], K, width, height, background=bg)
        desc = np.asarray(describe(out.color), dtype=np.float32)
        p, f = views_to_point_features(out.depth, out.inst, desc, K, T)
        if len(p):
            pts.append(p)
            feats.append(f)
    if not pts:
        raise ValueError(f"mesh {getattr(mesh, 'name', '?')!r}: no view saw the object")
    fused, info = fuse_point_features(np.concatenate(pts), np.concatenate(feats), mesh.vertices, num_voxels)
    info["views"] = len(pts) - int(has_extra)
    info["extra_points"] = int(len(extra[0])) if extra is not None and has_extra else 0
    return fused, info


def frame_point_features(
    desc: np.ndarray, depth: np.ndarray, label: np.ndarray, K: np.ndarray, objects
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """Object-frame point-feature pairs of every annotated object of one dataset frame.

    desc (D, H, W) network output on the frame's colour image, depth (H, W) metres, label (H, W) class ids,
    K (3, 3), objects: items with ``class_id`` and ``T_cam_obj`` (4, 4). Returns {class_id: ((P, 3), (P, D))}.
    """
    out = {}
    for o in objects:
        inst = (label == o.class_id).astype(np.int32)
        p, f = views_to_point_features(depth, inst, desc, K, np.asarray(o.T_cam_obj, np.float64))
        if len(p):
            out[o.class_id] = (p, f)
    return out
