"""Benchmark: ADD + ADD-S for many instances, one cached model-frame KD-tree vs a tree per instance.

Usage: ``python benchmarks/bm_metrics.py [--instances 15000] [--seed 0]``. Instances are spread evenly over
the 21 YCB-Video models (``../shared/ycbv/models/*/points.xyz``); GT poses are random, estimates are GT
perturbed by a rotation of up to 15 deg and a translation of up to 2 cm per axis (typical of an initial
estimate). Prints wall and CPU times of both methods (same process, one core), their ratio and the
largest ADD-S difference. Both methods run the same number of nearest-neighbour queries (one per model
point per instance), which dominates; the cached tree saves the per-instance tree build.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
from scipy.spatial.transform import Rotation  # noqa: E402

from bench.paths import shared_dir  # noqa: E402
from metrics import add, adds, model_tree  # noqa: E402
from metrics.pose_error import adds_naive  # noqa: E402

SHARED = shared_dir()


def load_models(root: Path) -> dict[str, np.ndarray]:
    names = (root / "image_sets" / "classes.txt").read_text().split()
    return {name: np.loadtxt(root / "models" / name / "points.xyz") for name in names}


def make_poses(rng: np.random.Generator, n: int):
    R_gt = Rotation.random(n, random_state=rng).as_matrix()
    t_gt = rng.uniform([-0.2, -0.2, 0.6], [0.2, 0.2, 1.2], size=(n, 3))
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.radians(rng.uniform(-15.0, 15.0, size=(n, 1)))
    R_est = Rotation.from_rotvec(axis * angle).as_matrix() @ R_gt
    t_est = t_gt + rng.uniform(-0.02, 0.02, size=(n, 3))
    return R_est, t_est, R_gt, t_gt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--instances", type=int, default=15000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    models = load_models(SHARED / "ycbv")
    rng = np.random.default_rng(args.seed)
    per_model = np.full(len(models), args.instances // len(models))
    per_model[: args.instances % len(models)] += 1
    work = [(pts, make_poses(rng, int(k))) for pts, k in zip(models.values(), per_model)]
    n_points = sum(len(pts) * int(k) for pts, k in zip(models.values(), per_model))
    print(f"{args.instances} instances over {len(models)} models, {n_points / 1e6:.1f} M model points in total")

    t0, c0 = time.perf_counter(), time.process_time()
    fast = []
    for pts, poses in work:
        tree = model_tree(pts)  # built once per model (included in the time)
        fast.append((add(pts, *poses), adds(pts, *poses, tree=tree)))
    t_fast, c_fast = time.perf_counter() - t0, time.process_time() - c0

    t0, c0 = time.perf_counter(), time.process_time()
    naive = []
    for pts, poses in work:
        naive.append((add(pts, *poses), adds_naive(pts, *poses)))
    t_naive, c_naive = time.perf_counter() - t0, time.process_time() - c0

    diff = max(np.abs(f[1] - n[1]).max() for f, n in zip(fast, naive))
    all_adds = np.concatenate([f[1] for f in fast])
    print("                     wall s   CPU s   CPU us/instance   (CPU time is steadier on a shared machine)")
    print(f"cached model tree  : {t_fast:7.2f} {c_fast:7.2f} {1e6 * c_fast / args.instances:10.0f}")
    print(f"tree per instance  : {t_naive:7.2f} {c_naive:7.2f} {1e6 * c_naive / args.instances:10.0f}")
    print(f"ratio naive / fast : wall {t_naive / t_fast:.2f}x, CPU {c_naive / c_fast:.2f}x")
    print(f"max |ADD-S fast - naive| = {diff:.2e} m; median ADD-S {np.median(all_adds) * 1000:.1f} mm")


if __name__ == "__main__":
    main()
