"""The realistic appearance of bench synth, the real-frame training source and the validation on real frames."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

import bench.synth as synth
from bench.coord_data import MixedSamples, RealFrameSamples, real_training_keys
from bench.datasets import YCBVideo
from bench.datasets.ycbv import texture_map_path
from bench.errors import InputError
from bench.paths import shared_dir
from bench.synth import realistic
from bench.synth.dataset import YCBV_CLASSES
from bench.synth.image_stats import FIGURES, frame_statistics, noise_sigma

torch.set_num_threads(1)

SHARED = shared_dir()
MODELS = SHARED / "ycbv" / "models"
REAL = SHARED / "ycbv_real"
pytestmark = pytest.mark.shared  # the real YCB-Video material (skipped where it is absent)


def test_every_class_has_a_real_texture():
    paths = [texture_map_path(MODELS, realistic.default_textures_root(), name) for name in YCBV_CLASSES]
    assert all(p.is_file() for p in paths)
    own = {p.parent.name for p in paths if p.parent.parent == MODELS}
    assert own == {"011_banana", "037_scissors", "040_large_marker", "051_large_clamp", "061_foam_brick"}


def test_a_missing_texture_is_one_input_error(tmp_path):
    with pytest.raises(InputError, match="no texture map for 002_master_chef_can"):
        texture_map_path(tmp_path, tmp_path, "002_master_chef_can")


def test_context_meshes_are_closed_and_sized():
    tex = np.zeros((4, 4, 3), np.uint8)
    box = realistic.box_mesh("b", (0.2, 0.1, 0.05), tex)
    assert np.allclose(box.vertices.min(axis=0), [-0.1, -0.05, 0]) and np.allclose(
        box.vertices.max(axis=0), [0.1, 0.05, 0.05]
    )
    cyl = realistic.cylinder_mesh("c", 0.03, 0.1, tex, segments=12)
    r = np.linalg.norm(cyl.vertices[:, :2], axis=1)
    assert r.max() == pytest.approx(0.03, abs=1e-6) and cyl.vertices[:, 2].max() == pytest.approx(0.1)
    import trimesh

    assert trimesh.Trimesh(box.vertices, box.faces).is_volume  # closed and consistently wound
    assert trimesh.Trimesh(cyl.vertices, cyl.faces, process=True).is_watertight


def test_camera_response_is_seeded_and_clips_highlights():
    rgb = np.full((48, 64, 3), 200, np.uint8)
    a = realistic.camera_response(rgb, np.random.default_rng(1))
    b = realistic.camera_response(rgb, np.random.default_rng(1))
    assert a.dtype == np.uint8 and a.shape == rgb.shape and np.array_equal(a, b)
    bright = [realistic.camera_response(rgb, np.random.default_rng(s)) for s in range(20)]
    assert max(float((im == 255).mean()) for im in bright) > 0.2  # some exposures clip the whites
    assert 1.0 < noise_sigma(a.astype(np.float32) @ np.float32([0.299, 0.587, 0.114])) < 8.0


def test_sensor_depth_drops_edges_and_keeps_flat_surfaces():
    depth = np.full((60, 80), 1.0, np.float32)
    depth[20:40, 30:50] = 0.7
    out = realistic.sensor_depth(depth, np.random.default_rng(0))
    assert (out[20:40, 29:31] == 0).all()  # the step's edge has no reading
    flat = out[45:, :20][out[45:, :20] > 0]
    assert len(flat) > 0.5 * 15 * 20 and np.abs(flat - 1.0).max() < 0.01


@pytest.mark.gl
def test_a_realistic_dataset_labels_only_the_objects(tmp_path):
    out = synth.generate(
        tmp_path / "r",
        scenes=1,
        frames_per_scene=1,
        seed=4,
        width=160,
        height=120,
        models_root=MODELS,
        progress=False,
        appearance="realistic",
    )
    info = json.loads((out / "arc6d_synth.json").read_text())
    assert info["appearance"] == "realistic" and info["parameters"]["camera_distance_m"] == [0.5, 1.2]
    ds = YCBVideo(out)
    frame = ds.frame(0)
    label = frame.label()
    present = set(np.unique(label)) - {0}
    assert present and present <= {o.class_id for o in frame.objects}
    assert (label == 0).mean() > 0.3  # desk, floor and distractors are background
    assert (frame.depth_m() == 0).mean() > 0.0  # the sensor model leaves holes
    textured = {p.parent.name for p in (out / "models").glob("*/texture_map.png")}
    assert textured == {YCBV_CLASSES[o.class_id - 1] for o in frame.objects} - {
        "011_banana",
        "037_scissors",
        "040_large_marker",
        "051_large_clamp",
        "061_foam_brick",
    }


def test_a_procedural_manifest_names_no_appearance(tmp_path):
    """The embedded synth-mini is procedural: its manifest (and so every file digest) is as before."""
    params = synth.dataset.SynthParams(1, 1, 0)
    assert params.appearance == "procedural"
    with pytest.raises(InputError, match="--appearance"):
        synth.dataset.SynthParams(1, 1, 0, appearance="photoreal").check()


def test_models_folder_stored_as_a_link_file_is_followed():
    ds = YCBVideo(REAL)
    assert ds.models_root == MODELS.resolve() and ds.mesh_path(1).is_file()


def test_real_frame_samples_carry_label_and_vertmap_targets():
    keys = real_training_keys(REAL, ["0001"])
    assert len(keys) == 20 and all(k.startswith("0001/") for k in keys)
    samples = RealFrameSamples(REAL, keys[:2], seed=0, width=160, height=120, augment=None)
    s = samples(3)
    assert s.rgb.shape == (120, 160, 3) and s.label.shape == (120, 160)
    assert set(np.unique(s.label)) <= {0, 1, 2, 3, 5}
    assert s.valid.any() and not s.valid[s.label == 0].any()
    inside = s.target[s.valid]
    assert inside.min() >= 0.0 and inside.max() <= 1.0 + 1e-6
    again = RealFrameSamples(REAL, keys[:2], seed=0, width=160, height=120, augment=None)(3)
    assert np.array_equal(again.rgb, s.rgb) and np.array_equal(again.label, s.label)


def test_real_videos_must_be_listed():
    with pytest.raises(InputError, match="--real-videos"):
        real_training_keys(REAL, ["0042"])


def test_mixed_samples_draw_the_real_fraction():
    mixed = MixedSamples(lambda: lambda i: "synthetic", lambda: lambda i: "real", 0.3, seed=5)
    drawn = [mixed(i) for i in range(2000)]
    assert abs(drawn.count("real") / 2000 - 0.3) < 0.04
    assert drawn == [mixed(i) for i in range(2000)]


def test_frame_statistics_name_every_figure():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    label = np.zeros((48, 64), np.uint8)
    label[10:20, 10:20] = 3
    stats = frame_statistics(rgb, label, np.ones((48, 64), np.float32), np.array([0.8]))
    assert set(stats) == set(FIGURES) and stats["object_distance_m"] == pytest.approx(0.8)
    assert stats["depth_missing"] == 0.0
