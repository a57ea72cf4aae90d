"""The texture abstraction: texture colours on the meshes, the colour image as A_O, masks segmented at the poses,
refinement in rounds; the default abstraction on real frames."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from real_frames_copy import real_frames_copy

from refiner.abstraction.segmentation import MaskRefinement
from refiner.abstraction.texture import (
    FEATURE_LOW,
    PoseSegmentation,
    colour_features,
    colour_observation,
    match_colour_gain,
    segment_at_poses,
    texture_vertex_features,
)

torch.set_num_threads(1)
SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "ycbv_real"
MODELS = SHARED / "ycbv" / "models"
needs_real = pytest.mark.skipif(
    not (REAL / "data" / "0000").is_dir() or not MODELS.is_dir(),
    reason="needs ../shared/ycbv_real and ../shared/ycbv/models",
)


def test_colour_features_map_into_the_feature_range():
    x = np.array([[0.0, 0.5, 1.0], [-1.0, 2.0, 0.25]])
    f = colour_features(x)
    assert f.dtype == np.float32
    np.testing.assert_allclose(f[0], [FEATURE_LOW, FEATURE_LOW + 0.5 * (1 - FEATURE_LOW), 1.0], atol=1e-6)
    np.testing.assert_allclose(f[1, :2], [FEATURE_LOW, 1.0], atol=1e-6)  # clipped


def test_texture_vertex_features_sample_the_texture_at_the_uv():
    """A texture red on the left half and blue on the right: vertices far from the border get the pure colours
    (OBJ's v axis points up, so v = 0.9 is the top row), a vertex on the border a blend."""
    tex = np.zeros((256, 256, 3), np.uint8)
    tex[:, :128] = (255, 0, 0)
    tex[:, 128:] = (0, 0, 255)
    tex[:16, :128] = (0, 255, 0)  # a green strip along the top of the left half
    uv = np.array([[0.1, 0.5], [0.9, 0.5], [0.5, 0.5], [0.1, 0.99]], np.float32)
    f = texture_vertex_features(uv, tex)
    red, blue, green = colour_features(np.eye(3)[0]), colour_features(np.eye(3)[2]), colour_features(np.eye(3)[1])
    np.testing.assert_allclose(f[0], red, atol=0.02)
    np.testing.assert_allclose(f[1], blue, atol=0.02)
    assert 0.3 < f[2, 0] < 0.9 and 0.3 < f[2, 2] < 0.9  # the border blends the two halves
    assert f[3, 1] > 0.6 and np.linalg.norm(f[3] - green) < np.linalg.norm(f[3] - red)
    with pytest.raises(ValueError, match="uint8"):
        texture_vertex_features(uv, tex.astype(np.float32))


def test_colour_observation_is_the_mapped_blurred_image():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (40, 50, 3), dtype=np.uint8)
    a = colour_observation(rgb, 0.0)
    assert a.shape == (3, 40, 50) and a.dtype == torch.float32
    np.testing.assert_allclose(a.permute(1, 2, 0).numpy(), colour_features(rgb / 255.0), atol=1e-6)
    blurred = colour_observation(rgb, 2.0)
    assert float(blurred.std()) < float(a.std()) * 0.5  # blurring noise lowers its contrast
    assert float(blurred.min()) >= FEATURE_LOW - 1e-6 and float(blurred.max()) <= 1.0 + 1e-6


def test_match_colour_gain_undoes_an_exposure_and_white_balance_change():
    """The texture's colours seen through a per-channel gain (0.5, 0.8, 1.2) come back to the texture's inside
    the object's mask; outside every mask A_O is 0; an object with too few shared pixels keeps its colours."""
    rng = np.random.default_rng(2)
    texture = rng.uniform(0.1, 0.7, (60, 80, 3)).astype(np.float32)
    rendered = colour_features(texture)
    inst = np.zeros((60, 80), np.int32)
    inst[10:50, 10:70] = 1
    inst[0:3, 0:3] = 2  # 9 pixels: below MIN_GAIN_PIXELS
    seen = torch.from_numpy(colour_features(texture * np.array([0.5, 0.8, 1.2], np.float32))).permute(2, 0, 1)
    out = match_colour_gain(seen, inst, rendered, inst).permute(1, 2, 0).numpy()
    np.testing.assert_allclose(out[inst == 1], rendered[inst == 1], atol=1e-4)
    np.testing.assert_allclose(out[inst == 2], seen.permute(1, 2, 0).numpy()[inst == 2], atol=1e-6)
    assert not out[inst == 0].any()


def _square_scene(shift_px: int):
    """A red square on a noisy grey background, and an instance map of the same square ``shift_px`` off."""
    rng = np.random.default_rng(1)
    rgb = np.clip(rng.normal(110, 12, (160, 200, 3)), 0, 255).astype(np.uint8)
    truth = np.zeros((160, 200), bool)
    truth[50:110, 60:120] = True
    rgb[truth] = (200, 30, 30)
    inst = np.zeros((160, 200), np.int32)
    inst[50 + shift_px : 110 + shift_px, 60 + shift_px : 120 + shift_px] = 1
    return rgb, truth, inst


def _iou(a, b):
    return (a & b).sum() / (a | b).sum()


def test_segment_at_poses_finds_the_object_around_a_wrong_pose():
    rgb, truth, inst = _square_scene(12)
    out = segment_at_poses(rgb, inst, np.array([0]), MaskRefinement(iterations=3, sure_object_px=9, band_px=41))
    before, after = _iou(inst > 0, truth), _iou(out == 1, truth)
    assert before < 0.5 and after > 0.75, (before, after)  # the certain core of a shifted mask holds background


def test_segment_at_poses_separates_neighbouring_objects():
    """A red and a blue square side by side, both rendered 6 px off: each object gets its own square, the other
    object's rendered pixels are background to it."""
    rgb, truth, _ = _square_scene(0)
    rgb[50:110, 90:120] = (30, 30, 200)
    inst = np.zeros(truth.shape, np.int32)
    inst[56:116, 66:96] = 1
    inst[56:116, 96:126] = 2
    settings = MaskRefinement(iterations=3, sure_object_px=5, band_px=31)
    out = segment_at_poses(rgb, inst, np.array([1, 0]), settings)
    red, blue = np.zeros_like(truth), np.zeros_like(truth)
    red[50:110, 60:90] = True
    blue[50:110, 90:120] = True
    for i, square in ((1, red), (2, blue)):  # the render's IoU is 0.56 for both
        assert _iou(out == i, square) > max(0.66, _iou(inst == i, square) + 0.1), (i, _iou(out == i, square))
    assert (out[red] == 2).mean() < 0.02 and (out[blue] == 1).mean() < 0.15
    empty = segment_at_poses(rgb, np.zeros_like(inst), np.array([0]), settings)
    assert not empty.any()  # an object the render does not show gets no pixels


def test_round_iterations_split_the_iteration_count():
    s = PoseSegmentation()
    assert s.rounds == 3 and s.round_iterations(50) == [17, 17, 16] and sum(s.round_iterations(7)) == 7
    assert s.round_iterations(2) == [1, 1] and s.round_iterations(0) == [0]
    with pytest.raises(ValueError, match="rounds"):
        PoseSegmentation(rounds=0)


def test_the_default_abstraction_is_learned_on_synthetic_data_and_texture_on_real_frames(tmp_path):
    from bench.datasets.ycbv import SYNTH_MARKER
    from bench.runner import default_abstraction

    real, synth = tmp_path / "real", tmp_path / "synth"
    real.mkdir()
    synth.mkdir()
    (synth / SYNTH_MARKER).write_text("{}")
    assert default_abstraction() == "learned"  # the embedded synthetic benchmark
    assert default_abstraction(synth) == "learned"
    assert default_abstraction(real) == "texture"
    assert default_abstraction(real, checkpoint="net.pt") == "learned"  # a network the user chose


def test_texture_maps_enter_the_run_hash_and_a_missing_one_is_an_input_error(tmp_path):
    from PIL import Image

    from bench.abstractions import TextureFeatures
    from bench.errors import InputError

    paths = {c: tmp_path / f"{c}.png" for c in (1, 2)}
    for c, p in paths.items():
        Image.fromarray(np.full((8, 8, 3), 40 * c, np.uint8)).save(p)
    a = TextureFeatures(paths.__getitem__, [1, 2])
    before = a.describe()
    assert before["texture"]["segmentation"] == PoseSegmentation().describe()
    Image.fromarray(np.full((8, 8, 3), 7, np.uint8)).save(paths[2])
    os.utime(paths[2], ns=(1, 1))  # another mtime, so a cached digest cannot hide the change
    assert a.describe()["texture"]["maps_sha256"] != before["texture"]["maps_sha256"]
    paths[2].unlink()
    with pytest.raises(InputError):
        a.describe()


def test_dataset_texture_path_prefers_the_datasets_own_maps(tmp_path, monkeypatch):
    from bench.datasets.ycbv import YCBVideo
    from bench.errors import InputError

    root = tmp_path / "data"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text("002_master_chef_can\n003_cracker_box\n")
    (root / "image_sets" / "keyframe.txt").write_text("0000/000001\n")
    (root / "models" / "002_master_chef_can").mkdir(parents=True)
    own = root / "models" / "002_master_chef_can" / "texture_map.png"
    own.write_bytes(b"png")
    scans = tmp_path / "scans"
    (scans / "cracker_box").mkdir(parents=True)
    (scans / "cracker_box" / "texture_map.png").write_bytes(b"png")
    monkeypatch.setenv("ARC6D_TEXTURES", str(scans))
    ds = YCBVideo(root)
    assert ds.texture_path(1) == own
    assert ds.texture_path(2) == scans / "cracker_box" / "texture_map.png"
    (scans / "cracker_box" / "texture_map.png").unlink()
    with pytest.raises(InputError, match="no texture map for 003_cracker_box"):
        ds.texture_path(2)


@pytest.mark.gl
@pytest.mark.slow
@needs_real
def test_the_default_method_brings_real_frames_closer(tmp_path, capsys):
    """End to end on two real frames of the validation video without label images: the default abstraction on
    real frames is the texture one, and it halves the median ADD error of a 15 deg / 2 cm init on them (21 mm ->
    about 11 mm; it must get below 80 % of the init's)."""
    from bench.cli import main

    root = real_frames_copy(tmp_path / "real", 2, labels=False)
    out = tmp_path / "run"
    args = ["run", "--data-root", str(root), "--init", "perturbed:15,0.02", "--out", str(out)]
    rc = main([*args, "--workers", "1", "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    assert "texture abstraction" in captured.out + captured.err
    inst = pd.read_parquet(out / "instances.parquet")
    assert len(inst) == 6 and (inst["status"] == "ok").all() and (inst["iterations"] == 50).all()
    assert inst["add_refined"].median() < 0.8 * inst["add_init"].median(), inst[["add_init", "add_refined"]]
