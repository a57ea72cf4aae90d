"""Per-class AUC tables (percent) as PoseCNN / the YCB_Video_toolbox report them.

Rows: one per class, then ``ALL`` (one pooled curve over every instance, the toolbox's "All") and ``MEAN``
(the mean of the per-class values, as CosyPose reports). Columns ``object,ADD,ADD-S,ADD(-S),<2cm``:
AUC of ADD, of ADD-S, of ADD(-S) (ADD-S for symmetric classes, ADD otherwise) on [0, 0.1] m, and the
percentage of instances with ADD-S < 2 cm (misses count in the denominator).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

from metrics.auc import fraction_below, vocap_auc
from metrics.symmetry import POSECNN_SYMMETRIC

TABLE_COLUMNS = ["object", "ADD", "ADD-S", "ADD(-S)", "<2cm"]
METRIC_COLUMNS = TABLE_COLUMNS[1:]
ALL_ROW = "ALL"
MEAN_ROW = "MEAN"
DELTA_COLUMNS = ["object", "init ADD", "init ADD-S", "refined ADD", "delta ADD", "refined ADD-S", "delta ADD-S"]


def auc_table(
    instances: pd.DataFrame,
    class_names: Sequence[str],
    symmetric: Iterable[int] = POSECNN_SYMMETRIC,
    classes: Iterable[int] | None = None,
) -> pd.DataFrame:
    """AUC table in percent from per-instance errors.

    ``instances``: columns ``class_id`` (1-based int), ``add``, ``adds`` (metres; inf or NaN = miss).
    ``class_names[i]`` names class id ``i + 1``. Class rows appear in class-id order: by default the classes
    present in ``instances``; ``classes=`` forces a list (a class without instances gets NaN and is left
    out of ``MEAN``). ``ALL`` pools all instances in one curve per column (ADD(-S) chooses per instance by
    its class); ``MEAN`` averages the class rows.
    """
    missing = {"class_id", "add", "adds"} - set(instances.columns)
    if missing:
        raise ValueError(f"instances lacks column(s) {sorted(missing)}")
    symmetric = frozenset(int(c) for c in symmetric)
    class_id = instances["class_id"].to_numpy()
    if len(class_id) and not np.issubdtype(class_id.dtype, np.integer):
        if not np.all(np.mod(class_id, 1) == 0):
            raise ValueError("instances.class_id must hold integer class ids")
    class_id = class_id.astype(np.int64)
    add = instances["add"].to_numpy(dtype=np.float64)
    adds = instances["adds"].to_numpy(dtype=np.float64)
    n_classes = len(class_names)
    bad = (class_id < 1) | (class_id > n_classes)
    if bad.any():
        raise ValueError(f"class_id {int(class_id[bad][0])} outside 1..{n_classes} (len(class_names))")
    wanted = sorted(set(class_id.tolist())) if classes is None else sorted({int(c) for c in classes})
    for c in wanted:
        if not 1 <= c <= n_classes:
            raise ValueError(f"classes names id {c} outside 1..{n_classes}")

    is_sym = np.isin(class_id, list(symmetric))
    add_or_adds = np.where(is_sym, adds, add)
    rows = []
    for c in wanted:
        sel = class_id == c
        if sel.any():
            rows.append([class_names[c - 1], *_scores(add[sel], adds[sel], add_or_adds[sel])])
        else:
            rows.append([class_names[c - 1]] + [np.nan] * len(METRIC_COLUMNS))
    table = pd.DataFrame(rows, columns=TABLE_COLUMNS)
    per_class = table[METRIC_COLUMNS].to_numpy(dtype=np.float64)
    all_row = [ALL_ROW, *_scores(add, adds, add_or_adds)]
    with np.errstate(invalid="ignore"):
        mean_row = [
            MEAN_ROW,
            *(np.nanmean(per_class, axis=0) if np.isfinite(per_class).any() else [np.nan] * len(METRIC_COLUMNS)),
        ]
    table = pd.concat([table, pd.DataFrame([all_row, mean_row], columns=TABLE_COLUMNS)], ignore_index=True)
    table[METRIC_COLUMNS] = table[METRIC_COLUMNS].astype(np.float64)
    return table


def auc_table_delta(init_table: pd.DataFrame, refined_table: pd.DataFrame) -> pd.DataFrame:
    """The paper's Table-I layout from two :func:`auc_table` results with the same rows.

    Columns ``object, init ADD, init ADD-S, refined ADD, delta ADD, refined ADD-S, delta ADD-S`` (percent;
    delta = refined - init).
    """
    for name, t in (("init_table", init_table), ("refined_table", refined_table)):
        if not {"object", "ADD", "ADD-S"} <= set(t.columns):
            raise ValueError(f"{name} needs columns object, ADD, ADD-S")
    if list(init_table["object"]) != list(refined_table["object"]):
        raise ValueError("init_table and refined_table must list the same objects in the same order")
    out = pd.DataFrame({"object": init_table["object"].to_numpy()})
    out["init ADD"] = init_table["ADD"].to_numpy(dtype=np.float64)
    out["init ADD-S"] = init_table["ADD-S"].to_numpy(dtype=np.float64)
    out["refined ADD"] = refined_table["ADD"].to_numpy(dtype=np.float64)
    out["delta ADD"] = out["refined ADD"] - out["init ADD"]
    out["refined ADD-S"] = refined_table["ADD-S"].to_numpy(dtype=np.float64)
    out["delta ADD-S"] = out["refined ADD-S"] - out["init ADD-S"]
    return out[DELTA_COLUMNS]


def _scores(add: np.ndarray, adds: np.ndarray, add_or_adds: np.ndarray) -> list[float]:
    return [
        100.0 * vocap_auc(add),
        100.0 * vocap_auc(adds),
        100.0 * vocap_auc(add_or_adds),
        100.0 * fraction_below(adds, 0.02),
    ]
