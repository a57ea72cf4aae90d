"""bench.datasets: YCB-Video reader on small files written here, and on ../shared/ycbv."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from bench.datasets import YCBVideo, resolve_data_root
from bench.datasets.ycbv_write import write_meta_mat
from bench.errors import InputError
from refiner.geometry import axis_angle_to_rot, make_T

K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1.0]])
CLASSES = ["002_master_chef_can", "003_cracker_box", "004_sugar_box"]


def _pose(angle: float, t) -> np.ndarray:
    return make_T(axis_angle_to_rot(np.array([0.3, -0.5, 0.8]), angle), np.asarray(t, dtype=float))


def make_dataset(root: Path, keys=("0048/000001", "0048/000002", "0060/000001"), with_models=True) -> Path:
    """Tiny dataset: 3 classes, keyframes with 3, 1 and 2 objects."""
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text("\n".join(CLASSES) + "\n")
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(keys) + "\n")
    objects = [[1, 2, 3], [2], [3, 1]]
    for n, (key, ids) in enumerate(zip(keys, objects)):
        T = np.stack([_pose(0.1 * (n + j), [0.01 * j, -0.02, 0.8 + 0.1 * j]) for j in range(len(ids))])
        write_meta_mat(root / "data" / f"{key}-meta.mat", ids, T, K)
    if with_models:
        for i, name in enumerate(CLASSES):
            d = root / "models" / name
            d.mkdir(parents=True)
            pts = np.random.default_rng(i).normal(scale=0.05, size=(20, 3))
            np.savetxt(d / "points.xyz", pts, fmt="%.6f")
    return root


@pytest.fixture
def tiny(tmp_path) -> Path:
    return make_dataset(tmp_path / "ds")


def test_reads_frames_with_three_and_one_objects(tiny):
    ds = YCBVideo(tiny)
    assert len(ds) == 3 and ds.class_names == CLASSES and not ds.synthetic
    f = ds.frame(0)
    assert f.key == "0048/000001" and f.index == 0 and f.video == 48
    assert [o.class_id for o in f.objects] == [1, 2, 3]
    np.testing.assert_allclose(f.objects[2].T_cam_obj, _pose(0.2, [0.02, -0.02, 1.0]), atol=1e-12)
    np.testing.assert_allclose(f.K, K)
    assert f.factor_depth == 10000.0
    g = ds.frame("0048/000002")
    assert g.index == 1 and [o.class_id for o in g.objects] == [2]
    assert g.meta_path == tiny / "data" / "0048" / "000002-meta.mat"
    assert (g.color_path, g.depth_path, g.label_path) == tuple(
        tiny / "data" / "0048" / f"000002-{kind}" for kind in ("color.png", "depth.png", "label.png")
    )


def test_single_object_pose_stored_as_3x4(tiny):
    path = tiny / "data" / "0048" / "000002-meta.mat"
    T = _pose(0.7, [0.1, 0.2, 0.9])
    scipy.io.savemat(
        str(path),
        {
            "cls_indexes": np.array([[3]], np.uint8),
            "poses": T[:3, :],
            "intrinsic_matrix": K,
            "factor_depth": np.array([[10000]]),
        },
    )
    f = YCBVideo(tiny).frame(1)
    assert [o.class_id for o in f.objects] == [3]
    np.testing.assert_allclose(f.objects[0].T_cam_obj, T, atol=1e-12)


def test_small_rotation_error_is_reorthonormalised(tiny):
    path = tiny / "data" / "0048" / "000002-meta.mat"
    T = _pose(0.7, [0.1, 0.2, 0.9])
    T[:3, :3] += 1e-5 * np.arange(9).reshape(3, 3)
    write_meta_mat(path, [2], T[None], K)
    R = YCBVideo(tiny).frame(1).objects[0].T_cam_obj[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, T[:3, :3], atol=1e-4)


def test_missing_intrinsics_fall_back_to_manifest_camera(tiny):
    path = tiny / "data" / "0060" / "000001-meta.mat"
    scipy.io.savemat(str(path), {"cls_indexes": np.array([[1]], np.uint8), "poses": _pose(0.1, [0, 0, 1])[:3, :]})
    f = YCBVideo(tiny).frame(2)
    assert f.K[0, 0] == pytest.approx(1077.836) and f.K[1, 2] == pytest.approx(279.6921)  # second camera (video >= 60)
    assert f.factor_depth == 10000.0


def test_model_points_are_cached_and_mesh_path(tiny):
    ds = YCBVideo(tiny)
    p = ds.model_points(2)
    assert p.shape == (20, 3) and p.dtype == np.float64
    assert ds.model_points(2) is p
    assert ds.mesh_path(3) == tiny / "models" / "004_sugar_box" / "textured.obj"


def test_synthetic_marker_and_models_root(tmp_path):
    models = make_dataset(tmp_path / "real") / "models"
    synth = make_dataset(tmp_path / "synth", with_models=False)
    (synth / "arc6d_synth.json").write_text(json.dumps({"models_root": "../real/models"}))
    ds = YCBVideo(synth)
    assert ds.synthetic
    np.testing.assert_array_equal(ds.model_points(1), np.loadtxt(models / CLASSES[0] / "points.xyz"))
    assert ds.mesh_path(1) == (models / CLASSES[0] / "textured.obj").resolve()


def test_subset_keyframe_list_keeps_canonical_index(tiny, tmp_path):
    sub = tmp_path / "sub.txt"
    sub.write_text("0060/000001\n")
    ds = YCBVideo(tiny, keyframes=sub)
    assert len(ds) == 1 and ds.frame(0).index == 2


def test_subset_key_absent_from_the_root_list_is_an_error(tiny, tmp_path):
    """It used to get its position in the subset list, i.e. read another keyframe's result file."""
    sub = tmp_path / "sub.txt"
    sub.write_text("0060/000001\n0048/000009\n")
    with pytest.raises(InputError, match="'0048/000009' .1 of 2 listed. is not in .*keyframe.txt") as err:
        YCBVideo(tiny, keyframes=sub)
    assert err.value.path == str(sub)


@pytest.mark.parametrize("which", ["root", "subset"])
def test_duplicate_keyframe_is_an_error(tiny, tmp_path, which):
    """A repeated key used to shift the result-file numbers of the frames after it (or score a frame twice)."""
    path = tiny / "image_sets" / "keyframe.txt" if which == "root" else tmp_path / "sub.txt"
    path.write_text("0048/000001\n0048/000002\n0048/000001\n0060/000001\n")
    with pytest.raises(InputError, match="line 3: keyframe '0048/000001' repeats line 1") as err:
        YCBVideo(tiny, keyframes=None if which == "root" else path)
    assert err.value.path == str(path)


def test_keyframe_list_bom_accepted_and_non_utf8_rejected(tiny):
    path = tiny / "image_sets" / "keyframe.txt"
    path.write_bytes(b"\xef\xbb\xbf0048/000001\r\n0048/000002\r\n0060/000001\r\n")
    assert YCBVideo(tiny).keys == ["0048/000001", "0048/000002", "0060/000001"]
    path.write_bytes(b"0048/000001\n\xff\xfe0048/000002\n")
    with pytest.raises(InputError, match="keyframe list is not UTF-8 text .byte 12") as err:
        YCBVideo(tiny)
    assert err.value.path == str(path)


def test_images_absent_raise_input_error_naming_file(tiny):
    f = YCBVideo(tiny).frame(0)
    assert not f.has_images()
    for read, suffix in [(f.color, "color.png"), (f.depth_m, "depth.png"), (f.label, "label.png")]:
        with pytest.raises(InputError, match=suffix):
            read()


def test_images_read_and_corrupt(tiny):
    import cv2

    f = YCBVideo(tiny).frame(0)
    bgr = np.zeros((4, 5, 3), np.uint8)
    bgr[..., 0] = 200  # blue in OpenCV order
    cv2.imwrite(str(f.color_path), bgr)
    cv2.imwrite(str(f.depth_path), np.full((4, 5), 5000, np.uint16))
    cv2.imwrite(str(f.label_path), np.full((4, 5), 3, np.uint8))
    assert f.has_images()
    rgb = f.color()
    assert rgb.shape == (4, 5, 3) and rgb[0, 0, 2] == 200 and rgb[0, 0, 0] == 0
    assert f.color_size() == (5, 4)  # (width, height), from the PNG header
    np.testing.assert_allclose(f.depth_m(), 0.5)
    assert f.depth_m().dtype == np.float32
    assert (f.label() == 3).all()
    f.color_path.write_bytes(b"not a png")
    with pytest.raises(InputError, match="corrupt"):
        f.color()
    with pytest.raises(InputError, match="corrupt"):
        f.color_size()


def _write_raw(tiny: Path, **fields) -> Path:
    path = tiny / "data" / "0048" / "000002-meta.mat"
    base = {
        "cls_indexes": np.array([[2]], np.uint8),
        "poses": _pose(0.3, [0, 0, 1])[:3, :],
        "intrinsic_matrix": K,
        "factor_depth": np.array([[10000]]),
    }
    base.update(fields)
    scipy.io.savemat(str(path), {k: v for k, v in base.items() if v is not None})
    return path


@pytest.mark.parametrize(
    "fields, field, message",
    [
        ({"poses": None}, "poses", "missing"),
        ({"cls_indexes": None}, "cls_indexes", "missing"),
        ({"poses": np.full((3, 4), np.nan)}, "poses", "NaN"),
        ({"poses": np.hstack([2 * np.eye(3), np.zeros((3, 1))])}, "poses", "orthonormal"),
        ({"poses": np.hstack([np.diag([1.0, 1, -1]), np.zeros((3, 1))])}, "poses", "det"),
        ({"cls_indexes": np.array([[4]], np.uint8)}, "cls_indexes", "unknown class id 4"),
        ({"cls_indexes": np.array([[0]], np.uint8)}, "cls_indexes", "unknown class id 0"),
        ({"cls_indexes": np.array([[1], [2]], np.uint8)}, "poses", "shape"),
        ({"intrinsic_matrix": np.eye(2)}, "intrinsic_matrix", "3x3"),
    ],
)
def test_bad_meta_fields_name_file_and_field(tiny, fields, field, message):
    path = _write_raw(tiny, **fields)
    with pytest.raises(InputError, match=message) as err:
        YCBVideo(tiny).frame(1)
    assert err.value.path == str(path) and err.value.field == field


def test_corrupt_and_missing_meta(tiny):
    path = tiny / "data" / "0048" / "000002-meta.mat"
    path.write_bytes(b"MATLAB 5.0 but truncated")
    with pytest.raises(InputError, match="corrupt") as err:
        YCBVideo(tiny).frame(1)
    assert err.value.path == str(path)
    path.unlink()
    ds = YCBVideo(tiny)  # construction is lazy: no frame is read
    with pytest.raises(InputError, match="not found") as err:
        ds.frame(1)
    assert err.value.path == str(path)
    with pytest.raises(InputError, match="1 of 3") as err:
        ds.validate()
    assert err.value.path == str(path)


def test_bad_lists_and_root(tmp_path, tiny):
    with pytest.raises(InputError, match="not a directory"):
        YCBVideo(tmp_path / "nope")
    (tiny / "image_sets" / "keyframe.txt").write_text("0048/000001\nbogus\n")
    with pytest.raises(InputError, match="line 2") as err:
        YCBVideo(tiny)
    assert err.value.path.endswith("keyframe.txt")
    (tiny / "image_sets" / "classes.txt").unlink()
    with pytest.raises(InputError, match="class list not found"):
        YCBVideo(tiny)


def test_missing_model_points(tiny):
    (tiny / "models" / CLASSES[1] / "points.xyz").unlink()
    ds = YCBVideo(tiny)
    with pytest.raises(InputError, match="points.xyz"):
        ds.model_points(2)
    with pytest.raises(InputError, match="points.xyz"):
        ds.validate()
    with pytest.raises(InputError, match="unknown class id 9"):
        ds.model_points(9)


def test_resolve_data_root(tiny, tmp_path):
    assert resolve_data_root(tiny) == tiny
    with pytest.raises(InputError, match="not a directory"):
        resolve_data_root(tmp_path / "missing")


def test_shared_ycbv_reads_like_the_readme(ycbv_root):
    ds = YCBVideo(ycbv_root)
    assert len(ds) == 2949 and len(ds.class_names) == 21 and not ds.synthetic
    ds.validate()
    first, last = ds.frame(0), ds.frame(len(ds) - 1)
    assert first.key == "0048/000001" and [o.class_id for o in first.objects] == [1, 6, 14, 19, 20]
    assert last.index == 2948 and last.key.startswith("0059/")
    assert ds.model_points(1).shape == (2620, 3) and ds.model_points(2).shape == (2621, 3)
    for o in first.objects:
        R = o.T_cam_obj[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert 0.3 < o.T_cam_obj[2, 3] < 2.0  # objects lie in front of the camera


def test_real_frame_with_images(tmp_path, shared_dir, ycbv_root):
    """One of the two public real YCB-Video frames (sequence unknown), linked into a one-frame layout."""
    src = shared_dir / "ycbv_public" / "6DoF-Pose-Visualization" / "data"
    root = tmp_path / "real"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text((ycbv_root / "image_sets" / "classes.txt").read_text())
    (root / "image_sets" / "keyframe.txt").write_text("0000/000001\n")
    (root / "data" / "0000").mkdir(parents=True)
    for suffix in ("color.png", "depth.png", "label.png", "meta.mat"):
        (root / "data" / "0000" / f"000001-{suffix}").symlink_to(src / f"000001-{suffix}")
    f = YCBVideo(root).frame(0)
    assert f.has_images()
    rgb, depth, label = f.color(), f.depth_m(), f.label()
    assert rgb.shape == (480, 640, 3) and rgb.dtype == np.uint8
    assert depth.shape == (480, 640) and 0.2 < np.median(depth[depth > 0]) < 3.0
    ids = {o.class_id for o in f.objects}
    assert set(np.unique(label)) - {0} <= ids and len(ids) == 3
    np.testing.assert_allclose(f.K[0, 0], 1066.778)
