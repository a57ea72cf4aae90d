"""The initialization-source contract and the pose-row checks every file reader shares.

An :class:`InitSource` answers, for one frame, ``{class_id: T_cam_obj (4, 4) | None}`` for the classes of the
frame's GT objects: matching is by class only, as in the YCB_Video_toolbox (the first result row of that class;
no row -> ``None``, a miss, scored ``inf``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bench.errors import InputError
from refiner.geometry import QUAT_NORM_TOLERANCE, make_T, quat_to_rot


class InitSource:
    """Base class of the named initialization sources (see :func:`bench.inits.load_init`)."""

    name: str = ""

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        """``{class_id: T_cam_obj (4, 4) float64 metres, or None for a miss}`` for each GT class of ``frame``."""
        raise NotImplementedError

    def describe(self) -> dict:
        """Provenance for run headers: source name, parameters, input files and their sha256."""
        return {"name": self.name}

    def check_dataset(self, dataset) -> None:
        """Raise :class:`InputError` when a pose file holds estimates but none for a keyframe of ``dataset``
        (a pose set of another dataset, e.g. synthetic poses against real data). Sources made from the
        dataset itself have nothing to check."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


def match_by_class(frame, class_ids: np.ndarray, poses: list[np.ndarray | None]) -> dict[int, np.ndarray | None]:
    """Toolbox matching: for each GT class of ``frame`` the first row with that class id, else ``None``."""
    out: dict[int, np.ndarray | None] = {}
    for obj in frame.objects:
        c = obj.class_id
        if c in out:
            continue
        rows = np.flatnonzero(class_ids == c)
        out[c] = poses[rows[0]] if len(rows) else None
    return out


def quat_rows_to_T(rows: np.ndarray, path: str | Path, field: str) -> list[np.ndarray | None]:
    """Pose rows ``(N, 7)`` = qw qx qy qz tx ty tz (metres) -> list of ``T`` (4, 4) or ``None``.

    An all-zero row is a failure (``None``; DenseFusion writes all-zero rows); a zero quaternion with a
    non-zero translation is an :class:`InputError` (neither a pose nor the failure marker). Other quaternions
    are normalised; NaN/inf, or a norm off 1 by more than ``QUAT_NORM_TOLERANCE``, raise
    :class:`InputError` naming ``path``, ``field`` and the row.
    """
    rows = np.asarray(rows)
    if rows.size == 0:
        return []
    if rows.ndim == 1 and rows.size == 7:
        rows = rows[None]
    if rows.ndim != 2 or rows.shape[1] != 7:
        raise InputError(path, f"expected N x 7 rows (qw qx qy qz tx ty tz), got shape {rows.shape}", field=field)
    try:
        rows = rows.astype(np.float64)
    except (TypeError, ValueError):
        raise InputError(path, "not numeric", field=field) from None
    finite = np.isfinite(rows).all(axis=1)
    if not finite.all():
        raise InputError(path, f"row {int(np.flatnonzero(~finite)[0])}: NaN or inf in the pose", field=field)
    q = rows[:, :4]
    present = q.any(axis=1)  # all-zero row = failure
    half_zero = ~present & rows[:, 4:].any(axis=1)
    if half_zero.any():
        i = int(np.flatnonzero(half_zero)[0])
        raise InputError(
            path,
            f"row {i}: zero quaternion with a non-zero translation (only an all-zero row means "
            f"'no estimate'; {int(half_zero.sum())} such row(s))",
            field=field,
        )
    norms = np.linalg.norm(q, axis=1)
    bad = present & (np.abs(norms - 1.0) > QUAT_NORM_TOLERANCE)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise InputError(
            path, f"row {i}: quaternion norm {norms[i]:.4g} is not 1 (tolerance {QUAT_NORM_TOLERANCE})", field=field
        )
    T = np.full((len(rows), 4, 4), np.nan)
    if present.any():
        T[present] = make_T(quat_to_rot(q[present] / norms[present, None]), rows[present, 4:])
    return [T[i] if present[i] else None for i in range(len(rows))]


def class_id_column(values, path: str | Path, field: str, num_classes: int) -> np.ndarray:
    """Integer class ids ``(N,)`` from a column, each in ``1..num_classes`` (else :class:`InputError`)."""
    try:
        ids = np.asarray(values, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, "class ids are not numeric", field=field) from None
    if not np.isfinite(ids).all() or (ids != np.round(ids)).any():
        raise InputError(path, "class ids must be integers", field=field)
    ids = ids.astype(np.int64)
    bad = ids[(ids < 1) | (ids > num_classes)]
    if len(bad):
        raise InputError(path, f"unknown class id {int(bad[0])} (valid: 1..{num_classes})", field=field)
    return ids


def parse_options(arg: str) -> tuple[str, dict[str, str]]:
    """Split ``"PATH,key=value,..."`` into the path and its options (only ``missing=error|miss`` is known)."""
    parts = arg.split(",")
    path_parts, options = [], {}
    for p in parts:
        if "=" in p and p.split("=", 1)[0] in KNOWN_OPTIONS:
            k, v = p.split("=", 1)
            options[k] = v
        else:
            path_parts.append(p)
    if options.get("missing", "error") not in ("error", "miss"):
        raise InputError(
            None, f"option missing={options['missing']!r}: use missing=error or missing=miss", field="--init"
        )
    return ",".join(path_parts), options


KNOWN_OPTIONS = ("missing",)
