"""Pose-error metrics (pure functions of poses and points, metres; no I/O, no torch).

``from metrics import add, adds, vocap_auc`` — see the submodules for details:
``pose_error`` (ADD, ADD-S, rotation/translation error), ``auc`` (VOCap curve), ``symmetry`` (symmetric
class sets), ``tables`` (per-class AUC tables), ``basin`` (convergence-basin tables); the last two use pandas
and load on first use of their names.
"""

from metrics.auc import fraction_below, vocap_auc
from metrics.pose_error import add, adds, model_tree, rotation_error_deg, translation_error
from metrics.symmetry import BOP_SYMMETRIC, POSECNN_SYMMETRIC, symmetric_set

_PANDAS_NAMES = {
    "auc_table": "metrics.tables",
    "auc_table_delta": "metrics.tables",
    "basin_table": "metrics.basin",
    "mask_overlap_pct": "metrics.basin",
}
"""Names whose modules need pandas: imported on first use, so that scoring starts without pandas."""


def __getattr__(name: str):
    module = _PANDAS_NAMES.get(name)
    if module is None:
        raise AttributeError(f"module 'metrics' has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


__all__ = [
    "add",
    "adds",
    "model_tree",
    "rotation_error_deg",
    "translation_error",
    "vocap_auc",
    "fraction_below",
    "POSECNN_SYMMETRIC",
    "BOP_SYMMETRIC",
    "symmetric_set",
    "auc_table",
    "auc_table_delta",
    "basin_table",
    "mask_overlap_pct",
]
