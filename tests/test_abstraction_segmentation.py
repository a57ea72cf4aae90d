"""The observed label map: class restriction, GrabCut boundary refinement, the segmentation objective."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from refiner.abstraction import LearnedAbstraction
from refiner.abstraction.loss import boundary_band, segmentation_training_loss
from refiner.abstraction.network import DescriptorNet
from refiner.abstraction.quality import boundary_error_px, mask_iou
from refiner.abstraction.schedule import LRSchedule
from refiner.abstraction.segmentation import MaskRefinement, refine_label, refine_object_mask, restrict_to_classes
from refiner.abstraction.training import CoordSample, SegmentationTrainer, TrainConfig, export_weights

torch.set_num_threads(1)


def _scene(seed: int = 0):
    """A textured grey background with a red disc (class 3) and a blue square (class 5): (rgb, label)."""
    rng = np.random.default_rng(seed)
    rgb = np.clip(rng.normal(110, 12, (120, 160, 3)), 0, 255).astype(np.uint8)
    label = np.zeros((120, 160), np.int64)
    disc = np.zeros((120, 160), np.uint8)
    cv2.circle(disc, (55, 60), 28, 1, -1)
    label[disc > 0] = 3
    label[30:80, 100:145] = 5
    rgb[label == 3] = np.clip(rng.normal((200, 40, 40), 10, (int((label == 3).sum()), 3)), 0, 255).astype(np.uint8)
    rgb[label == 5] = np.clip(rng.normal((40, 60, 200), 10, (int((label == 5).sum()), 3)), 0, 255).astype(np.uint8)
    return rgb, label


def test_restrict_to_classes_argmax_over_background_and_the_given_classes():
    seg = torch.zeros((6, 2, 3))
    seg[5, 0, 0] = 9.0      # class 5 wins, but is not allowed
    seg[3, 0, 0] = 2.0      # class 3 is next
    seg[0, 1, 1] = 1.0      # background wins
    seg[4, 1, 2] = 3.0
    label = restrict_to_classes(seg, [3])
    assert label[0, 0] == 3 and label[1, 1] == 0 and label[1, 2] in (0, 3)
    assert torch.equal(restrict_to_classes(seg, None), seg.argmax(0))
    assert set(restrict_to_classes(seg, [3, 17]).unique().tolist()) <= {0, 3}   # out-of-range ids ignored


@pytest.mark.parametrize("error", ["dilate", "erode"])
def test_grabcut_snaps_a_mask_that_is_4_px_off_back_to_the_object_edge(error):
    rgb, label = _scene()
    gt = label == 3
    kernel = np.ones((9, 9), np.uint8)   # 4 px each side
    op = cv2.dilate if error == "dilate" else cv2.erode
    wrong = op(gt.astype(np.uint8), kernel) > 0
    assert boundary_error_px(wrong, gt) > 3.5
    fixed = refine_object_mask(rgb, wrong, MaskRefinement())
    assert boundary_error_px(fixed, gt) < 1.0 and mask_iou(fixed, gt) > 0.97
    assert np.array_equal(refine_object_mask(rgb, wrong, MaskRefinement(iterations=0)), wrong)
    assert not refine_object_mask(rgb, np.zeros_like(gt), MaskRefinement()).any()


def test_refine_label_never_takes_another_class_and_drops_unlisted_classes():
    rgb, label = _scene(1)
    noisy = label.copy()
    noisy[cv2.dilate((label == 3).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0] = 3   # 3 bleeds
    noisy[40:50, 95:100] = 5
    out = refine_label(rgb, noisy, [3, 5])
    assert mask_iou(out == 3, label == 3) > 0.97
    assert not ((out == 3) & (noisy == 5)).any() and not ((out == 5) & (noisy == 3)).any()
    assert set(np.unique(refine_label(rgb, noisy, [5]))) <= {0, 5}


def test_boundary_band_marks_pixels_near_label_changes_only():
    label = torch.zeros((1, 9, 9), dtype=torch.long)
    label[0, 3:6, 3:6] = 2
    band = boundary_band(label, 1)[0]
    assert band[3, 3] and band[2, 4] and band[4, 6] and not band[4, 4] and not band[0, 0]
    seg = torch.zeros((1, 3, 9, 9))
    seg[0, 2] = 5.0 * (label[0] == 2)
    seg[0, 0] = 5.0 * (label[0] == 0)
    good = segmentation_training_loss(seg, label, 4.0, 1)
    bad = segmentation_training_loss(-seg, label, 4.0, 1)
    assert float(good["total"]) < 0.05 < float(bad["total"])
    assert float(bad["boundary"]) > 0 and good["total"].requires_grad is False


def test_segmentation_training_on_one_frame_fits_its_label_map():
    rgb, label = _scene(2)
    sample = CoordSample(rgb, label, np.zeros((*label.shape, 3), np.float32), label > 0)
    torch.manual_seed(0)
    net = DescriptorNet(descriptor_dim=3, num_classes=6, depth=18, width=8)
    tr = SegmentationTrainer(net, lambda i: sample, TrainConfig(
        lr=3e-3, schedule=LRSchedule("cosine", lr=3e-3, steps=120, warmup_steps=5)))

    def iou_class3():
        tr.net.eval()
        with torch.no_grad():
            x, _, _, _ = tr.batch([sample])
            seg = tr.net(x)[1][0]
        return mask_iou(seg.argmax(0).numpy() == 3, label == 3)

    before = iou_class3()
    for _ in range(120):
        tr.step()
    assert iou_class3() > 0.9 > before
    assert tr.history[-1]["total"] < 0.2 * tr.history[0]["total"]


def test_learned_abstraction_takes_its_label_map_from_the_segmentation_checkpoint(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        net = DescriptorNet(descriptor_dim=3, num_classes=4, depth=18, width=4)
        state = {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}}
        paths.append(export_weights({**state, "objective": "segmentation" if seed else "contrastive"},
                                    tmp_path / f"net{seed}.pt"))
    alone = LearnedAbstraction(paths[0]).predict(rgb)
    both = LearnedAbstraction(paths[0], segmentation_checkpoint=paths[1]).predict(rgb)
    seg_only = LearnedAbstraction(paths[1]).predict(rgb)
    assert torch.equal(both[1], seg_only[1]) and not torch.equal(both[1], alone[1])
    raw = LearnedAbstraction(paths[0], mask_background=False).predict(rgb)[0]
    assert torch.equal(both[0], raw * (both[1] > 0))
    restricted = LearnedAbstraction(paths[0], segmentation_checkpoint=paths[1]).predict(rgb, classes=[2])[1]
    assert set(restricted.unique().tolist()) <= {0, 2}


REAL = Path(__file__).resolve().parents[1].parent / "shared" / "ycbv_public" / "6DoF-Pose-Visualization" / "data"


@pytest.mark.skipif(not (REAL / "000002-label.png").is_file(), reason="needs the two real frames of ../shared/ycbv_public")
def test_grabcut_masks_do_not_depend_on_what_was_segmented_before():
    """GrabCut's k-means draws from OpenCV's RNG: unseeded, a frame's mask changed with the frames segmented before
    it in the same process (6 pixels here), so a run's numbers depended on its shards."""
    def load(name):
        rgb = cv2.imread(str(REAL / f"{name}-color.png"))[..., ::-1].copy()
        label = cv2.imread(str(REAL / f"{name}-label.png"), cv2.IMREAD_UNCHANGED).astype(np.int64)
        return rgb, label, [int(c) for c in np.unique(label) if c > 0]

    rgb, label, classes = load("000001")
    noisy = cv2.dilate(label.astype(np.uint8), np.ones((7, 7), np.uint8)).astype(np.int64)
    first = refine_label(rgb, noisy, classes)
    refine_label(*load("000002"))
    assert np.array_equal(refine_label(rgb, noisy, classes), first)
