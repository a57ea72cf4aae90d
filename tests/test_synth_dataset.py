"""End-to-end bench synth: a tiny rendered dataset read back by the project's YCB-Video reader."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
import torch
import trimesh
from scipy.spatial import cKDTree

import bench.synth as synth
from bench.datasets import YCBVideo
from bench.errors import InputError
from bench.paths import models_dir
from bench.synth import writer
from refiner.geometry import is_rotation, quat_to_rot

pytestmark = pytest.mark.gl
torch.set_num_threads(1)

MODELS = models_dir()
W, H = 320, 240


def _files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def dataset(tmp_path_factory, ycbv_models) -> Path:
    out = tmp_path_factory.mktemp("synth") / "a"
    return synth.generate(
        out, scenes=1, frames_per_scene=2, seed=3, width=W, height=H, models_root=MODELS, preview=True, progress=False
    )


def test_layout_and_manifest(dataset):
    info = json.loads((dataset / "arc6d_synth.json").read_text())
    assert info["synthetic"] is True and info["generator_version"] == synth.GENERATOR_VERSION
    assert info["models_root"] == str(MODELS.resolve()) and info["seed"] == 3
    assert "statement" in info["init_error_model"]["poses"]
    files = _files(dataset)
    del files["arc6d_synth.json"]
    assert files == info["sha256"]  # every written file is listed with its hash, nothing else exists
    assert (dataset / "image_sets/keyframe.txt").read_text().split() == ["9048/000001", "9048/000002"]
    assert len((dataset / "image_sets/classes.txt").read_text().split()) == 21
    generated = {p.parent.name for p in (dataset / "models").glob("*/texture_map.png")}
    assert generated and not generated & {
        "011_banana",
        "037_scissors",
        "040_large_marker",
        "051_large_clamp",
        "061_foam_brick",
    }


def test_read_back_with_the_reader(dataset):
    ds = YCBVideo(dataset)
    assert ds.synthetic and len(ds) == 2 and ds.models_root == MODELS.resolve()
    fr = ds.frame(0)
    assert fr.key == "9048/000001" and fr.has_images() and fr.factor_depth == 10000
    assert np.allclose(fr.K, [[1066.778 / 2, 0, 312.9869 / 2], [0, 1067.487 / 2, 241.3109 / 2], [0, 0, 1]])
    assert 3 <= len(fr.objects) <= 6 and len({o.class_id for o in fr.objects}) == len(fr.objects)
    colour, depth, label = fr.color(), fr.depth_m(), fr.label()
    assert colour.shape == (H, W, 3) and colour.dtype == np.uint8 and colour.std() > 10
    assert depth.shape == (H, W) and (depth > 0).mean() > 0.9  # the table gives depth almost everywhere
    assert set(np.unique(label)) - {0} <= {o.class_id for o in fr.objects}
    meta = scipy.io.loadmat(fr.meta_path)
    for j, o in enumerate(fr.objects):
        assert is_rotation(o.T_cam_obj[:3, :3])
        uv = fr.K @ o.T_cam_obj[:3, 3]
        assert np.allclose(meta["center"][j], uv[:2] / uv[2])


def test_labels_and_depth_agree_with_the_posed_models(dataset):
    """Depth of class-c pixels back-projects onto model c at its GT pose (labels, depth and poses consistent)."""
    ds = YCBVideo(dataset)
    for i in range(len(ds)):
        fr = ds.frame(i)
        depth, label = fr.depth_m(), fr.label()
        for o in fr.objects:
            v, u = np.nonzero((label == o.class_id) & (depth > 0))
            if len(u) < 50:
                continue
            z = depth[v, u]
            cam = np.stack([(u - fr.K[0, 2]) * z / fr.K[0, 0], (v - fr.K[1, 2]) * z / fr.K[1, 1], z], axis=1)
            obj = (cam - o.T_cam_obj[:3, 3]) @ o.T_cam_obj[:3, :3]
            verts = np.asarray(trimesh.load(ds.mesh_path(o.class_id), force="mesh", process=False).vertices)
            dist, _ = cKDTree(verts).query(obj)
            assert np.median(dist) < 0.003, (o.class_id, np.median(dist))
            assert np.mean(dist < 0.01) > 0.95, (o.class_id, np.mean(dist < 0.01))


def test_labels_match_a_gbuffer_render_of_the_meta_poses(dataset):
    from refiner.gbuffer import GBufferRenderer
    from refiner.mesh import load_mesh

    ds = YCBVideo(dataset)
    fr = ds.frame(1)
    meshes = [load_mesh(ds.mesh_path(o.class_id)) for o in fr.objects]
    gb = GBufferRenderer(W, H).render(meshes, np.stack([o.T_cam_obj for o in fr.objects]), fr.K)
    expected = np.concatenate([[0], [o.class_id for o in fr.objects]]).astype(np.uint8)[gb.inst]
    label = fr.label()
    assert (label > 0).sum() > 500
    assert np.mean(label == expected) > 0.999  # the table never occludes objects resting on it


def test_init_files_follow_the_toolbox_format(dataset):
    ds = YCBVideo(dataset)
    for i in range(len(ds)):
        fr = ds.frame(i)
        m = scipy.io.loadmat(dataset / "results_PoseCNN_RSS2018" / f"{fr.index:06d}.mat")
        rois, poses, poses_icp = m["rois"], m["poses"], m["poses_icp"]
        assert rois.shape[1] == 6 and poses.shape == (len(rois), 7) and poses_icp.shape == (len(rois), 7)
        assert len(rois) <= len(fr.objects)
        gt = {o.class_id: o.T_cam_obj for o in fr.objects}
        for roi, p, q in zip(rois, poses, poses_icp):
            assert int(roi[1]) in gt and roi[2] <= roi[4] and roi[3] <= roi[5]
            assert np.isclose(np.linalg.norm(p[:4]), 1) and np.isclose(np.linalg.norm(q[:4]), 1)
            T = gt[int(roi[1])]
            assert np.linalg.norm(q[4:] - T[:3, 3]) < np.linalg.norm(p[4:] - T[:3, 3]) + 0.05
            assert is_rotation(quat_to_rot(p[:4]))


def test_same_seed_is_byte_identical_other_seed_differs(dataset, tmp_path):
    again = synth.generate(
        tmp_path / "b",
        scenes=1,
        frames_per_scene=2,
        seed=3,
        width=W,
        height=H,
        models_root=MODELS,
        preview=True,
        progress=False,
    )
    assert _files(again) == _files(dataset)
    other = synth.generate(
        tmp_path / "c", scenes=1, frames_per_scene=1, seed=4, width=W, height=H, models_root=MODELS, progress=False
    )
    a, b = _files(dataset), _files(other)
    assert a["data/9048/000001-color.png"] != b["data/9048/000001-color.png"]
    assert a["data/9048/000001-meta.mat"] != b["data/9048/000001-meta.mat"]


def test_preview_is_a_contact_sheet(dataset):
    import cv2
    from PIL import Image

    img = cv2.imread(str(dataset / "preview.png"))
    assert img is not None and img.shape[1] == 3 * 320 and img.shape[0] >= 2 * 160 + 52
    assert img[:, 320:640].std() > 10 and img[:, 640:].std() > 10  # label colours and depth are not blank
    title = Image.open(dataset / "preview.png").text["Description"]  # the stamp drawn in the title band
    assert title.startswith("SYNTHETIC data") and "seed 3" in title
    assert img[:20].std() > 5  # the title band is not blank


def test_mat_files_are_deterministic_and_readable(tmp_path):
    fields = {"poses": np.arange(12.0).reshape(3, 4, 1), "cls_indexes": np.array([[5]], np.uint8)}
    a, b = writer.encode_mat(fields), writer.encode_mat(fields)
    assert a == b and a.startswith(writer.MAT_HEADER_TEXT)
    writer.write_bytes(tmp_path / "x.mat", a)
    back = scipy.io.loadmat(tmp_path / "x.mat")
    assert np.array_equal(back["poses"], fields["poses"]) and back["cls_indexes"][0, 0] == 5
    assert not list(tmp_path.glob(".*tmp*"))  # no temporary file left behind


def test_bad_parameters_and_missing_models_raise_input_error(tmp_path, monkeypatch):
    with pytest.raises(InputError, match="--scenes"):
        synth.generate(tmp_path / "x", scenes=0, frames_per_scene=1, seed=0, models_root=MODELS)
    with pytest.raises(InputError, match="models"):
        synth.generate(tmp_path / "x", scenes=1, frames_per_scene=1, seed=0, models_root=tmp_path / "nope")
    monkeypatch.setenv("ARC6D_MODELS", str(tmp_path / "nope"))
    with pytest.raises(InputError, match="ARC6D_MODELS"):
        synth.ensure_default_dataset(tmp_path / "cache")


def test_ensure_default_dataset_generates_once_and_on_version_change(tmp_path, monkeypatch, ycbv_models):
    monkeypatch.setenv("ARC6D_MODELS", str(MODELS))
    monkeypatch.setattr(
        synth, "DEFAULT_DATASET", dict(scenes=1, frames_per_scene=1, seed=0, split="test", width=64, height=48)
    )
    root = synth.ensure_default_dataset(tmp_path)
    assert root == tmp_path / f"synth-mini-v{synth.GENERATOR_VERSION}"
    manifest = root / "arc6d_synth.json"
    stamp = manifest.stat().st_mtime_ns
    assert synth.ensure_default_dataset(tmp_path) == root and manifest.stat().st_mtime_ns == stamp  # cached
    info = json.loads(manifest.read_text())
    info["generator_version"] = -1
    manifest.write_text(json.dumps(info))
    synth.ensure_default_dataset(tmp_path)
    assert json.loads(manifest.read_text())["generator_version"] == synth.GENERATOR_VERSION


def test_cli_writes_a_dataset_and_rejects_bad_options(tmp_path, capsys, monkeypatch, ycbv_models):
    from bench.cli import main

    monkeypatch.setenv("ARC6D_MODELS", str(MODELS))
    out = tmp_path / "cli"
    assert (
        main(
            [
                "synth",
                "--out",
                str(out),
                "--scenes",
                "1",
                "--frames-per-scene",
                "1",
                "--width",
                "64",
                "--height",
                "48",
                "--seed",
                "2",
                "--split",
                "train",
                "--preview",
            ]
        )
        == 0
    )
    assert (out / "preview.png").is_file() and (out / "data/9001/000001-color.png").is_file()
    assert main(["synth", "--out", str(out), "--scenes", "0"]) == 2
    assert "--scenes" in capsys.readouterr().err


def test_cli_refuses_a_used_folder_unless_overwrite(tmp_path, capsys, monkeypatch, ycbv_models):
    from bench.cli import main

    monkeypatch.setenv("ARC6D_MODELS", str(MODELS))
    out = tmp_path / "used"
    args = ["synth", "--out", str(out), "--scenes", "1", "--frames-per-scene", "1", "--width", "64", "--height", "48"]
    assert main(args + ["--preview"]) == 0
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "--overwrite" in err[0]
    assert (out / "preview.png").is_file()  # refused: nothing touched
    assert main(args + ["--overwrite"]) == 0
    assert not (out / "preview.png").exists()  # cleared first: no stale preview of the earlier run
    assert (out / "arc6d_synth.json").is_file()


def test_scene_ids_collide_with_no_real_ycbv_scene(dataset):
    """Synthetic keys never name a real YCB-Video scene (0000-0091), so a synthetic pose file cannot be scored
    against the real ground truth by accident."""
    from data_manifests import load_manifest, manifest_path

    m = load_manifest()
    real_keys = set(manifest_path(m["keyframes_file"]).read_text().split())
    synth_keys = (dataset / "image_sets/keyframe.txt").read_text().split()
    assert synth_keys and not set(synth_keys) & real_keys
    ids = {synth.dataset.scene_id(split, s) for split in ("test", "train") for s in range(200)}
    assert not ids & set(range(92))
