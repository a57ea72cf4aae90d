"""scripts/real_frame_check.py: the real frames linked into a YCB-Video layout, read by the project's reader."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from bench.datasets import YCBVideo
from bench.errors import InputError

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "real_frame_check.py"


@pytest.fixture(scope="module")
def rfc():
    spec = importlib.util.spec_from_file_location("real_frame_check", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture()
def sources(shared_dir):
    return shared_dir / "ycbv_public" / "6DoF-Pose-Visualization" / "data", shared_dir / "ycbv"


def test_layout_reads_both_real_frames(tmp_path, rfc, sources):
    frames_dir, ycbv = sources
    root = rfc.build_real_layout(tmp_path / "real", frames_dir, ycbv)
    ds = YCBVideo(root)
    assert not ds.synthetic and ds.keys == ["0000/000001", "0000/000002"]
    assert ds.class_names[0] == "002_master_chef_can" and len(ds.class_names) == 21
    f1, f2 = ds.frame(0), ds.frame(1)
    assert f1.has_images() and f2.has_images()
    assert [o.class_id for o in f1.objects] == [8, 14, 21]
    assert [o.class_id for o in f2.objects] == [1, 3, 9, 11]
    assert f1.color().shape == (480, 640, 3)
    np.testing.assert_allclose(f2.K[1, 1], 1067.487)
    assert set(np.unique(f2.label())) - {0} <= {1, 3, 9, 11}
    assert ds.model_points(11).shape[1] == 3 and ds.mesh_path(11).is_file()
    linked = sorted((root / "data" / "0000").iterdir())
    assert len(linked) == 8 and all(p.is_symlink() for p in linked)  # links, never copies of ../shared


def test_missing_source_frame_names_the_file(tmp_path, rfc, sources):
    _, ycbv = sources
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(InputError) as exc:
        rfc.build_real_layout(tmp_path / "real", empty, ycbv)
    assert "000001-color.png" in str(exc.value)


def test_outline_is_the_mask_boundary(rfc):
    mask = np.zeros((20, 20), bool)
    mask[5:15, 5:15] = True
    ring = rfc.outline(mask, thickness=1)
    assert ring[5, 5] and ring[5, 10] and ring[14, 14]  # edge pixels
    assert not ring[10, 10] and not ring[0, 0]  # interior and background
    assert ring.sum() == 100 - 64  # 10x10 square minus its 8x8 interior


def test_object_errors_zero_at_gt_and_translation_only(rfc):
    pts = np.random.default_rng(0).normal(size=(50, 3)) * 0.05
    T = np.eye(4)
    T[:3, 3] = [0.0, 0.0, 0.8]
    e0 = rfc.object_errors(pts, T, T, symmetric=False)
    assert e0["add"] == pytest.approx(0) and e0["rot_deg"] == pytest.approx(0)
    T2 = T.copy()
    T2[0, 3] += 0.01
    e = rfc.object_errors(pts, T2, T, symmetric=True)
    assert e["add"] == pytest.approx(0.01) and e["trans"] == pytest.approx(0.01) and e["depth"] == pytest.approx(0)
    T3 = T.copy()
    T3[2, 3] -= 0.02
    assert rfc.object_errors(pts, T3, T, symmetric=False)["depth"] == pytest.approx(-0.02)  # nearer = negative
    assert e["add_s"] == e["adds"] <= e["add"] + 1e-12
