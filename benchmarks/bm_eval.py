"""Benchmark: full 2949-keyframe evaluation of the PoseCNN+ICP results on ../shared/ycbv, today's
implementation against the reference implementation (the straightforward one it replaced), measured in one run.

- reference: every ``meta.mat`` read through ``YCBVideo.frame``, classes scored one after another, ADD-S
  nearest neighbours from pykdtree (in KD-tree leaf order), as ``bench.eval`` did before its caches and grids;
- now: ``bench.eval.evaluate`` (columnar GT and result-file caches validated through the file-digest memo,
  grid and box-tree nearest neighbours, ADD and ADD-S tasks on threads), first with empty caches (it writes
  them, in a fresh ``ARC6D_CACHE``), then with the caches warm;
- the ``bench eval`` command itself (a fresh process: imports, evaluation, tables and parquet written), with
  the caches warm (GT, result files, model grids): the figure the speed target (<= 5 s) is about; run
  ``--command-repeat`` times, printed against the target with the ratio.

Every variant's per-instance table must be identical to the reference's, bit for bit (checked, printed).
Threads: ``ARC6D_EVAL_THREADS`` (default: all cores); ``OMP_NUM_THREADS`` for pykdtree (default: all cores).

    python benchmarks/bm_eval.py [--repeat 2] [--command-repeat 3]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.paths import CACHE_ENV, shared_dir

REPO = Path(__file__).resolve().parents[1]
SHARED = shared_dir()
POSECNN_ICP = SHARED / "ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/posecnn"
TARGET_S = 5.0
"""The speed target for the `bench eval` command (wall seconds, caches warm)."""


class PykdtreeIndex:
    """The reference ADD-S index: pykdtree on the model points, queried in a scipy KD-tree's leaf order."""

    def __init__(self, pts: np.ndarray):
        from pykdtree.kdtree import KDTree
        from scipy.spatial import cKDTree

        self.data = np.asarray(pts, dtype=np.float64)
        self.n = len(self.data)
        self._tree = KDTree(self.data)
        self.query_order = cKDTree(self.data).indices
        self.restore_order = np.argsort(self.query_order)

    def nearest_distance(self, query: np.ndarray) -> np.ndarray:
        dist, _ = self._tree.query(np.ascontiguousarray(query, dtype=np.float64), k=1)
        return dist


def reference_evaluate(ds, init):
    """The reference ``bench.eval.evaluate``: no GT cache, one class after another, pykdtree."""

    import metrics
    from bench.eval import INSTANCE_COLUMNS, POSE_COLUMNS, collect_instances
    from refiner.geometry import rot_to_quat

    # Explicit keyframes: the reference's per-frame reads, neither the GT cache nor the result-file cache.
    table, T_gt, T_est = collect_instances(ds, init, range(len(ds)))
    cls = table["class_id"].to_numpy()
    out = {k: np.full(len(cls), np.inf) for k in ("add", "adds", "rot_err_deg", "trans_err_m")}
    for c in np.unique(cls):
        sel = np.flatnonzero(cls == c)
        pts = ds.model_points(int(c))
        Re, te, Rg, tg = T_est[sel, :3, :3], T_est[sel, :3, 3], T_gt[sel, :3, :3], T_gt[sel, :3, 3]
        out["add"][sel] = metrics.add(pts, Re, te, Rg, tg)
        out["adds"][sel] = metrics.adds(pts, Re, te, Rg, tg, tree=PykdtreeIndex(pts))
        ok = np.isfinite(Re).all(axis=(1, 2)) & np.isfinite(te).all(axis=1)
        out["rot_err_deg"][sel[ok]] = metrics.rotation_error_deg(Re[ok], Rg[ok])
        out["trans_err_m"][sel[ok]] = metrics.translation_error(te[ok], tg[ok])
    for name, values in out.items():
        table[name] = values
    poses = np.full((len(table), 7), np.nan)
    found = table["found"].to_numpy()
    poses[found, :4] = rot_to_quat(T_est[found, :3, :3])
    poses[found, 4:] = T_est[found, :3, 3]
    for j, name in enumerate(POSE_COLUMNS):
        table[name] = poses[:, j]
    return table[INSTANCE_COLUMNS]


def timed(fn):
    t0, c0 = time.perf_counter(), time.process_time()
    result = fn()
    return result, time.perf_counter() - t0, time.process_time() - c0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=1, help="alternate reference / now this many times")
    parser.add_argument("--command-repeat", type=int, default=3, help="runs of the `bench eval` command (best counts)")
    args = parser.parse_args()
    # No torch here: the evaluation does not use it, and torch.set_num_threads() would also cap the OpenMP
    # threads of pykdtree (same libgomp).
    cache = Path(tempfile.mkdtemp(prefix="bm_eval_cache_"))
    os.environ[CACHE_ENV] = str(cache)

    import metrics
    from bench.datasets import YCBVideo
    from bench.eval import evaluate
    from bench.inits import load_init
    from bench.scoring import scoring_threads

    ds = YCBVideo(SHARED / "ycbv")
    init = load_init(f"simple:{POSECNN_ICP}", ds)
    for c in range(1, len(ds.class_names) + 1):
        ds.model_points(c)
    from metrics import _nearest_kernels  # noqa: F401  (compiled or loaded from numba's disk cache once)

    print(
        f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f} at start; {len(ds)} keyframes; "
        f"scoring threads {scoring_threads()}"
    )
    print("                                   wall s   CPU s (this process; CPU > wall = several cores)")
    ref_walls, now_walls, ref_cpus, now_cpus = [], [], [], []
    reference = None
    for r in range(args.repeat):
        reference, w, c = timed(lambda: reference_evaluate(ds, init))
        ref_walls.append(w)
        ref_cpus.append(c)
        print(f"reference                         {w:7.2f}  {c:7.2f}")
        for label in (("now, caches empty (writes them)" if r == 0 else None), "now, caches warm"):
            if label is None:
                continue
            inst, w, c = timed(lambda: evaluate(ds, init))
            same = inst.equals(reference) and all(
                inst[k].to_numpy().tobytes() == reference[k].to_numpy().tobytes()
                for k in ("add", "adds", "rot_err_deg", "trans_err_m")
            )
            if "warm" in label:
                now_walls.append(w)
                now_cpus.append(c)
            print(f"{label:<33} {w:7.2f}  {c:7.2f}   identical to reference: {same}")
    table = metrics.auc_table(reference, ds.class_names).set_index("object")
    print(f"ALL ADD / ADD-S AUC: {table.loc['ALL', 'ADD']:.2f} / {table.loc['ALL', 'ADD-S']:.2f}")
    print(
        f"ratio reference / now (caches warm), best of {args.repeat}: "
        f"{min(ref_walls) / min(now_walls):.2f}x wall, {min(ref_cpus) / min(now_cpus):.2f}x CPU"
    )

    walls = []
    for r in range(args.command_repeat):
        wall, load = command_wall()
        walls.append(wall)
        print(f"`bench eval` command, caches warm, run {r + 1}: {wall:.2f} s wall (load average {load:.1f})")
    best = min(walls)
    print(
        f"`bench eval` command, best of {len(walls)}: {best:.2f} s wall against the target {TARGET_S:g} s: "
        f"{best / TARGET_S:.2f}x the target ({'met' if best <= TARGET_S else 'NOT met'}); median "
        f"{float(np.median(walls)):.2f} s; load average now {os.getloadavg()[0]:.1f}"
    )


def command_wall() -> tuple[float, float]:
    """Wall seconds of one ``bench eval`` command (a fresh process; caches as this process left them) and the
    load average when it ended."""
    with tempfile.TemporaryDirectory() as out:
        cmd = [
            sys.executable,
            "-m",
            "bench.cli",
            "eval",
            "--data-root",
            str(SHARED / "ycbv"),
            "--init",
            f"simple:{POSECNN_ICP}",
            "--out",
            out,
        ]
        env = {**os.environ, "PYTHONPATH": str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", "")}
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise SystemExit(f"bench eval failed: {proc.stderr.strip()}")
    return wall, os.getloadavg()[0]


if __name__ == "__main__":
    main()
