"""Convergence-basin tables: AUC per bin of initial error (rotation angle or silhouette overlap).

Bins are right-closed ``(a-b]``, ascending; a value equal to the first edge falls in the first bin
(so an initial error of exactly 0 is counted).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from metrics.auc import vocap_auc

BASIN_COLUMNS = ["bin", "count", "ADD", "ADD-S"]


def bin_edges_rotation_deg(step: float = 5.0, max: float = 45.0) -> np.ndarray:  # noqa: A002 - brief's name
    """Edges ``[0, step, 2 step, ..., max]`` in degrees for binning the initial rotation error."""
    if step <= 0 or max <= 0:
        raise ValueError(f"step and max must be positive, got {step}, {max}")
    n = int(round(max / step))
    if not np.isclose(n * step, max):
        raise ValueError(f"max ({max}) must be a multiple of step ({step})")
    return np.linspace(0.0, max, n + 1)


def bin_edges_overlap_pct(step: float = 10.0) -> np.ndarray:
    """Edges ``[0, step, ..., 100]`` in percent for binning the initial silhouette overlap."""
    return bin_edges_rotation_deg(step, 100.0)


def bin_labels(edges) -> list[str]:
    """Labels ``(a-b]`` for consecutive edges, numbers printed without trailing zeros: ``(0-5]``, ``(2.5-5]``."""
    edges = np.asarray(edges, dtype=np.float64)
    return [f"({_fmt(a)}-{_fmt(b)}]" for a, b in zip(edges[:-1], edges[1:])]


def basin_table(values, add, adds, edges) -> pd.DataFrame:
    """AUC (percent) of ADD and ADD-S per bin of ``values`` (one per instance, e.g. initial rotation error).

    ``add``/``adds`` are the final per-instance errors in metres (inf = miss). Columns
    ``bin,count,ADD,ADD-S``; one row per bin in ascending order; an empty bin has count 0 and NaN AUC.
    Instances whose value is NaN or outside ``[edges[0], edges[-1]]`` are not counted in any bin.
    """
    values = np.asarray(values, dtype=np.float64).ravel()
    add = np.asarray(add, dtype=np.float64).ravel()
    adds = np.asarray(adds, dtype=np.float64).ravel()
    edges = np.asarray(edges, dtype=np.float64).ravel()
    if not (len(values) == len(add) == len(adds)):
        raise ValueError(f"values, add, adds differ in length: {len(values)}, {len(add)}, {len(adds)}")
    if len(edges) < 2 or not (np.diff(edges) > 0).all():
        raise ValueError("edges must be at least two strictly increasing numbers")
    index = np.searchsorted(edges, values, side="left") - 1  # (a, b] -> bin of b
    index[values == edges[0]] = 0
    index[~np.isfinite(values) | (values < edges[0]) | (values > edges[-1])] = -1
    rows = []
    for b, label in enumerate(bin_labels(edges)):
        sel = index == b
        n = int(sel.sum())
        rows.append(
            [label, n, 100.0 * vocap_auc(add[sel]) if n else np.nan, 100.0 * vocap_auc(adds[sel]) if n else np.nan]
        )
    table = pd.DataFrame(rows, columns=BASIN_COLUMNS)
    table["count"] = table["count"].astype(np.int64)
    return table


def mask_overlap_pct(mask_init: np.ndarray, mask_gt: np.ndarray) -> np.ndarray:
    """Silhouette overlap in percent: ``100 |A ∩ B| / |A ∪ B|`` (IoU) of the object's masks ``(..., H, W)``.

    ``mask_init`` is the object rendered at the initial pose, ``mask_gt`` at the ground-truth pose (non-zero =
    object). Returns shape ``(...)``; two empty masks give NaN (overlap undefined).
    """
    a = np.asarray(mask_init) != 0
    b = np.asarray(mask_gt) != 0
    if a.shape != b.shape or a.ndim < 2:
        raise ValueError(f"masks must share one (..., H, W) shape, got {a.shape} and {b.shape}")
    inter = np.count_nonzero(a & b, axis=(-2, -1))
    union = np.count_nonzero(a | b, axis=(-2, -1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, 100.0 * inter / np.maximum(union, 1), np.nan)


def _fmt(x: float) -> str:
    return f"{x:g}"
