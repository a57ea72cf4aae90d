"""Initialization sources stored as one file per keyframe (file number = ``Frame.index``).

- :class:`PoseCNNResults` — YCB_Video_toolbox ``results_PoseCNN_RSS2018/NNNNNN.mat`` (6 digits): ``rois``
  (N, 6|7) with the class id in column 2 (index 1), ``poses`` (N, 7, RGB only) and ``poses_icp`` (N, 7).
- :class:`SimpleMatResults` — ``NNNN.mat`` (4 digits) with ``class_ids`` (1, N) and ``poses`` (N, 7), as in
  akeaveny/densefusion ``tools/YCB/matlab/results/{posecnn,df_iterative,df_wo_refine}``.
- :class:`HeatmapsResults` — ``NNNNNN.csv`` (6 digits), this project's plain format for estimates of other
  methods (no public per-keyframe HeatMaps file exists)::

      class_id,qw,qx,qy,qz,tx,ty,tz
      1,0.61,0.12,-0.70,0.33,0.031,-0.021,0.865

  one header line, then one row per estimate; class id 1-based, quaternion (w, x, y, z) of ``R_cam_obj``,
  translation in metres (YCB-Video model frame). A header-only file means no detections.

All poses are qw qx qy qz tx ty tz; an all-zero quaternion is a failure (miss); see
:func:`bench.inits.base.quat_rows_to_T`. A keyframe without its file raises :class:`InputError` unless the
spec carries ``missing=miss`` (then every object of that keyframe is a miss).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from bench.datasets.matfile import load_mat, mat_field
from bench.datasets.textfile import read_text
from bench.errors import InputError
from bench.inits.base import InitSource, class_id_column, match_by_class, quat_rows_to_T


class PerKeyframeSource(InitSource):
    """Shared logic: locate ``directory / (index formatted)``, apply the missing-file policy, describe inputs."""

    digits = 6
    suffix = ".mat"

    def __init__(self, name: str, directory: str | Path, num_classes: int, missing: str = "error"):
        self.name = name
        self.directory = Path(directory)
        self.num_classes = num_classes
        self.missing = missing
        if not self.directory.is_dir():
            raise InputError(self.directory, f"results folder of init '{name}' not found")
        self._parsed: dict[int, tuple] = {}  # Frame.index -> read(path_for(frame)), by preload

    def path_for(self, frame) -> Path:
        return Path(f"{self.directory}/{frame.index:0{self.digits}d}{self.suffix}")

    def check_dataset(self, dataset) -> None:
        names = {p.name for p in self.directory.glob("?" * self.digits + self.suffix)}
        if not names or any(f"{dataset.result_index(k):0{self.digits}d}{self.suffix}" in names for k in dataset.keys):
            return
        raise InputError(
            self.directory,
            f"none of its {len(names)} result files ({min(names)} ...) belongs to a keyframe of "
            f"{dataset.root} (keyframe positions 0..{len(dataset) - 1}): results of another dataset?",
        )

    def estimates(self, frame) -> dict[int, np.ndarray | None]:
        parsed = self._parsed.get(frame.index)  # preloaded (the file existed then)
        if parsed is not None:
            return match_by_class(frame, *parsed)
        path = self.path_for(frame)
        if not path.is_file():
            if self.missing == "miss":
                return {o.class_id: None for o in frame.objects}
            raise InputError(
                path,
                f"no result file for keyframe {frame.key} (index {frame.index}); add ',missing=miss' to the "
                "spec to count such keyframes as misses",
            )
        return match_by_class(frame, *self.read(path))

    def preload(self, frames) -> None:
        """Parse the result files of ``frames`` at once through the columnar cache
        (:mod:`bench.inits.result_cache`); :meth:`estimates` then answers from memory (by ``Frame.index``, which
        names the file)."""
        from bench.inits.result_cache import cached_reads

        found = [(f.index, p) for f, p in ((f, self.path_for(f)) for f in frames) if os.path.isfile(p)]
        parsed = cached_reads(self, [p for _, p in found])
        self._parsed = {index: parsed[p] for index, p in found}

    def read_parameters(self) -> dict:
        """What decides :meth:`read`'s result besides the file (part of the cache key)."""
        return {"num_classes": self.num_classes}

    def read(self, path: Path) -> tuple[np.ndarray, list[np.ndarray | None]]:
        """(class ids (N,), poses list of T (4, 4) | None) of one result file."""
        raise NotImplementedError

    def describe(self) -> dict:
        from bench.file_digests import file_digests
        from data_manifests import tree_sha256

        digest, count = tree_sha256(self.directory, "*" + self.suffix, digests=file_digests)
        return {
            "name": self.name,
            "kind": type(self).__name__,
            "directory": str(self.directory.resolve()),
            "file_pattern": "N" * self.digits + self.suffix,
            "files": count,
            "sha256": digest,
            "sha256_of": "sorted sha256sum lines of the files (data_manifests.tree_sha256)",
            "missing_file": self.missing,
        }


class PoseCNNResults(PerKeyframeSource):
    """Toolbox PoseCNN results; ``field`` is ``"poses"`` (spec ``posecnn``) or ``"poses_icp"`` (``posecnn-icp``)."""

    def __init__(self, name: str, directory, num_classes: int, field: str, missing: str = "error"):
        super().__init__(name, directory, num_classes, missing)
        self.field = field

    def read(self, path: Path):
        mat = load_mat(path, "PoseCNN result file", variables=["rois", self.field])
        rois = np.asarray(mat_field(mat, path, "rois"))
        poses = np.asarray(mat_field(mat, path, self.field))
        if rois.size == 0:
            return np.zeros(0, np.int64), []
        if rois.ndim == 1:
            rois = rois[None]
        if rois.ndim != 2 or rois.shape[1] < 2:
            raise InputError(path, f"expected N x 6 (or N x 7) rois, got shape {rois.shape}", field="rois")
        class_ids = class_id_column(rois[:, 1], path, "rois", self.num_classes)
        T = quat_rows_to_T(poses, path, self.field)
        if len(T) != len(class_ids):
            raise InputError(path, f"{len(T)} pose rows for {len(class_ids)} rois", field=self.field)
        return class_ids, T

    def describe(self) -> dict:
        return {**super().describe(), "field": self.field}

    def read_parameters(self) -> dict:
        return {**super().read_parameters(), "field": self.field}


class SimpleMatResults(PerKeyframeSource):
    """``NNNN.mat`` with ``class_ids`` (1, N) and ``poses`` (N, 7)."""

    digits = 4

    def read(self, path: Path):
        mat = load_mat(path, "result file", variables=["class_ids", "poses"])
        class_ids = class_id_column(mat_field(mat, path, "class_ids"), path, "class_ids", self.num_classes)
        T = quat_rows_to_T(mat_field(mat, path, "poses"), path, "poses")
        if len(T) != len(class_ids):
            raise InputError(path, f"{len(T)} pose rows for {len(class_ids)} class ids", field="poses")
        return class_ids, T


HEATMAPS_HEADER = ["class_id", "qw", "qx", "qy", "qz", "tx", "ty", "tz"]


class HeatmapsResults(PerKeyframeSource):
    """``NNNNNN.csv`` files in the plain format of the module docstring."""

    suffix = ".csv"

    def read(self, path: Path):
        lines = [ln.strip() for ln in read_text(path, "result file").splitlines() if ln.strip()]
        if not lines or [h.strip() for h in lines[0].split(",")] != HEATMAPS_HEADER:
            raise InputError(path, f"first line must be the header {','.join(HEATMAPS_HEADER)}", field="header")
        rows = []
        for n, line in enumerate(lines[1:], start=2):
            cells = line.split(",")
            if len(cells) != len(HEATMAPS_HEADER):
                raise InputError(path, f"line {n}: expected {len(HEATMAPS_HEADER)} values, got {len(cells)}")
            try:
                rows.append([float(c) for c in cells])
            except ValueError:
                raise InputError(path, f"line {n}: not a number in {line!r}") from None
        if not rows:
            return np.zeros(0, np.int64), []
        rows = np.asarray(rows)
        class_ids = class_id_column(rows[:, 0], path, "class_id", self.num_classes)
        return class_ids, quat_rows_to_T(rows[:, 1:], path, "qw..tz")


def write_heatmaps_csv(path: str | Path, class_ids, T_cam_obj: np.ndarray) -> Path:
    """Write one keyframe's estimates (class ids (N,), poses (N, 4, 4) metres) in the heatmaps CSV format."""
    from refiner.geometry import rot_to_quat

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    T = np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4)
    q = rot_to_quat(T[:, :3, :3]) if len(T) else np.zeros((0, 4))
    lines = [",".join(HEATMAPS_HEADER)]
    for c, qi, Ti in zip(class_ids, q, T):
        lines.append(",".join([str(int(c))] + [repr(float(v)) for v in (*qi, *Ti[:3, 3])]))
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
