"""``bench eval``: score an initialization (no refinement) on a YCB-Video root and write AUC tables.

Python use::

    ds = YCBVideo("../shared/ycbv")
    inst = evaluate(ds, load_init("simple:DIR", ds))     # one row per GT object instance
    table = metrics.auc_table(inst, ds.class_names)

Per-instance columns: ``key, index, class_id, object, found, add, adds, rot_err_deg, trans_err_m`` (metres;
a miss is ``found = False`` and ``inf`` in the four errors) and the init pose ``init_qw, init_qx, init_qy,
init_qz, init_tx, init_ty, init_tz`` (NaN for a miss).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Protocol, runtime_checkable

import numpy as np

import bench
from bench.errors import InputError

log = logging.getLogger(__name__)

if TYPE_CHECKING:  # imported where used: loading pandas costs start-up time
    import pandas as pd


@runtime_checkable
class Preloads(Protocol):
    """An initialization that reads the estimates of many keyframes at once (the per-keyframe result files,
    through their columnar cache); others are read frame by frame."""

    def preload(self, frames) -> None: ...


POSE_COLUMNS = ["init_qw", "init_qx", "init_qy", "init_qz", "init_tx", "init_ty", "init_tz"]
INSTANCE_COLUMNS = [
    "key",
    "index",
    "class_id",
    "object",
    "found",
    "add",
    "adds",
    "rot_err_deg",
    "trans_err_m",
    *POSE_COLUMNS,
]


def collect_instances(dataset, init, keyframes: Iterable[int | str] | None = None, progress: bool = False):
    """Read GT and estimates (for all keyframes through the GT and result-file caches; ``progress`` shows a bar
    on stderr). Returns
    ``(table, T_gt (M, 4, 4), T_est (M, 4, 4))``: ``table`` has columns
    ``key, index, class_id, object, found`` (one row per GT object, meta order); ``T_est`` is NaN for misses."""
    keys, indices, class_ids, T_gt, T_est = _read_instances(dataset, init, keyframes, progress)
    return _instance_table(dataset, keys, indices, class_ids, T_est), T_gt, T_est


def evaluate(dataset, init, keyframes: Iterable[int | str] | None = None, progress: bool = False) -> pd.DataFrame:
    """Per-instance errors of ``init`` on ``dataset`` (all keyframes, or the given positions/keys); see the
    module docstring for the columns."""
    return Evaluation(dataset, init, keyframes, progress).instances()


class Evaluation:
    """:func:`evaluate` in two steps: constructing it reads GT and estimates and starts the scoring threads
    (:func:`bench.scoring.start_scoring`); :meth:`instances` waits for them and returns the table. What the
    caller does in between (e.g. ``init.describe()``) runs beside the scoring."""

    def __init__(self, dataset, init, keyframes: Iterable[int | str] | None = None, progress: bool = False):
        from bench.scoring import start_scoring

        self.dataset = dataset
        self._keys, self._indices, self._class_ids, T_gt, self._T_est = _read_instances(
            dataset, init, keyframes, progress
        )
        self._wait = start_scoring(dataset, self._class_ids, self._T_est, T_gt)

    def instances(self) -> pd.DataFrame:
        """The per-instance table (module docstring), once every class is scored."""
        from refiner.geometry import rot_to_quat

        table = _instance_table(self.dataset, self._keys, self._indices, self._class_ids, self._T_est)
        T_est = self._T_est
        poses = np.full((len(table), 7), np.nan)
        found = table["found"].to_numpy()
        if found.any():
            poses[found, :4] = rot_to_quat(T_est[found, :3, :3])
            poses[found, 4:] = T_est[found, :3, 3]
        for name, values in self._wait().items():
            table[name] = values
        for j, name in enumerate(POSE_COLUMNS):
            table[name] = poses[:, j]
        return table[INSTANCE_COLUMNS]


def _read_instances(dataset, init, keyframes, progress: bool):
    """``(keys [str], indices (M,) int64, class_ids (M,) int64, T_gt (M, 4, 4), T_est (M, 4, 4))``, one row per
    GT object (see :func:`collect_instances`)."""
    if keyframes is None:
        from bench.datasets.gt_cache import cached_frames

        frames = cached_frames(dataset)  # all keyframes: the columnar GT cache
        if isinstance(init, Preloads):  # per-keyframe result files: their columnar cache
            init.preload(frames)
    else:
        keyframes = list(keyframes)
        frames = (dataset.frame(item) for item in keyframes)
    if progress:
        from tqdm import tqdm

        frames = tqdm(
            frames, total=len(dataset) if keyframes is None else len(keyframes), desc="bench eval", unit="keyframe"
        )
    keys, indices, class_ids, T_gt, T_est = [], [], [], [], []
    nan_T = np.full((4, 4), np.nan)
    for frame in frames:
        est = init.estimates(frame)
        for obj in frame.objects:
            keys.append(frame.key)
            indices.append(frame.index)
            class_ids.append(obj.class_id)
            T_gt.append(obj.T_cam_obj)
            T = est.get(obj.class_id)
            T_est.append(nan_T if T is None else T)
    return (
        keys,
        np.asarray(indices, dtype=np.int64),
        np.asarray(class_ids, dtype=np.int64),
        np.asarray(T_gt, dtype=np.float64).reshape(-1, 4, 4),
        np.asarray(T_est, dtype=np.float64).reshape(-1, 4, 4),
    )


def _instance_table(dataset, keys: list[str], indices: np.ndarray, class_ids: np.ndarray, T_est: np.ndarray):
    """The columns ``key, index, class_id, object, found`` (pandas is imported here, not at start-up)."""
    import pandas as pd

    return pd.DataFrame(
        {
            "key": pd.Series(keys, dtype=object),
            "index": indices,
            "class_id": class_ids,
            "object": [dataset.class_names[c - 1] for c in class_ids],
            "found": np.isfinite(T_est).all(axis=(1, 2)),
        }
    )


# ---- command line -------------------------------------------------------------------------------------------


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data-root", default=None, help="YCB-Video root (default: the embedded synthetic dataset)")
    parser.add_argument(
        "--init",
        required=True,
        help="initialization spec, e.g. posecnn-icp, simple:DIR, bop:FILE.csv, heatmaps:DIR, perturbed:45,0.05,0, gt",
    )
    parser.add_argument("--out", required=True, type=Path, help="output folder (created)")
    parser.add_argument("--keyframes", default=None, help="keyframe list file (default image_sets/keyframe.txt)")
    parser.add_argument(
        "--symmetric",
        default="posecnn",
        choices=["posecnn", "bop"],
        help="symmetric-object set for the ADD(-S) column (default posecnn)",
    )
    parser.add_argument("--limit", type=int, default=None, metavar="K", help="evaluate only the first K keyframes")
    parser.add_argument(
        "--plot",
        action="store_true",
        help="also write accuracy_curves.png/.pdf (accuracy vs threshold, per class and ALL)",
    )


def main(args: argparse.Namespace) -> int:
    """Run ``bench eval``: write table.{csv,md,tex}, instances.parquet, config.json under ``--out``; print the table."""
    _one_openmp_thread_per_scoring_thread()
    from bench.datasets import YCBVideo, resolve_data_root
    from bench.inits import load_init
    from bench.tables_io import ensure_out_dir

    root = resolve_data_root(args.data_root)
    dataset = YCBVideo(root, keyframes=args.keyframes)
    init = load_init(args.init, dataset)
    if args.limit is not None and args.limit < 1:
        raise InputError(None, f"must be >= 1, got {args.limit}", "--limit")
    out = ensure_out_dir(args.out)  # a bad --out fails before the evaluation, in one line
    n_keyframes = len(dataset) if args.limit is None else min(args.limit, len(dataset))
    t0 = time.perf_counter()
    keyframes = None if args.limit is None else range(n_keyframes)  # None: all, through the caches
    evaluation = Evaluation(dataset, init, keyframes, progress=sys.stderr.isatty())
    init_description = init.describe()  # hashes the init's files while the scoring threads run
    instances = evaluation.instances()
    seconds = time.perf_counter() - t0
    import pandas as pd

    import metrics
    from bench.tables_io import COUNT_NOTE, instance_counts, with_counts, write_table

    table = metrics.auc_table(instances, dataset.class_names, symmetric=metrics.symmetric_set(args.symmetric))

    caption = eval_caption(dataset, args.init, args.symmetric, n_keyframes)
    counts = instance_counts(table, instances, dataset.class_names)
    write_table(table, out, "table", caption=caption, counts=counts)
    if args.plot:
        from bench.curves import plot_accuracy_curves

        plot_accuracy_curves(
            instances,
            dataset.class_names,
            caption,
            out / "accuracy_curves",
            symmetric=metrics.symmetric_set(args.symmetric),
        )
    instances.to_parquet(out / "instances.parquet", index=False)
    config = run_config(dataset, init, args, seconds=seconds, instances=instances, init_description=init_description)
    (out / "config.json").write_text(json.dumps(config, indent=1, default=str) + "\n", encoding="utf-8")
    log.info(caption)
    with pd.option_context("display.max_rows", 100, "display.width", 120):
        log.info(with_counts(table, counts).to_string(index=False, float_format=lambda v: f"{v:.1f}"))
    log.info(COUNT_NOTE)
    log.info(f"{len(instances)} instances, {int((~instances['found']).sum())} misses, {seconds:.1f} s; wrote {out}")
    return 0


def _one_openmp_thread_per_scoring_thread() -> None:
    """The scoring threads are the parallelism: pykdtree's OpenMP queries (its own libgomp, which reads
    ``OMP_NUM_THREADS`` when it loads) then run on one thread each unless the caller set it (measured: the
    command about 5 % faster on 2 cores)."""
    from bench.scoring import scoring_threads

    if scoring_threads() > 1 and "pykdtree.kdtree" not in sys.modules:
        os.environ.setdefault("OMP_NUM_THREADS", "1")


def eval_caption(dataset, init_spec: str, symmetric: str, n_keyframes: int | None = None) -> str:
    """How a ``bench eval`` table was made: init, no refinement, SYNTHETIC or real data (folder name only),
    keyframes, symmetric set."""
    from bench.tables_io import caption_spec, data_label

    return (
        f"bench eval: init {caption_spec(init_spec)}, no refinement; {data_label(dataset.synthetic)} "
        f"({Path(dataset.root).name}); {len(dataset) if n_keyframes is None else n_keyframes} keyframes; "
        f"ADD(-S) symmetric set {symmetric}; AUC percent, max threshold 0.1 m"
    )


def run_config(
    dataset,
    init,
    args: argparse.Namespace,
    seconds: float,
    instances: pd.DataFrame,
    init_description: dict | None = None,
) -> dict:
    """What ``config.json`` records: manifest, data root, keyframe list hash, init provenance
    (``init_description``, else ``init.describe()``), versions."""
    import pandas as pd
    import scipy

    from data_manifests import DEFAULT_MANIFEST, file_sha256, load_manifest, manifest_path

    manifest = load_manifest()
    keyframes_sha = file_sha256(dataset.keyframes_path)
    return {
        "command": "bench eval",
        "argv": sys.argv,
        "manifest": {
            "name": DEFAULT_MANIFEST,
            "sha256": file_sha256(manifest_path()),
            "keyframes_sha256": manifest["keyframes_sha256"],
        },
        "data_root": str(Path(dataset.root).resolve()),
        "synthetic": dataset.synthetic,
        "keyframes_file": str(Path(dataset.keyframes_path).resolve()),
        "keyframes_sha256": keyframes_sha,
        "keyframes_match_manifest": keyframes_sha == manifest["keyframes_sha256"],
        "num_keyframes": len(dataset) if getattr(args, "limit", None) is None else min(args.limit, len(dataset)),
        "num_instances": int(len(instances)),
        "num_misses": int((~instances["found"]).sum()),
        "symmetric": {"name": args.symmetric},
        "init": init.describe() if init_description is None else init_description,
        "auc": {"max_threshold_m": 0.1, "ALL": "pooled curve over all instances", "MEAN": "mean of per-class AUCs"},
        "seconds": round(seconds, 3),
        "versions": {
            "python": platform.python_version(),
            "numpy": np.__version__,
            "scipy": scipy.__version__,
            "pandas": pd.__version__,
            "arc6d": bench.version(),
        },
        "created": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
