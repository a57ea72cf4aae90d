"""Exact nearest-neighbour distances from query points to one model's points: a grid of candidate lists near
the surface, a KD-tree elsewhere.

:class:`PointGrid` covers the model with cubic cells. Each cell whose centre ``c`` lies within ``REACH`` of the
model gets the list of model points that can be the nearest point of *any* position inside it: every position
``x`` of the cell is within ``U = |c - p*| + half diagonal`` of the centre's nearest point ``p*``, so the nearest
point of ``x`` lies within ``U`` of the cell box; the list holds exactly the points whose distance to the box is
at most ``U``, sorted by a lower bound of their distance from any position of the cell. A query in such a cell
scans its list until that bound exceeds the best distance found; any other query (farther from the model) goes
to a :class:`BoxTree`, a KD-tree of bounding boxes whose search starts from the previous far query's nearest
point (the queries of an ADD-S instance come in a spatially coherent order; about 2.4x faster than pykdtree on
the far 9 % of the PoseCNN+ICP evaluation's queries).

Both paths return ``sqrt((qx - px)^2 + (qy - py)^2 + (qz - pz)^2)`` (summed in that order) of the nearest point,
bit for bit what pykdtree returns: the result is exact, not an approximation (a non-finite query gives ``inf``).
The kernels are compiled by numba
(cached on disk after the first use) and release the GIL, so callers can query from several threads at once.
"""

from __future__ import annotations

import numpy as np
from pykdtree.kdtree import KDTree

CELL_SPACINGS = 3.0
"""Cell edge in units of the model's median nearest-neighbour spacing (fastest build + query of the settings
tried on the PoseCNN+ICP YCB-Video evaluation, with REACH)."""

REACH = 0.01
"""Metres: cells whose centre is within this distance of the model get candidate lists."""

MAX_CELLS_PER_AXIS = 256
"""Upper limit on the grid's cells along each axis (coarser cells for widely spread points)."""

BOUND_MARGIN = 1e-9
"""Metres added to each cell's bound, against rounding in the query's cell index (the lists only grow)."""

TREE_LEAF = 32
"""Most points in a :class:`BoxTree` leaf (about 20 for 2620 points; of 4-64, 16-32 were fastest on the far
queries)."""


class BoxTree:
    """Exact nearest-neighbour search on points ``(P, 3)`` float64 (metres) for queries far from them: a
    balanced KD-tree (median splits on the longest axis) with each node's bounding box; built in about a
    millisecond for 2620 points, read-only after construction (thread-safe)."""

    def __init__(self, pts: np.ndarray):
        pts = np.array(pts, dtype=np.float64, order="C")  # a writable copy: one kernel type for every caller
        depth = max(0, int(np.ceil(np.log2(len(pts) / TREE_LEAF)))) if len(pts) > TREE_LEAF else 0
        n_nodes = 2 ** (depth + 1) - 1
        self._perm: np.ndarray = np.arange(len(pts), dtype=np.int64)
        self._lo, self._hi = np.empty((n_nodes, 3)), np.empty((n_nodes, 3))
        self._seg = np.empty((n_nodes, 2), dtype=np.int64)
        _kernels().build_tree(pts, self._perm, self._lo, self._hi, self._seg)
        self._pts = np.ascontiguousarray(pts[self._perm])  # leaves contiguous

    STATE_FIELDS = ("perm", "lo", "hi", "seg")
    """The arrays :meth:`state` returns and :meth:`from_state` takes: the point order (P,) int64, the nodes'
    boxes (N, 3) and point ranges (N, 2) int64."""

    def state(self) -> dict[str, np.ndarray]:
        """The built tree as arrays (:data:`STATE_FIELDS`)."""
        return {"perm": self._perm, "lo": self._lo, "hi": self._hi, "seg": self._seg}

    @classmethod
    def from_state(cls, pts: np.ndarray, state: dict) -> "BoxTree":
        """The tree of :meth:`state` on ``pts`` (the points it was built on) without building it (no numba);
        ``ValueError`` when the arrays do not fit together."""
        tree = cls.__new__(cls)
        n = len(pts)
        tree._perm = np.ascontiguousarray(state["perm"], dtype=np.int64)
        tree._lo = np.ascontiguousarray(state["lo"], dtype=np.float64)
        tree._hi = np.ascontiguousarray(state["hi"], dtype=np.float64)
        tree._seg = np.ascontiguousarray(state["seg"], dtype=np.int64)
        m = len(tree._seg)
        if (
            tree._perm.shape != (n,)
            or tree._lo.shape != (m, 3)
            or tree._hi.shape != (m, 3)
            or tree._seg.shape != (m, 2)
            or m < 1
            or (m + 1) & m
            or tuple(tree._seg[0]) != (0, n)
            or tree._seg.min() < 0
            or tree._seg.max() > n
            or not np.array_equal(np.sort(tree._perm), np.arange(n))
        ):
            raise ValueError("inconsistent BoxTree state")
        tree._pts = np.ascontiguousarray(np.asarray(pts, dtype=np.float64)[tree._perm])
        return tree

    def nearest_distance_into(self, query: np.ndarray, rows: np.ndarray, out: np.ndarray) -> None:
        """``out[rows] =`` the distances (metres) from ``query[rows]`` ((Q, 3) contiguous float64; ``rows``
        int64, best in a spatially coherent order) to their nearest points."""
        _kernels().tree_nearest(query, rows, self._pts, self._lo, self._hi, self._seg, out)


class PointGrid:
    """Exact nearest-neighbour index on points ``(P, 3)`` float64 (metres), built once per model; read-only after
    construction, so one instance may be queried from several threads."""

    def __init__(self, pts: np.ndarray, cell: float | None = None, reach: float | None = None):
        pts = np.ascontiguousarray(pts, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) == 0 or not np.isfinite(pts).all():
            raise ValueError(f"pts must be a non-empty finite (P, 3) array, got shape {pts.shape}")
        self.data = pts
        self._far = BoxTree(pts)
        self.reach = float(REACH if reach is None else reach)
        extent = float((pts.max(axis=0) - pts.min(axis=0)).max())
        if cell is None:
            cell = max(CELL_SPACINGS * _median_spacing(pts), (extent + 2 * self.reach) / MAX_CELLS_PER_AXIS)
        self.cell = float(cell)
        pad = self.reach + 2 * self.cell
        self.origin = pts.min(axis=0) - pad
        self.dims = np.floor((pts.max(axis=0) + pad - self.origin) / self.cell).astype(np.int64) + 1
        n_cells = int(np.prod(self.dims))
        k = _kernels()
        # Exact centre distances of the cells near a point, then the cells within reach get lists.
        near_cells = int(np.ceil(self.reach / self.cell)) + 1
        centre_dist = np.full(n_cells, np.inf)
        k.centre_distances(pts, self.origin, self.cell, self.dims, near_cells, centre_dist)
        half_diag = 0.5 * np.sqrt(3.0) * self.cell
        bound = np.where(centre_dist <= self.reach, centre_dist + half_diag + BOUND_MARGIN, -1.0)
        list_cells = int(np.ceil((self.reach + half_diag + BOUND_MARGIN) / self.cell)) + 1
        self._start: np.ndarray = np.zeros(n_cells + 1, dtype=np.int64)
        k.scatter_candidates(
            pts,
            (self.origin, self.cell, self.dims),
            bound,
            list_cells,
            self._start,
            False,
            np.zeros((0, 4)),
            BOUND_MARGIN,
        )
        np.cumsum(self._start, out=self._start)
        self._cand: np.ndarray = np.empty((int(self._start[-1]), 4))
        k.scatter_candidates(
            pts,
            (self.origin, self.cell, self.dims),
            bound,
            list_cells,
            self._start[:-1].copy(),
            True,
            self._cand,
            BOUND_MARGIN,
        )
        k.sort_lists(self._start, self._cand)

    STATE_FIELDS = ("reach", "cell", "origin", "dims", "start", "cand") + tuple(
        f"tree_{k}" for k in BoxTree.STATE_FIELDS
    )
    """The arrays :meth:`state` returns and :meth:`from_state` takes (everything but the points)."""

    def state(self) -> dict[str, np.ndarray]:
        """The built grid as arrays (:data:`STATE_FIELDS`), e.g. to keep it in a file; :meth:`from_state` on
        the same points gives a grid that answers bit for bit like this one."""
        return {
            "reach": np.float64(self.reach),
            "cell": np.float64(self.cell),
            "origin": self.origin,
            "dims": self.dims,
            "start": self._start,
            "cand": self._cand,
            **{f"tree_{k}": v for k, v in self._far.state().items()},
        }

    @classmethod
    def from_state(cls, pts: np.ndarray, state: dict) -> "PointGrid":
        """The grid of :meth:`state` on ``pts`` (the same points it was built on), without building it again;
        ``ValueError`` when the arrays do not fit together."""
        grid = cls.__new__(cls)
        grid.data = np.ascontiguousarray(pts, dtype=np.float64)
        grid._far = BoxTree.from_state(grid.data, {k: state[f"tree_{k}"] for k in BoxTree.STATE_FIELDS})
        grid.reach, grid.cell = float(state["reach"]), float(state["cell"])
        grid.origin = np.asarray(state["origin"], dtype=np.float64)
        grid.dims = np.asarray(state["dims"], dtype=np.int64)
        grid._start = np.ascontiguousarray(state["start"], dtype=np.int64)
        grid._cand = np.ascontiguousarray(state["cand"], dtype=np.float64)
        if (
            grid.origin.shape != (3,)
            or grid.dims.shape != (3,)
            or len(grid._start) != int(np.prod(grid.dims)) + 1
            or grid._cand.shape != (int(grid._start[-1]), 4)
            or np.any(np.diff(grid._start) < 0)
        ):
            raise ValueError("inconsistent PointGrid state")
        return grid

    def nearest_distance(self, query: np.ndarray) -> np.ndarray:
        """Distance (metres) from each query point ``(Q, 3)`` to its nearest point, shape ``(Q,)``."""
        query = np.ascontiguousarray(query, dtype=np.float64).reshape(-1, 3)
        out = np.empty(len(query))
        _kernels().scan(query, self.origin, self.cell, self.dims, self._start, self._cand, out)
        far = np.flatnonzero(np.isnan(out))
        if len(far):
            self._far.nearest_distance_into(query, far, out)
        return out


def _median_spacing(pts: np.ndarray) -> float:
    """Median distance from a point to its nearest other point (metres; 1 mm for a single or repeated point)."""
    if len(pts) >= 2:
        dist, _ = KDTree(pts).query(pts, k=2)
        spacing = float(np.median(dist[:, 1]))
        if spacing > 0:
            return spacing
    return 1e-3


def load_kernels() -> None:
    """Import numba and load the query kernels (BoxTree build and search, grid scan) from its disk cache on
    tiny inputs of the real argument types (about half a second, mostly holding the GIL; a thread can do it
    while others compute)."""
    k = _kernels()
    pts = np.zeros((1, 3))
    tree = BoxTree(pts)
    out = np.empty(1)
    tree.nearest_distance_into(pts, np.zeros(1, dtype=np.int64), out)
    k.scan(pts, np.zeros(3), 1.0, np.ones(3, dtype=np.int64), np.zeros(2, dtype=np.int64), np.zeros((0, 4)), out)


def _kernels():
    """The compiled kernels (numba; compiled on first use, then cached on disk beside the module)."""
    from metrics import _nearest_kernels

    return _nearest_kernels
