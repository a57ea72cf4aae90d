"""The observed label map: class restriction, GrabCut boundary refinement, the segmentation objective."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from bench.paths import SEGMENTATION_CHECKPOINT, models_dir, shared_dir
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
    seg[5, 0, 0] = 9.0  # class 5 wins, but is not allowed
    seg[3, 0, 0] = 2.0  # class 3 is next
    seg[0, 1, 1] = 1.0  # background wins
    seg[4, 1, 2] = 3.0
    label = restrict_to_classes(seg, [3])
    assert label[0, 0] == 3 and label[1, 1] == 0 and label[1, 2] in (0, 3)
    assert torch.equal(restrict_to_classes(seg, None), seg.argmax(0))
    assert set(restrict_to_classes(seg, [3, 17]).unique().tolist()) <= {0, 3}  # out-of-range ids ignored


@pytest.mark.parametrize("error", ["dilate", "erode"])
def test_grabcut_snaps_a_mask_that_is_4_px_off_back_to_the_object_edge(error):
    rgb, label = _scene()
    gt = label == 3
    kernel = np.ones((9, 9), np.uint8)  # 4 px each side
    op = cv2.dilate if error == "dilate" else cv2.erode
    wrong = op(gt.astype(np.uint8), kernel) > 0
    assert boundary_error_px(wrong, gt) > 3.5
    fixed = refine_object_mask(rgb, wrong, MaskRefinement())
    assert boundary_error_px(fixed, gt) < 1.0 and mask_iou(fixed, gt) > 0.97
    assert np.array_equal(refine_object_mask(rgb, wrong, MaskRefinement(iterations=0)), wrong)
    assert not refine_object_mask(rgb, np.zeros_like(gt), MaskRefinement()).any()


def test_grabcut_context_crop_stays_in_its_box_and_equals_the_whole_image_when_the_box_covers_it():
    rng = np.random.default_rng(3)
    rgb = np.clip(rng.normal(110, 12, (240, 320, 3)), 0, 255).astype(np.uint8)
    gt = np.zeros((240, 320), np.uint8)
    cv2.circle(gt, (100, 90), 24, 1, -1)
    gt = gt > 0
    rgb[gt] = np.clip(rng.normal((200, 40, 40), 10, (int(gt.sum()), 3)), 0, 255).astype(np.uint8)
    wrong = cv2.dilate(gt.astype(np.uint8), np.ones((9, 9), np.uint8)) > 0
    settings = MaskRefinement()
    assert settings.context_px == 32
    cropped = refine_object_mask(rgb, wrong, settings)
    assert boundary_error_px(cropped, gt) < 1.0 and mask_iou(cropped, gt) > 0.97
    ys, xs = np.nonzero(wrong)
    pad = settings.band_px // 2 + settings.context_px
    box = np.zeros_like(wrong)
    box[max(0, ys.min() - pad) : ys.max() + 1 + pad, max(0, xs.min() - pad) : xs.max() + 1 + pad] = True
    assert box.sum() < 0.5 * box.size and not (cropped & ~box).any()
    whole = refine_object_mask(rgb, wrong, MaskRefinement(context_px=None))
    assert np.array_equal(refine_object_mask(rgb, wrong, MaskRefinement(context_px=1000)), whole)
    assert boundary_error_px(whole, gt) < 1.0


def test_mask_refinement_settings_check_and_describe_the_context():
    assert MaskRefinement().describe()["context_px"] == 32
    assert "context_px" not in MaskRefinement(context_px=None).describe()  # the whole image: the hash before the crop
    with pytest.raises(ValueError, match="context_px"):
        MaskRefinement(context_px=0)


def test_refine_label_never_takes_another_class_and_drops_unlisted_classes():
    rgb, label = _scene(1)
    noisy = label.copy()
    noisy[cv2.dilate((label == 3).astype(np.uint8), np.ones((7, 7), np.uint8)) > 0] = 3  # 3 bleeds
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


@pytest.mark.slow
def test_segmentation_training_on_one_frame_fits_its_label_map():
    rgb, label = _scene(2)
    sample = CoordSample(rgb, label, np.zeros((*label.shape, 3), np.float32), label > 0)
    torch.manual_seed(0)
    net = DescriptorNet(descriptor_dim=3, num_classes=6, depth=18, width=8)
    tr = SegmentationTrainer(
        net, lambda i: sample, TrainConfig(lr=3e-3, schedule=LRSchedule("cosine", lr=3e-3, steps=120, warmup_steps=5))
    )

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


@pytest.mark.slow
def test_learned_abstraction_takes_its_label_map_from_the_segmentation_checkpoint(tmp_path):
    rgb = np.random.default_rng(0).integers(0, 256, (24, 32, 3), dtype=np.uint8)
    paths = []
    for seed in (0, 1):
        torch.manual_seed(seed)
        net = DescriptorNet(descriptor_dim=3, num_classes=4, depth=18, width=8)
        state = {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}}
        paths.append(
            export_weights(
                {**state, "objective": "segmentation" if seed else "contrastive"}, tmp_path / f"net{seed}.pt"
            )
        )
    alone = LearnedAbstraction(paths[0]).predict(rgb)
    both = LearnedAbstraction(paths[0], segmentation_checkpoint=paths[1]).predict(rgb)
    seg_only = LearnedAbstraction(paths[1]).predict(rgb)
    assert torch.equal(both[1], seg_only[1]) and not torch.equal(both[1], alone[1])
    raw = LearnedAbstraction(paths[0], mask_background=False).predict(rgb)[0]
    assert torch.equal(both[0], raw * (both[1] > 0))
    restricted = LearnedAbstraction(paths[0], segmentation_checkpoint=paths[1]).predict(rgb, classes=[2])[1]
    assert set(restricted.unique().tolist()) <= {0, 2}


REAL = shared_dir() / "ycbv_public" / "6DoF-Pose-Visualization" / "data"


@pytest.mark.skipif(
    not (REAL / "000002-label.png").is_file(), reason="needs the two real frames of ../shared/ycbv_public"
)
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


# ---- bench train-descriptors --objective segmentation ---------------------------------------------------------
MODELS = models_dir()
SHIPPED = SEGMENTATION_CHECKPOINT
needs_models = pytest.mark.skipif(not MODELS.is_dir(), reason="needs ../shared/ycbv/models")  # the stream's


def _init_checkpoint(tmp_path: Path, seed: int = 5) -> Path:
    """A small YCB-Video-class network (22 classes) exported as a coords checkpoint: the warm start."""
    torch.manual_seed(seed)
    net = DescriptorNet(descriptor_dim=3, num_classes=22, depth=18, width=8)  # width 4 trips a torch 2.13 CPU bug
    return export_weights(
        {"net_config": dict(net.config), "model": net.state_dict(), "step": 0, "extra": {}, "objective": "coords"},
        tmp_path / f"init{seed}.pt",
    )


def _train_segmentation(out: Path, init: Path, *more: str) -> int:
    from bench.cli import main as bench_main

    return bench_main(
        [
            "train-descriptors",
            "--objective",
            "segmentation",
            "--out",
            str(out),
            "--init-weights",
            str(init),
            "--steps",
            "4",
            "--batch",
            "2",
            "--warmup-steps",
            "1",
            "--resolution",
            "64x48",
            "--frames-per-scene",
            "2",
            "--threads",
            "1",
            "--data-workers",
            "0",
            "--no-progress",
            *more,
        ]
    )


@pytest.mark.slow
@pytest.mark.gl
@needs_models
def test_cli_segmentation_training_exports_a_label_map_network_like_the_shipped_one(tmp_path):
    """4 steps: OUT/segmentation_net.pt has the shipped checkpoint's format and extra fields, LearnedAbstraction
    takes its label map from it, and the record / curve hold the segmentation validation (from step 0)."""
    import json

    from bench.synth import ensure_default_dataset
    from refiner.abstraction.training import checkpoint_objective, load_network

    init, out = _init_checkpoint(tmp_path), tmp_path / "seg"
    assert _train_segmentation(out, init, "--val-root", str(ensure_default_dataset()), "--val-frames", "1") == 0
    path = out / "segmentation_net.pt"
    assert path.is_file() and not (out / "descriptor_net.pt").exists()
    assert checkpoint_objective(path) == "segmentation"
    state = torch.load(path, weights_only=True)
    assert (
        state["extra"]
        == {
            "resolution": [64, 48],
            "objective": "segmentation",
            "init_weights": str(init),
            "stream_seed": 2000,
            "training_domain": "synthetic",
        }
        and state["step"] == 4
    )
    if SHIPPED.is_file():
        shipped = torch.load(SHIPPED, weights_only=True)
        from refiner.abstraction.training import CHECKSUM_KEY  # exports made since carry one, older ones not

        assert state[CHECKSUM_KEY] and set(state) - {CHECKSUM_KEY} == set(shipped) - {CHECKSUM_KEY}
        # the training domain is recorded since the shipped file was made (absent there: synthetic)
        assert set(state["extra"]) - {"training_domain"} == set(shipped["extra"]) - {"training_domain"}
        assert (state["format"], state["objective"]) == (shipped["format"], shipped["objective"])
    start = torch.load(init, weights_only=True)["model"]
    assert any(not torch.equal(v, start[k]) for k, v in state["model"].items())  # it trained

    abstraction = LearnedAbstraction(init, segmentation_checkpoint=path)
    assert abstraction.segmentation_width_px == 64  # the training width
    for k, v in load_network(path).state_dict().items():
        assert torch.equal(abstraction.seg_net.state_dict()[k].float(), v), k
    rgb = np.random.default_rng(0).integers(0, 256, (48, 64, 3), dtype=np.uint8)
    label = abstraction.predict(rgb)[1]
    assert torch.equal(label, LearnedAbstraction(path).predict(rgb)[1])  # the label map is its own

    record = json.loads((out / "training.json").read_text())
    assert (record["objective"], record["status"], record["samples_seen"]) == ("segmentation", "finished", 8)
    assert record["checkpoint"] == "segmentation_net.pt" and record["boundary_weight"] == 4.0
    assert record["init_weights"]["path"] == str(init) and record["lr"] == 3e-4
    assert record["training_stream"]["stream_seed"] == 2000
    assert [v["step"] for v in record["validation"]] == [0, 4]  # the warm start, the end
    for v in record["validation"]:
        assert 0.0 <= v["iou"] <= 1.0 and 0.0 <= v["iou_class"] <= 1.0 and v["coord_error_mm_median"] is None
        assert "boundary_px" in v and v["frames"] == 1
    assert record["validation_curve"] == "validation.png" and (out / "validation.png").stat().st_size > 1000


@pytest.mark.slow
@pytest.mark.gl
@needs_models
def test_cli_segmentation_run_stopped_by_sigterm_and_resumed_equals_an_uninterrupted_one(tmp_path, monkeypatch):
    """SIGTERM after step 2 of 4 (last.pt saved, exit 143), then --resume: the same weights as 4 straight steps."""
    import os
    import signal

    init = _init_checkpoint(tmp_path)
    assert _train_segmentation(tmp_path / "full", init) == 0
    step = SegmentationTrainer.step

    def step_then_sigterm(self):
        terms = step(self)
        if self.step_count == 2:
            os.kill(os.getpid(), signal.SIGTERM)  # caught by bench train-descriptors: it stops after this step
        return terms

    monkeypatch.setattr(SegmentationTrainer, "step", step_then_sigterm)
    with pytest.raises(SystemExit) as stopped:
        _train_segmentation(tmp_path / "part", init)
    assert stopped.value.code == 143
    assert torch.load(tmp_path / "part" / "last.pt", weights_only=True)["step"] == 2
    assert not (tmp_path / "part" / "segmentation_net.pt").exists()
    monkeypatch.setattr(SegmentationTrainer, "step", step)
    assert _train_segmentation(tmp_path / "part", init, "--resume") == 0
    full, resumed = (torch.load(tmp_path / d / "last.pt", weights_only=True) for d in ("full", "part"))
    assert resumed["step"] == full["step"] == 4
    assert [h["lr"] for h in resumed["history"]] == [h["lr"] for h in full["history"]]
    assert [h["total"] for h in resumed["history"]] == [h["total"] for h in full["history"]]
    for k, v in full["model"].items():
        assert torch.equal(v, resumed["model"][k]), k
