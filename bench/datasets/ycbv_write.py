"""Writing files in the YCB-Video layout (meta.mat), the inverse of :mod:`bench.datasets.ycbv`."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def meta_fields(
    class_ids, T_cam_obj: np.ndarray, K: np.ndarray, factor_depth: float = 10000.0, center: np.ndarray | None = None
) -> dict[str, np.ndarray]:
    """The variables of a ``-meta.mat`` file, as the real dataset stores them (the one home of that layout).

    Args:
        class_ids: (N,) 1-based class ids.
        T_cam_obj: (N, 4, 4) object-to-camera poses, metres.
        K: (3, 3) intrinsics, pixels.
        factor_depth: depth PNG units per metre.
        center: optional (N, 2) projected object origins, pixels.
    Returns:
        ``cls_indexes`` (N, 1) uint8, ``poses`` (3, 4, N) float64, ``intrinsic_matrix`` (3, 3),
        ``factor_depth`` (1, 1) and, when given, ``center`` (N, 2), in this order.
    """
    T = np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4)
    fields = {
        "cls_indexes": np.asarray(class_ids, dtype=np.uint8).reshape(-1, 1),
        "poses": np.ascontiguousarray(np.moveaxis(T[:, :3, :], 0, 2)),  # (3, 4, N)
        "intrinsic_matrix": np.asarray(K, dtype=np.float64),
        "factor_depth": np.array([[factor_depth]]),
    }
    if center is not None:
        fields["center"] = center
    return fields


def write_meta_mat(
    path: str | Path,
    class_ids,
    T_cam_obj: np.ndarray,
    K: np.ndarray,
    factor_depth: float = 10000.0,
    writer=None,
    center: np.ndarray | None = None,
):
    """Write ``path`` (``.../FFFFFF-meta.mat``) with :func:`meta_fields`.

    Args:
        path: the file; its folder is created.
        class_ids, T_cam_obj, K, factor_depth, center: as :func:`meta_fields`.
        writer: optional ``writer(path, fields) -> result`` (the synthetic generator's deterministic
            :func:`bench.synth.writer.write_mat`); default ``scipy.io.savemat``.
    Returns:
        ``path``, or what ``writer`` returned (the generator: the file's SHA-256).
    """
    path = Path(path)
    fields = meta_fields(class_ids, T_cam_obj, K, factor_depth, center)
    if writer is not None:
        return writer(path, fields)
    import scipy.io

    path.parent.mkdir(parents=True, exist_ok=True)
    scipy.io.savemat(str(path), fields)
    return path
