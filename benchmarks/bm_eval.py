"""Benchmark: full 2949-keyframe evaluation of the PoseCNN+ICP results (bench.eval) on ../shared/ycbv.

Prints the load time (meta.mat + result files), the metric time (ADD, ADD-S with one model-frame KD-tree per
class, rotation/translation errors) and, in the same run, the metric time with the naive toolbox ADD-S (one
KD-tree per instance on the estimate-posed points, ``metrics.pose_error.adds_naive``), and the ratio.

    python benchmarks/bm_eval.py            # all keyframes
    python benchmarks/bm_eval.py --every 10 # every 10th keyframe (quick look)
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
POSECNN_ICP = SHARED / "ycbv_public/akeaveny_densefusion/tools/YCB/matlab/results/posecnn"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--every", type=int, default=1, help="use every N-th keyframe (default 1 = all 2949)")
    parser.add_argument("--skip-naive", action="store_true", help="do not time the naive per-instance KD-tree ADD-S")
    args = parser.parse_args()
    # No torch here: the evaluation does not use it, and torch.set_num_threads() would also cap the OpenMP
    # threads of pykdtree's ADD-S queries (same libgomp). Threads: OMP_NUM_THREADS (default: all cores).

    import metrics
    from metrics.pose_error import adds_naive

    from bench.datasets import YCBVideo
    from bench.eval import collect_instances, score_poses
    from bench.inits import load_init

    ds = YCBVideo(SHARED / "ycbv")
    init = load_init(f"simple:{POSECNN_ICP}", ds)
    keyframes = range(0, len(ds), args.every)

    t0, c0 = time.perf_counter(), time.process_time()
    table, T_gt, T_est = collect_instances(ds, init, keyframes)
    for c in range(1, len(ds.class_names) + 1):
        ds.model_points(c)
    t_load, c_load = time.perf_counter() - t0, time.process_time() - c0

    t0, c0 = time.perf_counter(), time.process_time()
    scores = score_poses(ds, table["class_id"].to_numpy(), T_est, T_gt)
    t_metric, c_metric = time.perf_counter() - t0, time.process_time() - c0

    t0 = time.perf_counter()
    table["add"], table["adds"] = scores["add"], scores["adds"]
    auc = metrics.auc_table(table, ds.class_names).set_index("object")
    t_table = time.perf_counter() - t0

    n_inst = len(table)
    print(f"machine: {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}; {len(keyframes)} keyframes, "
          f"{n_inst} instances, {len(ds.model_points(2))} points per model")
    print("                                          wall s    CPU s (this process; wall > CPU = waiting for a core)")
    print(f"load (meta.mat + result .mat + points)  {t_load:7.2f}  {c_load:7.2f}")
    print(f"metrics (ADD, ADD-S one tree per class)  {t_metric:7.2f}  {c_metric:7.2f}")
    print(f"AUC table                                {t_table:7.2f}")
    print(f"total                                    {t_load + t_metric + t_table:7.2f}  {c_load + c_metric:7.2f}   (target < 5 s)")
    print(f"ALL ADD / ADD-S AUC: {auc.loc['ALL', 'ADD']:.2f} / {auc.loc['ALL', 'ADD-S']:.2f}")

    if not args.skip_naive:
        cls = table["class_id"].to_numpy()
        t0, c0 = time.perf_counter(), time.process_time()
        naive = np.full(n_inst, np.inf)
        for c in np.unique(cls):
            sel = np.flatnonzero(cls == c)
            naive[sel] = adds_naive(ds.model_points(int(c)), T_est[sel, :3, :3], T_est[sel, :3, 3],
                                    T_gt[sel, :3, :3], T_gt[sel, :3, 3])
        t_naive, c_naive = time.perf_counter() - t0, time.process_time() - c0
        finite = np.isfinite(naive)
        max_diff = np.abs(naive[finite] - scores["adds"][finite]).max() if finite.any() else 0.0
        t0, c0 = time.perf_counter(), time.process_time()
        for c in np.unique(cls):
            sel = np.flatnonzero(cls == c)
            metrics.adds(ds.model_points(int(c)), T_est[sel, :3, :3], T_est[sel, :3, 3], T_gt[sel, :3, :3], T_gt[sel, :3, 3],
                         tree=metrics.model_tree(ds.model_points(int(c))))
        t_adds, c_adds = time.perf_counter() - t0, time.process_time() - c0
        print(f"ADD-S only, one tree per class           {t_adds:7.2f}  {c_adds:7.2f}")
        print(f"ADD-S only, naive tree per instance      {t_naive:7.2f}  {c_naive:7.2f}")
        print(f"ratio naive / one tree per class: wall {t_naive / t_adds:.2f}x, CPU {c_naive / c_adds:.2f}x"
              f"   (max |ADD-S difference| {max_diff:.1e} m)")


if __name__ == "__main__":
    main()
