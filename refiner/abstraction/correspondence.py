"""Pixel correspondences between two views of the same objects, from poses and depth (or G-buffers).

Instance maps use the renderer's convention: 0 = background, i + 1 = object i; ``T_cam_obj[i]`` is object i's
pose in that frame (the same object order in both frames). Pixels are (x, y) integer coordinates (OpenCV).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Correspondences:
    uv_a: np.ndarray  # (M, 2) int64 pixels in A
    uv_b: np.ndarray  # (M, 2) int64 pixels in B
    object_index: np.ndarray  # (M,) int64 object i (0-based) of each match

    def __len__(self) -> int:
        return int(self.uv_a.shape[0])


def backproject(uv: np.ndarray, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """uv (M, 2) pixels, depth (M,) metres -> (M, 3) camera-frame points."""
    x = (uv[:, 0] - K[0, 2]) / K[0, 0]
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    return np.stack([x * depth, y * depth, depth], axis=1)


def project(points_cam: np.ndarray, K: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3) camera-frame points -> ((M, 2) float pixels, (M,) depth z)."""
    z = points_cam[:, 2]
    safe = np.where(np.abs(z) > 1e-9, z, 1e-9)
    u = K[0, 0] * points_cam[:, 0] / safe + K[0, 2]
    v = K[1, 1] * points_cam[:, 1] / safe + K[1, 2]
    return np.stack([u, v], axis=1), z


def sample_object_pixels(inst: np.ndarray, valid: np.ndarray, num: int, rng: np.random.Generator) -> np.ndarray:
    """Up to ``num`` distinct random pixels (M, 2) (x, y) with inst > 0 and ``valid`` (H, W) bool."""
    ys, xs = np.nonzero((inst > 0) & valid)
    if ys.size == 0:
        return np.zeros((0, 2), np.int64)
    pick = rng.choice(ys.size, size=min(num, ys.size), replace=False)
    return np.stack([xs[pick], ys[pick]], axis=1).astype(np.int64)


def find_correspondences(
    inst_a: np.ndarray,
    T_a: np.ndarray,
    K_a: np.ndarray,
    inst_b: np.ndarray,
    T_b: np.ndarray,
    K_b: np.ndarray,
    rng: np.random.Generator,
    num_samples: int = 1000,
    depth_a: np.ndarray | None = None,
    xyz_obj_a: np.ndarray | None = None,
    depth_b: np.ndarray | None = None,
    depth_tolerance: float = 0.01,
) -> Correspondences:
    """Matches A -> B: sample pixels in A's object masks, object coordinates from A's depth
    (``depth_a`` (H, W) metres, 0 = none) or A's G-buffer (``xyz_obj_a`` (H, W, 3)), transform with B's pose of
    the same object, project with ``K_b`` and keep those that land in B on the same instance and, if
    ``depth_b`` is given, pass the depth test (|z - depth_b| < ``depth_tolerance`` metres).

    T_a, T_b: (N, 4, 4) object-to-camera poses; inst_a, inst_b (H, W) int.
    """
    if (depth_a is None) == (xyz_obj_a is None):
        raise ValueError("give exactly one of depth_a or xyz_obj_a")
    valid = depth_a > 0 if depth_a is not None else np.ones(inst_a.shape, bool)
    uv_a = sample_object_pixels(inst_a, valid, num_samples, rng)
    obj = inst_a[uv_a[:, 1], uv_a[:, 0]].astype(np.int64) - 1
    in_range = obj < len(T_a)
    uv_a, obj = uv_a[in_range], obj[in_range]
    if xyz_obj_a is not None:
        p_obj = xyz_obj_a[uv_a[:, 1], uv_a[:, 0]].astype(np.float64)
    else:
        assert depth_a is not None  # one of the two, checked above
        p_cam = backproject(uv_a.astype(np.float64), depth_a[uv_a[:, 1], uv_a[:, 0]].astype(np.float64), K_a)
        T_obj_cam = np.linalg.inv(T_a[obj])  # (M, 4, 4)
        p_obj = np.einsum("mij,mj->mi", T_obj_cam[:, :3, :3], p_cam) + T_obj_cam[:, :3, 3]
    p_cam_b = np.einsum("mij,mj->mi", T_b[obj, :3, :3], p_obj) + T_b[obj, :3, 3]
    uv_bf, z_b = project(p_cam_b, K_b)
    uv_b = np.rint(uv_bf).astype(np.int64)
    h, w = inst_b.shape
    keep = (z_b > 0) & (uv_b[:, 0] >= 0) & (uv_b[:, 0] < w) & (uv_b[:, 1] >= 0) & (uv_b[:, 1] < h)
    uv_a, uv_b, obj, z_b = uv_a[keep], uv_b[keep], obj[keep], z_b[keep]
    keep = inst_b[uv_b[:, 1], uv_b[:, 0]] == obj + 1
    if depth_b is not None:
        keep &= np.abs(depth_b[uv_b[:, 1], uv_b[:, 0]] - z_b) < depth_tolerance
    return Correspondences(uv_a[keep], uv_b[keep], obj[keep])


def labels_to_instances(label: np.ndarray, class_ids: list[int]) -> np.ndarray:
    """Class-id label image (H, W) -> instance map (0 = background, i + 1 = ``class_ids[i]``)."""
    inst = np.zeros(label.shape, np.int32)
    for i, c in enumerate(class_ids):
        inst[label == c] = i + 1
    return inst
