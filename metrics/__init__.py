"""Pose-error metrics (pure functions of poses and points, metres; no I/O, no torch).

``from metrics import add, adds, vocap_auc`` — see the submodules for details:
``pose_error`` (ADD, ADD-S, rotation/translation error), ``auc`` (VOCap curve), ``symmetry`` (symmetric
class sets), ``tables`` (per-class AUC tables), ``basin`` (convergence-basin tables).
"""
from metrics.auc import fraction_below, vocap_auc
from metrics.basin import basin_table, mask_overlap_pct
from metrics.pose_error import add, adds, model_tree, rotation_error_deg, translation_error
from metrics.symmetry import BOP_SYMMETRIC, POSECNN_SYMMETRIC, symmetric_set
from metrics.tables import auc_table, auc_table_delta

__all__ = [
    "add", "adds", "model_tree", "rotation_error_deg", "translation_error",
    "vocap_auc", "fraction_below",
    "POSECNN_SYMMETRIC", "BOP_SYMMETRIC", "symmetric_set",
    "auc_table", "auc_table_delta",
    "basin_table", "mask_overlap_pct",
]
