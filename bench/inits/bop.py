"""BOP results CSV (bop_toolkit): ``scene_id,im_id,obj_id,score,R,t,time``.

``R`` is 9 space-separated values, row-major; ``t`` is 3 values in **mm**; both map BOP ycbv model coordinates
to the camera. BOP ycbv models are the YCB-Video models shifted so that the origin is the bounding-box centre
``c = (min + max) / 2`` of ``points.xyz``, hence (metres) ``t_ycbv = t_bop / 1000 − R·c`` and ``R`` is unchanged.
YCB-Video keys map to BOP ids as ``"00SS/FFFFFF"`` <-> ``scene_id = SS``, ``im_id = FFFFFF``; ``obj_id`` is the
YCB-Video class id. Several rows for one (scene, image, object): the highest score wins.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.datasets.textfile import read_text
from bench.errors import InputError
from bench.inits.base import InitSource, class_id_column
from refiner.geometry import is_rotation, make_T, orthonormalize

BOP_HEADER = ["scene_id", "im_id", "obj_id", "score", "R", "t", "time"]
ROTATION_TOLERANCE = 1e-3
"""BOP CSVs print R with few digits: matrices within this of orthonormal are re-orthonormalised."""


def bop_model_center(points: np.ndarray) -> np.ndarray:
    """Bounding-box centre ``(min + max) / 2`` (3,) in metres of YCB-Video model points ``(P, 3)``."""
    pts = np.asarray(points, dtype=np.float64)
    return 0.5 * (pts.min(axis=0) + pts.max(axis=0))


def bop_ids(key: str) -> tuple[int, int]:
    """``"0048/000001"`` -> ``(scene_id 48, im_id 1)``."""
    scene, frame = key.split("/")
    return int(scene), int(frame)


@dataclass
class BOPRow:
    """One estimate in the YCB-Video model frame: ``T_cam_obj`` (4, 4) metres; ``time`` seconds (−1 unknown)."""

    scene_id: int
    im_id: int
    obj_id: int
    score: float
    T_cam_obj: np.ndarray
    time: float = -1.0


def write_bop_csv(rows, path: str | Path, dataset) -> Path:
    """Write ``rows`` (iterable of :class:`BOPRow`, YCB-Video model frame) as a BOP results CSV (BOP model frame,
    mm); ``dataset`` supplies the model points (``model_points(class_id)``) for the origin shift."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    centers: dict[int, np.ndarray] = {}
    with open(path, "w", newline="", encoding="utf-8") as f:
        w = csv.writer(f)
        w.writerow(BOP_HEADER)
        for r in rows:
            c = centers.get(r.obj_id)
            if c is None:
                c = centers[r.obj_id] = bop_model_center(dataset.model_points(r.obj_id))
            R = np.asarray(r.T_cam_obj, dtype=np.float64)[:3, :3]
            t_mm = 1000.0 * (np.asarray(r.T_cam_obj, dtype=np.float64)[:3, 3] + R @ c)
            w.writerow(
                [
                    int(r.scene_id),
                    int(r.im_id),
                    int(r.obj_id),
                    repr(float(r.score)),
                    " ".join(repr(float(v)) for v in R.reshape(-1)),
                    " ".join(repr(float(v)) for v in t_mm),
                    repr(float(r.time)),
                ]
            )
    return path


def read_bop_csv(
    path: str | Path, num_classes: int
) -> dict[tuple[int, int], dict[int, tuple[float, np.ndarray, np.ndarray]]]:
    """``{(scene_id, im_id): {obj_id: (score, R (3, 3), t_bop_mm (3,))}}`` keeping the highest score per object."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "BOP results CSV not found")
    out: dict[tuple[int, int], dict[int, tuple[float, np.ndarray, np.ndarray]]] = {}
    reader = csv.reader(io.StringIO(read_text(path, "BOP results CSV"), newline=""))
    header = next(reader, None)
    if header is None or [h.strip() for h in header] != BOP_HEADER:
        raise InputError(path, f"first line must be the header {','.join(BOP_HEADER)}", field="header")
    for n, cells in enumerate(reader, start=2):
        if not cells:
            continue
        if len(cells) != len(BOP_HEADER):
            raise InputError(path, f"line {n}: expected {len(BOP_HEADER)} columns, got {len(cells)}")
        values = {}
        for name, i, parse in (("scene_id", 0, int), ("im_id", 1, int), ("score", 3, float), ("time", 6, float)):
            try:
                values[name] = parse(cells[i])
            except ValueError:
                raise InputError(
                    path, f"line {n}: {cells[i]!r} is not {'an integer' if parse is int else 'a number'}", field=name
                ) from None
        scene, im, score, seconds = values["scene_id"], values["im_id"], values["score"], values["time"]
        for name, v in (("scene_id", scene), ("im_id", im)):
            if v < 0:
                raise InputError(path, f"line {n}: negative id {v}", field=name)
        if not np.isfinite(score):
            raise InputError(path, f"line {n}: score is {score} (must be a finite number)", field="score")
        if not np.isfinite(seconds):
            raise InputError(path, f"line {n}: time is {seconds} (must be a finite number; -1 = unknown)", field="time")
        try:
            R = np.array([float(v) for v in cells[4].split()])
            t = np.array([float(v) for v in cells[5].split()])
        except ValueError:
            raise InputError(path, f"line {n}: not a number", field="R/t") from None
        try:
            obj = int(class_id_column([cells[2]], path, "obj_id", num_classes)[0])
        except InputError as err:
            raise InputError(path, f"line {n}: {err.message}", field="obj_id") from None
        if R.size != 9:
            raise InputError(path, f"line {n}: expected 9 values, got {R.size}", field="R")
        if t.size != 3:
            raise InputError(path, f"line {n}: expected 3 values, got {t.size}", field="t")
        R = R.reshape(3, 3)
        if not (np.isfinite(R).all() and np.isfinite(t).all()):
            raise InputError(path, f"line {n}: NaN or inf in the pose", field="R/t")
        if not is_rotation(R, tol=ROTATION_TOLERANCE):
            raise InputError(path, f"line {n}: not a rotation matrix (tolerance {ROTATION_TOLERANCE})", field="R")
        per_image = out.setdefault((scene, im), {})
        if obj not in per_image or score > per_image[obj][0]:
            per_image[obj] = (score, orthonormalize(R), t)
    return out


class BOPResults(InitSource):
    """``bop:FILE.csv``: estimates converted to the YCB-Video model frame (see the module docstring).

    A keyframe with no row at all in the CSV raises :class:`InputError` unless ``missing="miss"``.
    """

    def __init__(self, name: str, path: str | Path, dataset, missing: str = "error"):
        self.name = name
        self.path = Path(path)
        self.dataset = dataset
        self.missing = missing
        self.rows = read_bop_csv(self.path, len(dataset.class_names))
        self._centers: dict[int, np.ndarray] = {}

    def check_dataset(self, dataset) -> None:
        if not self.rows or any(bop_ids(k) in self.rows for k in dataset.keys):
            return
        first = min(self.rows)
        raise InputError(
            self.path,
            f"none of its {len(self.rows)} images matches a keyframe of {dataset.root} (first row "
            f"scene_id {first[0]}, im_id {first[1]}; first keyframe {dataset.keys[0]}): results of another dataset?",
            field="scene_id/im_id",
        )

    def _center(self, class_id: int) -> np.ndarray:
        c = self._centers.get(class_id)
        if c is None:
            c = self._centers[class_id] = bop_model_center(self.dataset.model_points(class_id))
        return c

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        per_image = self.rows.get(bop_ids(frame.key))
        if per_image is None:
            if self.missing == "miss":
                return {o.class_id: None for o in frame.objects}
            raise InputError(
                self.path,
                f"no row for keyframe {frame.key} (scene_id, im_id = {bop_ids(frame.key)}); add "
                "',missing=miss' to the spec to count such keyframes as misses",
            )
        out: dict[int, np.ndarray | None] = {}
        for obj in frame.objects:
            hit = per_image.get(obj.class_id)
            if hit is None:
                out[obj.class_id] = None
            else:
                _, R, t_mm = hit
                out[obj.class_id] = make_T(R, t_mm / 1000.0 - R @ self._center(obj.class_id))
        return out

    def describe(self) -> dict:
        from data_manifests import file_sha256

        return {
            "name": self.name,
            "kind": "BOPResults",
            "file": str(self.path.resolve()),
            "sha256": file_sha256(self.path),
            "images": len(self.rows),
            "missing_image": self.missing,
            "frame_conversion": "t_ycbv = t_bop/1000 - R c, c = bbox centre of points.xyz",
        }
