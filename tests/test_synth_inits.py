"""PoseCNN-like init error model of bench synth: statistics, determinism and the advertised AUC band."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.io

import metrics
from bench.paths import ycbv_dir
from bench.synth import inits
from refiner.geometry import make_T, random_rotation, rotation_angle_rad

YCBV = ycbv_dir()
NAME = "005_tomato_soup_can"


def _draws(model, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    T_gt = make_T(random_rotation(np.random.default_rng(1)), np.array([0.1, -0.05, 0.8]))
    return T_gt, [inits.perturb(T_gt, NAME, model, rng) for _ in range(n)]


def test_rgb_error_statistics_match_the_stated_model():
    m = inits.POSECNN_RGB
    T_gt, est = _draws(m)
    hits = [e for e in est if e is not None]
    assert abs(1 - len(hits) / len(est) - m.p_miss) < 0.012
    dt = np.stack([e[:3, 3] - T_gt[:3, 3] for e in hits])
    gross = np.linalg.norm(dt, axis=1) > 0.095  # regular errors are far below 9.5 cm (> 3 sigma)
    assert abs(gross.mean() - m.p_gross) < 0.015
    ray = T_gt[:3, 3] / np.linalg.norm(T_gt[:3, 3])
    along = dt[~gross] @ ray
    lateral = np.linalg.norm(dt[~gross] - np.outer(along, ray), axis=1) / np.sqrt(2)
    assert abs(along.std() / m.depth_sigma_m - 1) < 0.1
    assert abs(np.sqrt(np.mean(lateral**2)) / m.lateral_sigma_m - 1) < 0.1
    angles = np.rad2deg([rotation_angle_rad(e[:3, :3], T_gt[:3, :3]) for e, g in zip(hits, gross) if not g])
    median = m.rot_median_deg * inits.class_difficulty(NAME, m)
    assert abs(np.median(angles) / median - 1) < 0.1


def test_icp_init_is_much_tighter_than_rgb():
    T_gt, rgb = _draws(inits.POSECNN_RGB)
    _, icp = _draws(inits.POSECNN_ICP)
    err = lambda es: np.median([np.linalg.norm(e[:3, 3] - T_gt[:3, 3]) for e in es if e is not None])  # noqa: E731
    assert err(icp) < 0.25 * err(rgb)


def test_inits_are_reproducible_and_share_detections():
    T = np.stack(
        [make_T(random_rotation(np.random.default_rng(i)), np.array([0, 0, 0.7 + 0.1 * i])) for i in range(40)]
    )
    names = [NAME] * len(T)
    a = inits.posecnn_like_inits(T, names, np.random.default_rng([5, 48, 1]))
    b = inits.posecnn_like_inits(T, names, np.random.default_rng([5, 48, 1]))
    c = inits.posecnn_like_inits(T, names, np.random.default_rng([6, 48, 1]))
    assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(a, b))
    assert not np.array_equal(a[1], c[1], equal_nan=True)
    detected, T_rgb, T_icp = a
    assert np.isnan(T_rgb[~detected]).all() and np.isnan(T_icp[~detected]).all()
    assert np.isfinite(T_rgb[detected]).all() and np.isfinite(T_icp[detected]).all()


def test_class_difficulty_is_fixed_per_class():
    m = inits.POSECNN_RGB
    assert inits.class_difficulty("002_master_chef_can", m) == inits.class_difficulty("002_master_chef_can", m)
    assert inits.class_difficulty("002_master_chef_can", m) != inits.class_difficulty("003_cracker_box", m)
    assert "statement" in m.describe() and m.describe()["p_miss"] == m.p_miss


@pytest.fixture(scope="module")
def real_gt(shared_dir):
    """(class_id, T_cam_obj) of the real YCB-Video test keyframes (every 15th keyframe)."""
    keys = (YCBV / "image_sets" / "keyframe.txt").read_text().split()[::15]
    out = []
    for k in keys:
        meta = scipy.io.loadmat(YCBV / "data" / f"{k}-meta.mat")
        for j, c in enumerate(meta["cls_indexes"].ravel()):
            out.append((int(c), make_T(meta["poses"][:3, :3, j], meta["poses"][:3, 3, j])))
    return out


def _auc(real_gt, model, names):
    rng = np.random.default_rng(0)
    est = [inits.perturb(T, names[c - 1], model, rng) for c, T in real_gt]
    ids = np.array([c for c, _ in real_gt])
    T_gt = np.stack([T for _, T in real_gt])
    T_est = np.stack([np.full((4, 4), np.nan) if e is None else e for e in est])
    add, adds = np.full(len(ids), np.inf), np.full(len(ids), np.inf)
    for c in np.unique(ids):
        sel = np.flatnonzero((ids == c) & np.isfinite(T_est[:, 0, 0]))
        pts = np.loadtxt(YCBV / "models" / names[c - 1] / "points.xyz")[::2]  # half the points: fast, same AUC to ~0.3
        args = (pts, T_est[sel, :3, :3], T_est[sel, :3, 3], T_gt[sel, :3, :3], T_gt[sel, :3, 3])
        add[sel], adds[sel] = metrics.add(*args), metrics.adds(*args)
    df = pd.DataFrame({"class_id": ids, "add": add, "adds": adds})
    return metrics.auc_table(df, names).set_index("object").loc["ALL"]


@pytest.mark.slow
def test_rgb_init_auc_on_real_poses_is_in_the_advertised_band(real_gt):
    names = (YCBV / "image_sets" / "classes.txt").read_text().split()
    rgb = _auc(real_gt, inits.POSECNN_RGB, names)
    assert 45 <= rgb["ADD"] <= 55, rgb
    assert 70 <= rgb["ADD-S"] <= 80, rgb
    icp = _auc(real_gt, inits.POSECNN_ICP, names)
    assert icp["ADD"] > rgb["ADD"] + 25 and icp["ADD-S"] > 90, icp
