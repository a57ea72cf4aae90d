"""The one scoring stage: pose errors of estimates against ground truth, and the AUC tables of a run.

``bench eval`` (an init alone) and the runner's worker (init and refined poses of a frame) both score through
:func:`score_instances`; ``bench merge`` and ``bench report`` both build their init/refined tables through
:func:`auc_tables`. Errors are in metres (ADD, ADD-S, translation) and degrees (rotation), ``inf`` for a miss;
poses are (4, 4) object-to-camera in metres, NaN everywhere for a miss.
"""

from __future__ import annotations

import hashlib
import logging
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # imported where used: loading pandas costs start-up time
    import pandas as pd

ERROR_COLUMNS = ("add", "adds", "rot_err_deg", "trans_err_m")

_MODEL_TREES: dict[tuple[str, int], object] = {}
"""One ``metrics.model_tree`` per (dataset root, class id) in this process, built on first use."""

TREE_CACHE_VERSION = b"arc6d-tree-cache-2"


def model_tree(dataset, class_id: int, grid: bool = False):
    """The cached nearest-neighbour index on ``dataset.model_points(class_id)`` (rebuilt if the points changed).

    Args:
        dataset: a :class:`bench.datasets.YCBVideo`-like object with ``root`` and ``model_points(class_id)``.
        class_id: 1-based class id.
        grid: also have the index's grid (for many queries, as a full evaluation makes): it is read from
            ``<cache>/trees/<sha256>.npz`` (``$ARC6D_CACHE`` or ``~/.cache/arc6d``; named by a hash of the
            points and the grid parameters) or built and written there; the distances are the same bit for bit
            with or without it.
    Returns:
        a ``metrics.ModelTree`` on the class's (P, 3) model points (metres).
    """
    import metrics

    pts = dataset.model_points(class_id)
    key = (str(getattr(dataset, "root", id(dataset))), int(class_id))
    tree = _MODEL_TREES.get(key)
    if tree is None or tree.n != len(pts) or not np.array_equal(tree.data, pts):
        tree = _MODEL_TREES[key] = _cached_tree(pts) if grid else metrics.model_tree(pts)
    if grid and not tree.has_grid:
        tree = _MODEL_TREES[key] = _cached_tree(pts)
    return tree


def _tree_cache_path(pts: np.ndarray) -> Path:
    from bench.atomic import default_cache_dir
    from metrics import nearest

    params = [nearest.CELL_SPACINGS, nearest.REACH, nearest.MAX_CELLS_PER_AXIS, nearest.BOUND_MARGIN]
    h = hashlib.sha256(TREE_CACHE_VERSION)
    h.update(np.asarray(params, dtype=np.float64).tobytes() + np.asarray(pts.shape, dtype=np.int64).tobytes())
    h.update(np.ascontiguousarray(pts, dtype=np.float64).tobytes())
    return default_cache_dir() / "trees" / f"{h.hexdigest()}.npz"


def _cached_tree(pts: np.ndarray):
    """A ``metrics.ModelTree`` with its grid on ``pts``: from its cache file when it reads back, else built and
    written there (an unreadable or inconsistent file is rebuilt; an unwritable folder costs only time)."""
    from bench.atomic import load_npz_cache, mark_used, save_npz_cache
    from metrics.pose_error import ModelTree

    path = _tree_cache_path(pts)
    arrays = load_npz_cache(path)
    if arrays is not None:
        try:
            tree = ModelTree.from_state(pts, _unpack_state(arrays, pts))
            mark_used(path)
            return tree
        except (ValueError, KeyError, IndexError, TypeError) as exc:
            log.warning(f"bench: rebuilding the unreadable cache entry {path} ({type(exc).__name__}: {exc})")
    tree = ModelTree(pts)
    tree.build_grid()
    save_npz_cache(path, _pack_state(tree.state(), pts))
    return tree


def _pack_state(state: dict, pts: np.ndarray) -> dict:
    """A tree state for its file: the grid's candidate rows ``(x, y, z, lb2)`` stored as the index of the model
    point they copy plus ``lb2`` (12 instead of 32 bytes a row) when every row is a point's exact bits."""
    cand = state.get("grid_cand")
    if cand is None or len(pts) >= 2**31:
        return state
    rows = np.ascontiguousarray(pts, dtype=np.float64).view(np.dtype((np.void, 24))).ravel()
    order = np.argsort(rows, kind="stable")
    xyz = np.ascontiguousarray(cand[:, :3]).view(np.dtype((np.void, 24))).ravel()
    index = order[np.minimum(np.searchsorted(rows[order], xyz), len(pts) - 1)].astype(np.int32)
    if not (rows[index] == xyz).all():
        return state
    packed = {k: v for k, v in state.items() if k != "grid_cand"}
    return {**packed, "grid_cand_index": index, "grid_cand_lb2": np.ascontiguousarray(cand[:, 3])}


def _unpack_state(state: dict, pts: np.ndarray) -> dict:
    """The inverse of :func:`_pack_state` (``IndexError``/``ValueError`` for a file that does not fit)."""
    if "grid_cand_index" not in state:
        return state
    index, lb2 = state.pop("grid_cand_index"), state.pop("grid_cand_lb2")
    if index.shape != lb2.shape or index.ndim != 1 or (len(index) and index.min() < 0):
        raise ValueError("inconsistent packed candidate rows")
    cand = np.empty((len(index), 4))
    cand[:, :3] = np.take(np.asarray(pts, dtype=np.float64), index, axis=0)  # 2x faster than pts[index]
    cand[:, 3] = lb2
    return {**state, "grid_cand": cand}


def score_instances(dataset, class_ids, T_est, T_gt) -> dict[str, np.ndarray]:
    """Errors of estimated poses against ground truth, one class after another (threads across classes).

    Args:
        dataset: gives ``model_points(class_id)`` (P, 3) metres and ``root`` (the tree cache key).
        class_ids: (M,) 1-based class ids.
        T_est: (M, 4, 4) estimated object-to-camera poses, metres; a non-finite pose is a miss.
        T_gt: (M, 4, 4) ground-truth poses, metres.
    Returns:
        ``{"add", "adds", "rot_err_deg", "trans_err_m"}``, each (M,) float64: ADD and ADD-S (metres), geodesic
        rotation error (degrees) and translation error (metres); ``inf`` for misses.
    """
    return start_scoring(dataset, class_ids, T_est, T_gt)()


def start_scoring(dataset, class_ids, T_est, T_gt) -> Callable[[], dict[str, np.ndarray]]:
    """:func:`score_instances` on threads that work while the caller goes on: returns ``wait()``, which returns
    its result (or raises its error) once every class is scored. Model points are read, and the grid kernels
    loaded, before this returns (a model's :class:`bench.errors.InputError` is raised here)."""
    scorer = _ClassScorer(dataset, class_ids, T_est, T_gt)
    classes, grid, out = scorer.classes, scorer.grid, scorer.out
    # Tasks, largest class first: all ADDs (numpy), then all ADD-S (the grid kernels). numpy and the kernels
    # release the GIL, so threads use every core. With grids, this thread loads numba and the kernels (holding
    # the GIL, about half a second) while the ADD tasks run, and returns once the ADD-S tasks are queued (the
    # caller's own work then runs beside kernels that need no GIL). Each task writes only its own rows and
    # columns: the result does not depend on the schedule.
    threads = min(scoring_threads(), len(classes))
    if threads <= 1:
        for fn in (scorer.score_add, scorer.score_adds):
            for c in classes:
                fn(c)
        return lambda: out
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(threads)
    futures = [pool.submit(scorer.score_add, c) for c in classes]
    if any(grid.values()):
        from metrics.nearest import load_kernels

        load_kernels()
    futures += [pool.submit(scorer.score_adds, c) for c in classes]
    pool.shutdown(wait=False)  # its threads end once the tasks are done

    def wait() -> dict[str, np.ndarray]:
        for future in futures:
            future.result()
        return out

    return wait


class _ClassScorer:
    """The per-class tasks of :func:`start_scoring`: the result columns (inf until scored), the classes largest
    first, and per class its model points and whether it gets a grid. Model reading happens here, on the caller's
    thread (InputError); a class with many query points gets its grid, read from its cache file by its ADD task.
    """

    def __init__(self, dataset, class_ids, T_est, T_gt):
        import metrics  # on the caller's thread, before any task
        from metrics.pose_error import GRID_MIN_QUERIES

        self.metrics = metrics
        self.dataset = dataset
        self.class_ids = np.asarray(class_ids, dtype=np.int64).reshape(-1)
        self.T_est = np.asarray(T_est, dtype=np.float64).reshape(-1, 4, 4)
        self.T_gt = np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4)
        self.out = {k: np.full(len(self.class_ids), np.inf) for k in ERROR_COLUMNS}
        classes = [int(c) for c in np.unique(self.class_ids)]
        counts = {c: int((self.class_ids == c).sum()) for c in classes}
        self.points = {c: dataset.model_points(c) for c in classes}
        self.grid = {c: counts[c] * len(self.points[c]) >= GRID_MIN_QUERIES for c in classes}
        classes.sort(key=lambda c: -counts[c])
        self.classes = classes

    def _poses(self, c: int):
        sel = np.flatnonzero(self.class_ids == c)
        T_est, T_gt = self.T_est, self.T_gt
        return sel, T_est[sel, :3, :3], T_est[sel, :3, 3], T_gt[sel, :3, :3], T_gt[sel, :3, 3]

    def score_add(self, c: int) -> None:
        metrics = self.metrics
        if self.grid[c]:
            model_tree(self.dataset, c, grid=True)  # read (or built) now: reading it needs no numba
        sel, Re, te, Rg, tg = self._poses(c)
        out = self.out
        out["add"][sel] = metrics.add(self.points[c], Re, te, Rg, tg)
        ok = np.isfinite(Re).all(axis=(1, 2)) & np.isfinite(te).all(axis=1)
        out["rot_err_deg"][sel[ok]] = metrics.rotation_error_deg(Re[ok], Rg[ok])
        out["trans_err_m"][sel[ok]] = metrics.translation_error(te[ok], tg[ok])

    def score_adds(self, c: int) -> None:
        metrics = self.metrics
        sel, Re, te, Rg, tg = self._poses(c)
        tree = model_tree(self.dataset, c, grid=self.grid[c])
        self.out["adds"][sel] = metrics.adds(self.points[c], Re, te, Rg, tg, tree=tree)


def scoring_threads() -> int:
    """Threads :func:`score_instances` uses: ``ARC6D_EVAL_THREADS``, else the CPU cores this process may use."""
    env = os.environ.get("ARC6D_EVAL_THREADS")
    if env:
        return max(1, int(env))
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def auc_tables(instances: pd.DataFrame, class_names, classes=None) -> tuple[pd.DataFrame, pd.DataFrame]:
    """The (init, refined) ``metrics.auc_table`` of a run's instance rows (rows without a GT object left out).

    Args:
        instances: a run's rows (:data:`bench.runner.worker.COLUMNS`): ``class_id`` (0 = unreadable frame),
            ``add_init``, ``adds_init``, ``add_refined``, ``adds_refined`` (metres, inf = miss).
        class_names: ``class_names[i]`` names class id ``i + 1``.
        classes: optional class ids to list (default: those present), as ``metrics.auc_table``'s ``classes``.
    Returns:
        two tables (``object, ADD, ADD-S, ADD(-S), <2cm``, percent): init poses, refined poses.
    """
    import pandas as pd

    import metrics

    scored = instances[instances["class_id"] > 0]
    class_id = scored["class_id"].astype(int)
    return tuple(
        metrics.auc_table(
            pd.DataFrame({"class_id": class_id, "add": scored[f"add_{part}"], "adds": scored[f"adds_{part}"]}),
            class_names,
            classes=classes,
        )
        for part in ("init", "refined")
    )
