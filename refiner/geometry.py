"""Pose parametrisation shared by the whole project (one module owns it).

Conventions: rotations are 3x3 matrices, translations in metres, poses ``T_cam_obj`` are 4x4
object-to-camera (``X_cam = R @ X_obj + t``), quaternions are ``(w, x, y, z)`` as PoseCNN writes them.
All functions accept a single pose or a leading batch dimension (``(..., 3, 3)``, ``(..., 4)``).
"""

from __future__ import annotations

import numpy as np

QUAT_NORM_TOLERANCE = 1e-2
"""A non-zero quaternion whose norm differs from 1 by more than this is rejected as corrupt."""


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Unit quaternion(s) ``(..., 4)`` as (w, x, y, z) -> rotation matrices ``(..., 3, 3)``.

    The quaternion is normalised first; callers that must reject bad norms use :func:`check_quat`.
    """
    q = np.asarray(q, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    R = np.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )
    return R.reshape(q.shape[:-1] + (3, 3))


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrices ``(..., 3, 3)`` -> unit quaternions ``(..., 4)`` (w, x, y, z) with w >= 0."""
    R = np.asarray(R, dtype=np.float64)
    batch = R.shape[:-2]
    R = R.reshape(-1, 3, 3)
    # Build the symmetric 4x4 matrix whose top eigenvector is the quaternion (robust for all angles).
    m = R
    K = np.empty((R.shape[0], 4, 4))
    K[:, 0, 0] = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    K[:, 1, 1] = m[:, 0, 0] - m[:, 1, 1] - m[:, 2, 2]
    K[:, 2, 2] = -m[:, 0, 0] + m[:, 1, 1] - m[:, 2, 2]
    K[:, 3, 3] = -m[:, 0, 0] - m[:, 1, 1] + m[:, 2, 2]
    K[:, 0, 1] = K[:, 1, 0] = m[:, 2, 1] - m[:, 1, 2]
    K[:, 0, 2] = K[:, 2, 0] = m[:, 0, 2] - m[:, 2, 0]
    K[:, 0, 3] = K[:, 3, 0] = m[:, 1, 0] - m[:, 0, 1]
    K[:, 1, 2] = K[:, 2, 1] = m[:, 1, 0] + m[:, 0, 1]
    K[:, 1, 3] = K[:, 3, 1] = m[:, 0, 2] + m[:, 2, 0]
    K[:, 2, 3] = K[:, 3, 2] = m[:, 2, 1] + m[:, 1, 2]
    _, vecs = np.linalg.eigh(K / 3.0)
    q = vecs[:, :, -1]
    q = q * np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(batch + (4,))


def check_quat(q: np.ndarray, tol: float = QUAT_NORM_TOLERANCE) -> np.ndarray:
    """Return a boolean mask ``(...)`` of quaternions that are finite and of norm within ``tol`` of 1."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1)
    return np.isfinite(q).all(axis=-1) & (np.abs(n - 1.0) <= tol)


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Rotation ``(..., 3, 3)`` and translation ``(..., 3)`` in metres -> homogeneous poses ``(..., 4, 4)``."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def invert_T(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms ``(..., 4, 4)``."""
    T = np.asarray(T, dtype=np.float64)
    R = T[..., :3, :3]
    t = T[..., :3, 3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, t))


def axis_angle_to_rot(axis: np.ndarray, angle_rad: np.ndarray | float) -> np.ndarray:
    """Rodrigues: rotation by ``angle_rad`` (radians, ``(...)``) about unit ``axis`` ``(..., 3)``."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    a = np.asarray(angle_rad, dtype=np.float64)[..., None, None]
    Kx = skew(axis)
    eye = np.broadcast_to(np.eye(3), Kx.shape)
    return eye + np.sin(a) * Kx + (1 - np.cos(a)) * (Kx @ Kx)


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices ``(..., 3, 3)`` of vectors ``(..., 3)``: ``skew(v) @ w == cross(v, w)``."""
    v = np.asarray(v, dtype=np.float64)
    x, y, z = np.moveaxis(v, -1, 0)
    o = np.zeros_like(x)
    return np.stack([o, -z, y, z, o, -x, -y, x, o], axis=-1).reshape(v.shape[:-1] + (3, 3))


def rotation_angle_rad(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (radians) between rotations: ``acos(clamp((tr(R_a R_bᵀ) - 1) / 2))``."""
    tr = np.einsum("...ij,...ij->...", R_a, R_b)  # trace(R_a @ R_b.T)
    return np.arccos(np.clip((tr - 1.0) / 2.0, -1.0, 1.0))


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (Frobenius) to ``R`` ``(..., 3, 3)`` via SVD, with a det = +1 guard."""
    U, _, Vt = np.linalg.svd(np.asarray(R, dtype=np.float64))
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    S = np.zeros(U.shape)
    S[..., 0, 0] = 1.0
    S[..., 1, 1] = 1.0
    S[..., 2, 2] = d
    return U @ S @ Vt


def is_rotation(R: np.ndarray, tol: float = 1e-3) -> np.ndarray:
    """Mask ``(...)`` of matrices that are finite, orthonormal within ``tol`` and have det +1."""
    R = np.asarray(R, dtype=np.float64)
    finite = np.isfinite(R).all(axis=(-1, -2))
    Rs = np.where(finite[..., None, None], R, np.eye(3))
    err = np.abs(Rs @ np.swapaxes(Rs, -1, -2) - np.eye(3)).max(axis=(-1, -2))
    return finite & (err <= tol) & (np.linalg.det(Rs) > 0)


def random_rotation(rng: np.random.Generator, size: int | None = None) -> np.ndarray:
    """Uniformly random rotation(s) (Haar measure) from a seeded generator."""
    n = 1 if size is None else size
    q = rng.normal(size=(n, 4))
    R = quat_to_rot(q)
    return R[0] if size is None else R


def perturb_pose(T: np.ndarray, rng: np.random.Generator, max_angle_rad: float, max_trans_m: float) -> np.ndarray:
    """Perturb a pose ``(4, 4)``: rotation about a uniformly random axis (object centre fixed, camera frame)
    by an angle uniform in ±``max_angle_rad``, translation uniform in ±``max_trans_m`` per axis (metres)."""
    axis = rng.normal(size=3)
    angle = rng.uniform(-max_angle_rad, max_angle_rad)
    dt = rng.uniform(-max_trans_m, max_trans_m, size=3)
    out = np.array(T, dtype=np.float64, copy=True)
    out[:3, :3] = axis_angle_to_rot(axis, angle) @ out[:3, :3]
    out[:3, 3] = out[:3, 3] + dt
    return out


def scale_intrinsics(K: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """Intrinsics (3, 3) of an image resized by factors (sx, sy) (``sy`` defaults to ``sx``), OpenCV pixel
    centres: ``u' = sx (u + 0.5) - 0.5``, so focal lengths scale by (sx, sy) and the principal point too."""
    sy = sx if sy is None else sy
    K2 = np.array(K, dtype=np.float64)
    K2[0] *= sx
    K2[1] *= sy
    K2[0, 2] = sx * (K[0][2] + 0.5) - 0.5
    K2[1, 2] = sy * (K[1][2] + 0.5) - 0.5
    return K2


def basis_with_z(z: np.ndarray, preferred_axis: int) -> np.ndarray:
    """Rotation (3, 3) whose third column is the unit vector along ``z`` (3,): x = helper × z normalised,
    y = z × x, with helper the unit axis ``preferred_axis`` (0, 1, 2) unless ``z`` is within ~26° of it
    (|z[axis]| ≥ 0.9), then the x axis (the y axis when the preferred one is x)."""
    z = np.asarray(z, dtype=np.float64)
    z = z / np.linalg.norm(z)
    helper = np.eye(3)[preferred_axis] if abs(z[preferred_axis]) < 0.9 else np.eye(3)[1 if preferred_axis == 0 else 0]
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    return np.stack([x, np.cross(z, x), z], axis=1)
