"""Golden regression: ``bench eval`` reproduces published YCB-Video numbers from public files.

1. PoseCNN+ICP (RSS 2018 ``poses_icp``, as copied by akeaveny/densefusion into ``results/posecnn``) against the
   2949 keyframes of ``../shared/ycbv``: the PoseCNN paper's PoseCNN+ICP column, every class, to 0.1 point.
2. Ground truth as prediction scores 100 everywhere.
3. DenseFusion (iterative) per instance against the errors the YCB_Video_toolbox itself computed from the
   original meta.mat ground truth (akeaveny ``results_keyframe.mat``).
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

import metrics
from bench.datasets import YCBVideo
from bench.eval import evaluate
from bench.inits import load_init

RESULTS = "ycbv_public/akeaveny_densefusion/tools/YCB/matlab"

# Xiang et al., "PoseCNN: A Convolutional Neural Network for 6D Object Pose Estimation in Cluttered Scenes",
# RSS 2018, Table (YCB-Video, AUC of ADD and ADD-S, max threshold 10 cm), column "PoseCNN+ICP".
# Transcribed beside our reproduction in ../shared/ycbv_public/derived/auc_check_posecnn_icp.txt.
POSECNN_ICP_PAPER = {
    "002_master_chef_can": (68.1, 95.8),
    "003_cracker_box": (83.4, 92.7),
    "004_sugar_box": (97.1, 98.2),
    "005_tomato_soup_can": (81.8, 94.5),
    "006_mustard_bottle": (98.0, 98.6),
    "007_tuna_fish_can": (83.9, 97.1),
    "008_pudding_box": (96.6, 97.9),
    "009_gelatin_box": (98.1, 98.8),
    "010_potted_meat_can": (83.5, 92.7),
    "011_banana": (91.9, 97.1),
    "019_pitcher_base": (96.9, 97.8),
    "021_bleach_cleanser": (92.5, 96.9),
    "024_bowl": (14.4, 81.0),
    "025_mug": (81.1, 94.9),
    "035_power_drill": (97.7, 98.2),
    "036_wood_block": (70.9, 87.6),
    "037_scissors": (78.4, 91.7),
    "040_large_marker": (85.3, 97.2),
    "051_large_clamp": (52.1, 75.2),
    "052_extra_large_clamp": (26.5, 64.4),
    "061_foam_brick": (48.1, 97.2),
}
# The paper prints ALL = 79.3 / 93.0; the pooled toolbox curve on these files gives 79.18 / 92.95
# (derived/VALIDATION.txt: 79.2 / 93.0), i.e. the paper's ALL ADD is 0.12 above: checked against 79.2.
POSECNN_ICP_ALL = (79.2, 93.0)
TOLERANCE = 0.1  # AUC points; the paper rounds to 0.1, so the reproduction is within 0.05 + float noise
SUBSET_STEP = 10  # every 10th keyframe for the per-instance checks (295 keyframes, ~1400 instances)


@pytest.fixture(scope="module")
def ycbv(ycbv_root) -> YCBVideo:
    return YCBVideo(ycbv_root)


@pytest.fixture(scope="module")
def posecnn_icp_table(ycbv, shared_dir):
    init = load_init(f"simple:{shared_dir / RESULTS / 'results/posecnn'}", ycbv)
    inst = evaluate(ycbv, init)
    assert len(inst) == 14025
    return metrics.auc_table(inst, ycbv.class_names).set_index("object")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(POSECNN_ICP_PAPER))
def test_posecnn_icp_per_class_matches_paper(posecnn_icp_table, name):
    add, adds = POSECNN_ICP_PAPER[name]
    row = posecnn_icp_table.loc[name]
    assert abs(row["ADD"] - add) <= TOLERANCE, f"{name} ADD {row['ADD']:.2f} vs paper {add}"
    assert abs(row["ADD-S"] - adds) <= TOLERANCE, f"{name} ADD-S {row['ADD-S']:.2f} vs paper {adds}"


@pytest.mark.slow
def test_posecnn_icp_pooled_all(posecnn_icp_table):
    row = posecnn_icp_table.loc["ALL"]
    assert abs(row["ADD"] - POSECNN_ICP_ALL[0]) <= TOLERANCE
    assert abs(row["ADD-S"] - POSECNN_ICP_ALL[1]) <= TOLERANCE
    assert len(posecnn_icp_table) == 21 + 2


def test_ground_truth_as_prediction_scores_100(ycbv):
    inst = evaluate(ycbv, load_init("gt", ycbv), keyframes=range(0, len(ycbv), SUBSET_STEP))
    assert inst["found"].all() and inst["add"].max() < 1e-12 and inst["adds"].max() < 1e-12
    table = metrics.auc_table(inst, ycbv.class_names)
    np.testing.assert_allclose(table[["ADD", "ADD-S", "ADD(-S)", "<2cm"]].to_numpy(), 100.0)


def test_densefusion_per_instance_errors_match_toolbox(ycbv, shared_dir):
    """akeaveny ``results_keyframe.mat``: toolbox errors of df_iterative against the original meta GT, in keyframe
    order with objects in ascending class order; non-finite there (no roi: inf, zero pose: NaN) = a miss here."""
    ref = scipy.io.loadmat(str(shared_dir / RESULTS / "results_keyframe.mat"))
    n = 14025
    ref_cls = ref["results_class_ids"].reshape(-1)[:n].astype(int)
    ref_add = ref["errors_add"].reshape(-1)[:n]
    ref_adds = ref["errors_add_s"].reshape(-1)[:n]
    ref_te = ref["errors_translation"].reshape(-1)[:n]
    counts = [len(ycbv.frame(i).objects) for i in range(len(ycbv))]
    assert sum(counts) == n
    ref_frame = np.repeat(np.arange(len(ycbv)), counts)
    subset = ref_frame % SUBSET_STEP == 0
    assert (~np.isfinite(ref_add)).sum() == 291  # 163 inf (no roi) + 128 NaN (all-zero DenseFusion pose)
    inst = evaluate(
        ycbv,
        load_init(f"simple:{shared_dir / RESULTS / 'results/df_iterative'}", ycbv),
        keyframes=range(0, len(ycbv), SUBSET_STEP),
    )
    inst = inst.sort_values(["index", "class_id"], kind="stable").reset_index(drop=True)
    ref_cls, ref_add, ref_adds, ref_te = (a[subset] for a in (ref_cls, ref_add, ref_adds, ref_te))
    np.testing.assert_array_equal(inst["class_id"].to_numpy(), ref_cls)
    finite = np.isfinite(ref_add)
    assert (~finite).sum() > 0
    np.testing.assert_array_equal(inst["found"].to_numpy(), finite)
    assert np.isinf(inst.loc[~finite, ["add", "adds", "trans_err_m"]].to_numpy()).all()
    np.testing.assert_allclose(inst.loc[finite, "add"], ref_add[finite], atol=1e-6)
    np.testing.assert_allclose(inst.loc[finite, "adds"], ref_adds[finite], atol=1e-6)
    np.testing.assert_allclose(inst.loc[finite, "trans_err_m"], ref_te[finite], atol=1e-6)
