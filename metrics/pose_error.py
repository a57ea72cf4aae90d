"""Pose errors of the YCB_Video_toolbox: ADD, ADD-S, rotation and translation error.

All functions are batch-first: ``pts`` is ``(P, 3)`` model points in metres (object frame), rotations are
``(..., 3, 3)``, translations ``(..., 3)`` metres (object-to-camera, ``X_cam = R @ X_obj + t``), and the result
has the batch shape ``(...)``. An estimate whose rotation or translation is not finite scores ``inf`` (a miss).
"""

from __future__ import annotations

import threading

import numpy as np
from pykdtree.kdtree import KDTree

from metrics.nearest import PointGrid

CHUNK_POINTS = 1 << 20
"""Points transformed at once (instances x model points); bounds temporary memory to a few tens of MB."""

GRID_MIN_QUERIES = 200_000
"""Query points from which :class:`ModelTree` builds its grid (its build costs about as much as this many
KD-tree queries; ``bench run`` scores one instance at a time and never builds it)."""

ORTHOGONALITY_TOLERANCE = 1e-9
"""``max |R^T R - I|`` above which an estimated rotation is not treated as an isometry by :func:`adds`."""


class ModelTree:
    """Nearest-neighbour index on one model's points ``(P, 3)`` (object frame, metres), built once per model.

    Small queries go to a KD-tree (pykdtree, built at once); from ``GRID_MIN_QUERIES`` query points on, a
    :class:`metrics.nearest.PointGrid` is built (once, then used for every query) and answers several times
    faster. Both give the same distances bit for bit. Queries are issued in a KD-tree's leaf order so that
    consecutive queries touch the same cells (same result). Safe to share between threads.
    """

    def __init__(self, pts: np.ndarray, query_order: np.ndarray | None = None, grid: PointGrid | None = None):
        self.data = _check_points(pts)
        self.n = len(self.data)
        self._tree = KDTree(self.data)
        self._grid = grid
        self._lock = threading.Lock()
        # A spatially coherent order of the model points (leaf order of a scipy KD-tree); the ADD-S mean over
        # points does not depend on it.
        if query_order is None:
            from scipy.spatial import cKDTree  # only here: importing scipy.spatial costs a few tenths of a second

            query_order = cKDTree(self.data).indices
        self.query_order = np.asarray(query_order, dtype=np.int64)
        self.restore_order = np.argsort(self.query_order)
        if len(self.query_order) != self.n or not np.array_equal(
            self.query_order[self.restore_order], np.arange(self.n)
        ):
            raise ValueError("query_order must be a permutation of the point indices")

    @property
    def has_grid(self) -> bool:
        """Whether the grid is built (then every query uses it)."""
        return self._grid is not None

    def build_grid(self) -> PointGrid:
        """The grid of this model (built now unless it exists), so that every later query uses it."""
        with self._lock:
            if self._grid is None:
                self._grid = PointGrid(self.data)
        return self._grid

    def state(self) -> dict[str, np.ndarray]:
        """What :meth:`from_state` needs to restore this index without building it again: ``query_order`` and,
        once built, the grid's arrays (``grid_<name>``, :meth:`PointGrid.state`)."""
        out = {"query_order": self.query_order}
        if self._grid is not None:
            out.update({f"grid_{k}": v for k, v in self._grid.state().items()})
        return out

    @classmethod
    def from_state(cls, pts: np.ndarray, state: dict) -> "ModelTree":
        """The index of :meth:`state` on ``pts`` (the points it was built on): same answers, bit for bit."""
        grid = None
        if "grid_cand" in state:
            grid = PointGrid.from_state(pts, {k: state[f"grid_{k}"] for k in PointGrid.STATE_FIELDS})
        return cls(pts, query_order=state["query_order"], grid=grid)

    def nearest_distance(self, query: np.ndarray) -> np.ndarray:
        """Distance (metres) from each query point ``(Q, 3)`` to its nearest model point, shape ``(Q,)``."""
        query = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
        if self._grid is None and len(query) >= GRID_MIN_QUERIES:
            self.build_grid()
        if self._grid is None:
            dist, _ = self._tree.query(query, k=1)
            return dist
        return self._grid.nearest_distance(query)


def model_tree(pts: np.ndarray) -> ModelTree:
    """Nearest-neighbour index on model points ``(P, 3)``; build once per model and pass as ``tree=`` to
    :func:`adds`."""
    return ModelTree(pts)


def add(pts: np.ndarray, R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """ADD: mean over model points of ``|(R_est p + t_est) - (R_gt p + t_gt)|``, metres, shape ``(...)``."""
    pts = _check_points(pts)
    R_est, t_est, R_gt, t_gt, batch = _broadcast_poses(R_est, t_est, R_gt, t_gt)
    dR = R_est - R_gt  # (N, 3, 3)
    dt = t_est - t_gt  # (N, 3)
    out = np.full(len(dR), np.inf)
    ok = _finite_estimates(R_est, t_est)
    for sl in _chunks(len(dR), len(pts)):
        m = ok[sl]
        diff = pts @ dR[sl][m].transpose(0, 2, 1)
        diff += dt[sl][m][:, None, :]  # in place: the same sums, one buffer less
        out[np.flatnonzero(m) + sl.start] = np.sqrt(np.einsum("npi,npi->np", diff, diff)).mean(axis=-1)
    return out.reshape(batch)


def adds(
    pts: np.ndarray,
    R_est: np.ndarray,
    t_est: np.ndarray,
    R_gt: np.ndarray,
    t_gt: np.ndarray,
    tree: ModelTree | None = None,
) -> np.ndarray:
    """ADD-S: mean over GT-posed points of the distance to the nearest estimate-posed point, metres, ``(...)``.

    Computed in the estimate's model frame: each GT-posed point ``R_gt p + t_gt`` is mapped by the inverse
    estimate, ``R_est^T (R_gt p + t_gt - t_est)``, and looked up in one KD-tree on the model points (rigid
    motions preserve distances, so this equals the toolbox's tree on the estimate-posed points). Pass
    ``tree=model_tree(pts)`` to reuse the tree across calls; it must be built on the same ``pts``.
    An ``R_est`` that is not orthogonal (``ORTHOGONALITY_TOLERANCE``) is scored the toolbox's way instead.
    """
    pts = _check_points(pts)
    if tree is None:
        tree = ModelTree(pts)
    elif tree.n != len(pts) or not np.array_equal(tree.data, pts):
        raise ValueError("tree was not built on these pts: build it with model_tree(pts)")
    R_est, t_est, R_gt, t_gt, batch = _broadcast_poses(R_est, t_est, R_gt, t_gt)
    ok = _finite_estimates(R_est, t_est)
    gram = np.einsum("nji,njk->nik", np.where(ok[:, None, None], R_est, 0.0), R_est)
    isometry = np.abs(gram - np.eye(3)).max(axis=(-2, -1)) <= ORTHOGONALITY_TOLERANCE
    not_isometry = ok & ~isometry
    ok &= isometry
    R_rel = np.einsum("nji,njk->nik", R_est, R_gt)  # R_est^T R_gt
    t_rel = np.einsum("nji,nj->ni", R_est, t_gt - t_est)  # R_est^T (t_gt - t_est)
    out = np.full(len(R_rel), np.inf)
    ordered = pts[tree.query_order]
    for sl in _chunks(len(R_rel), len(pts)):
        idx = np.flatnonzero(ok[sl]) + sl.start
        if len(idx) == 0:
            continue
        query = ordered @ R_rel[idx].transpose(0, 2, 1)
        query += t_rel[idx][:, None, :]
        dist = tree.nearest_distance(query.reshape(-1, 3)).reshape(len(idx), len(pts))
        # Back to the file's point order before averaging, so the sum is rounded exactly like the toolbox's.
        out[idx] = dist[:, tree.restore_order].mean(axis=-1)
    for n in np.flatnonzero(not_isometry):
        out[n] = adds_naive(pts, R_est[n], t_est[n], R_gt[n], t_gt[n])
    return out.reshape(batch)


def adds_naive(pts: np.ndarray, R_est: np.ndarray, t_est: np.ndarray, R_gt: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """Reference ADD-S as the toolbox computes it: one KD-tree per instance on the estimate-posed points.

    Same shapes and result as :func:`adds`; slow, kept for tests and benchmarks.
    """
    pts = _check_points(pts)
    R_est, t_est, R_gt, t_gt, batch = _broadcast_poses(R_est, t_est, R_gt, t_gt)
    ok = _finite_estimates(R_est, t_est)
    out = np.full(len(R_est), np.inf)
    from scipy.spatial import cKDTree

    for n in np.flatnonzero(ok):
        est_posed = pts @ R_est[n].T + t_est[n]
        gt_posed = pts @ R_gt[n].T + t_gt[n]
        dist, _ = cKDTree(est_posed).query(gt_posed, k=1, workers=1)
        out[n] = dist.mean()
    return out.reshape(batch)


def rotation_error_deg(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """Geodesic angle ``acos(clamp((trace(R_est R_gt^T) - 1) / 2, -1, 1))`` in degrees, shape ``(...)``."""
    R_est = np.asarray(R_est, dtype=np.float64)
    R_gt = np.asarray(R_gt, dtype=np.float64)
    if R_est.shape[-2:] != (3, 3) or R_gt.shape[-2:] != (3, 3):
        raise ValueError(f"rotations must be (..., 3, 3), got {R_est.shape} and {R_gt.shape}")
    trace = np.einsum("...ij,...ij->...", R_est, R_gt)  # trace(R_est R_gt^T)
    return np.degrees(np.arccos(np.clip((trace - 1.0) / 2.0, -1.0, 1.0)))


def translation_error(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """Euclidean distance ``|t_est - t_gt|`` in metres, shape ``(...)``."""
    t_est = np.asarray(t_est, dtype=np.float64)
    t_gt = np.asarray(t_gt, dtype=np.float64)
    if t_est.shape[-1:] != (3,) or t_gt.shape[-1:] != (3,):
        raise ValueError(f"translations must be (..., 3), got {t_est.shape} and {t_gt.shape}")
    return np.linalg.norm(t_est - t_gt, axis=-1)


def _check_points(pts: np.ndarray) -> np.ndarray:
    pts = np.asarray(pts, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0:
        raise ValueError(f"pts must be a non-empty (P, 3) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError("pts contains non-finite values")
    return pts


def _broadcast_poses(R_est, t_est, R_gt, t_gt):
    """Broadcast the four pose arrays to one batch shape and flatten it: (N,3,3), (N,3), (N,3,3), (N,3), batch."""
    R_est, t_est, R_gt, t_gt = (np.asarray(a, dtype=np.float64) for a in (R_est, t_est, R_gt, t_gt))
    for name, a, tail in (
        ("R_est", R_est, (3, 3)),
        ("R_gt", R_gt, (3, 3)),
        ("t_est", t_est, (3,)),
        ("t_gt", t_gt, (3,)),
    ):
        if a.shape[a.ndim - len(tail) :] != tail:
            raise ValueError(f"{name} must have shape (..., {', '.join(map(str, tail))}), got {a.shape}")
    batch = np.broadcast_shapes(R_est.shape[:-2], R_gt.shape[:-2], t_est.shape[:-1], t_gt.shape[:-1])
    R_est = np.broadcast_to(R_est, batch + (3, 3)).reshape(-1, 3, 3)
    R_gt = np.broadcast_to(R_gt, batch + (3, 3)).reshape(-1, 3, 3)
    t_est = np.broadcast_to(t_est, batch + (3,)).reshape(-1, 3)
    t_gt = np.broadcast_to(t_gt, batch + (3,)).reshape(-1, 3)
    return R_est, t_est, R_gt, t_gt, batch


def _finite_estimates(R_est: np.ndarray, t_est: np.ndarray) -> np.ndarray:
    return np.isfinite(R_est).all(axis=(-2, -1)) & np.isfinite(t_est).all(axis=-1)


def _chunks(n_instances: int, n_points: int):
    step = max(1, CHUNK_POINTS // n_points)
    for start in range(0, n_instances, step):
        yield slice(start, min(start + step, n_instances))
