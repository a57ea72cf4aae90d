"""Writing files in the YCB-Video layout (meta.mat), the inverse of :mod:`bench.datasets.ycbv`."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def write_meta_mat(
    path: str | Path, class_ids, T_cam_obj: np.ndarray, K: np.ndarray, factor_depth: float = 10000.0
) -> Path:
    """Write ``path`` (``.../FFFFFF-meta.mat``) with ``cls_indexes`` (N, 1) uint8, ``poses`` (3, 4, N) float64
    (metres), ``intrinsic_matrix`` (3, 3) and ``factor_depth`` (1, 1), as the real dataset stores them."""
    import scipy.io

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    T = np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4)
    ids = np.asarray(class_ids, dtype=np.uint8).reshape(-1, 1)
    poses = np.ascontiguousarray(np.moveaxis(T[:, :3, :], 0, 2))  # (3, 4, N)
    scipy.io.savemat(
        str(path),
        {
            "cls_indexes": ids,
            "poses": poses,
            "intrinsic_matrix": np.asarray(K, dtype=np.float64),
            "factor_depth": np.array([[factor_depth]]),
        },
    )
    return path
