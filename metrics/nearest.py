"""Exact nearest-neighbour distances from query points to one model's points: a grid of candidate lists near
the surface, a KD-tree elsewhere.

:class:`PointGrid` covers the model with cubic cells. Each cell whose centre ``c`` lies within ``REACH`` of the
model gets the list of model points that can be the nearest point of *any* position inside it: every position
``x`` of the cell is within ``U = |c - p*| + half diagonal`` of the centre's nearest point ``p*``, so the nearest
point of ``x`` lies within ``U`` of the cell box; the list holds exactly the points whose distance to the box is
at most ``U`` (some ten to thirty points on the YCB-Video models). A query in such a cell scans its list; any
other query (farther from the model) goes to the KD-tree.

Both paths return ``sqrt((qx - px)^2 + (qy - py)^2 + (qz - pz)^2)`` (summed in that order) of the nearest point,
bit for bit what pykdtree returns: the result is exact, not an approximation. The kernels are compiled by numba
(cached on disk after the first use) and release the GIL, so callers can query from several threads at once.
"""
from __future__ import annotations

import numpy as np
from pykdtree.kdtree import KDTree

CELL_SPACINGS = 2.0
"""Cell edge in units of the model's median nearest-neighbour spacing."""

REACH = 0.01
"""Metres: cells whose centre is within this distance of the model get candidate lists."""

MAX_CELLS_PER_AXIS = 256
"""Upper limit on the grid's cells along each axis (coarser cells for widely spread points)."""

BOUND_MARGIN = 1e-9
"""Metres added to each cell's bound, against rounding in the query's cell index (the lists only grow)."""


class PointGrid:
    """Exact nearest-neighbour index on points ``(P, 3)`` float64 (metres), built once per model; read-only after
    construction, so one instance may be queried from several threads."""

    def __init__(self, pts: np.ndarray, cell: float | None = None, reach: float | None = None):
        from scipy.ndimage import binary_dilation

        pts = np.ascontiguousarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError(f"pts must be a non-empty finite (P, 3) array, got shape {pts.shape}")
        self.data = pts
        self._tree = KDTree(pts)
        self.reach = float(REACH if reach is None else reach)
        extent = float((pts.max(axis=0) - pts.min(axis=0)).max())
        if cell is None:
            cell = max(CELL_SPACINGS * _median_spacing(pts, self._tree), (extent + 2 * self.reach) / MAX_CELLS_PER_AXIS)
        self.cell = float(cell)
        pad = self.reach + 2 * self.cell
        self.origin = pts.min(axis=0) - pad
        self.dims = np.floor((pts.max(axis=0) + pad - self.origin) / self.cell).astype(np.int64) + 1
        cells = np.floor((pts - self.origin) / self.cell).astype(np.int64)
        flat = (cells[:, 0] * self.dims[1] + cells[:, 1]) * self.dims[2] + cells[:, 2]
        n_cells = int(np.prod(self.dims))
        occupied = np.zeros(n_cells, bool)
        occupied[flat] = True
        # Cells near the model: dilate the occupied cells, then keep those whose centre is within reach.
        occupied = occupied.reshape(tuple(self.dims))
        steps = int(np.ceil(self.reach / self.cell)) + 1
        near = np.flatnonzero(binary_dilation(occupied, structure=np.ones((3, 3, 3), bool), iterations=steps))
        idx = np.stack(np.unravel_index(near, tuple(self.dims)), axis=1)
        centre_dist, _ = self._tree.query(self.origin + (idx + 0.5) * self.cell, k=1)
        keep = centre_dist <= self.reach
        near, centre_dist = near[keep].astype(np.int64), centre_dist[keep]
        bound = np.full(n_cells, -1.0)               # -1: no list, the KD-tree answers
        bound[near] = centre_dist + 0.5 * np.sqrt(3.0) * self.cell + BOUND_MARGIN
        reach_cells = int(np.ceil(bound.max(initial=0.0) / self.cell)) + 1
        k = _kernels()
        self._cand_start = np.zeros(n_cells + 1, dtype=np.int64)
        k.scatter_candidates(pts, self.origin, self.cell, self.dims, bound, reach_cells, self._cand_start, False,
                             np.zeros((0, 3)))
        np.cumsum(self._cand_start, out=self._cand_start)
        self._cand_points = np.empty((int(self._cand_start[-1]), 3))
        cursor = self._cand_start[:-1].copy()
        k.scatter_candidates(pts, self.origin, self.cell, self.dims, bound, reach_cells, cursor, True,
                             self._cand_points)

    def nearest_distance(self, query: np.ndarray) -> np.ndarray:
        """Distance (metres) from each query point ``(Q, 3)`` to its nearest point, shape ``(Q,)``."""
        query = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(query))
        _kernels().scan(query, self.origin, self.cell, self.dims, self._cand_start, self._cand_points, out)
        far = np.flatnonzero(np.isnan(out))
        if len(far):
            out[far], _ = self._tree.query(query[far], k=1)
        return out


def _median_spacing(pts: np.ndarray, tree: KDTree) -> float:
    """Median distance from a point to its nearest other point (metres; 1 mm for a single or repeated point)."""
    if len(pts) >= 2:
        dist, _ = tree.query(pts, k=2)
        spacing = float(np.median(dist[:, 1]))
        if spacing > 0:
            return spacing
    return 1e-3


def _kernels():
    """The compiled kernels (numba; compiled on first use, then cached on disk beside the module)."""
    from metrics import _nearest_kernels

    return _nearest_kernels
