"""data_manifests: the shipped manifest matches ../shared, and its helpers."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest

import metrics
from bench.errors import InputError
from data_manifests import camera_for_video, file_sha256, load_manifest, manifest_path, tree_sha256


def _make_manifests_module(repo_dir: Path):
    spec = importlib.util.spec_from_file_location("make_manifests", repo_dir / "scripts" / "make_manifests.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_manifest_files_equal_a_regeneration_from_shared(repo_dir, shared_dir):
    files = _make_manifests_module(repo_dir).build(shared_dir)
    for name, text in files.items():
        assert manifest_path(name).read_text(encoding="utf-8") == text, f"{name} differs: run scripts/make_manifests.py"


def test_checksums_match_shared(shared_dir):
    lines = manifest_path("checksums.sha256").read_text().splitlines()
    assert len(lines) == 2 + 21
    for line in lines:
        digest, rel = line.split("  ", 1)
        assert file_sha256(shared_dir / rel) == digest, rel


def test_manifest_content():
    m = load_manifest()
    assert m["num_keyframes"] == 2949 == sum(m["scene_counts"].values())
    assert sorted(m["scene_counts"]) == [f"{s:04d}" for s in range(48, 60)]
    keys = manifest_path(m["keyframes_file"]).read_text().split()
    assert len(keys) == 2949 and keys[0] == "0048/000001"
    assert m["classes"] == manifest_path("classes.txt").read_text().split() and len(m["classes"]) == 21
    assert set(m["symmetric"]["posecnn"]) == set(metrics.POSECNN_SYMMETRIC)
    assert set(m["symmetric"]["bop"]) == set(metrics.BOP_SYMMETRIC)
    m["classes"].clear()
    assert len(load_manifest()["classes"]) == 21  # callers get a copy


def test_camera_per_video_range():
    K48, f = camera_for_video(48)
    K60, _ = camera_for_video(60)
    assert f == 10000.0 and K48[0, 0] == 1066.778 and K48[1, 2] == 241.3109 and K60[0, 0] == 1077.836
    np.testing.assert_array_equal(K48[2], [0, 0, 1])
    with pytest.raises(InputError, match="no camera listed for video 92"):
        camera_for_video(92)
    with pytest.raises(InputError, match="no such manifest"):
        manifest_path("nope.json")


def test_tree_sha256_depends_on_names_and_bytes(tmp_path):
    (tmp_path / "a.mat").write_bytes(b"1")
    (tmp_path / "b.mat").write_bytes(b"2")
    d1, n = tree_sha256(tmp_path, "*.mat")
    assert n == 2
    (tmp_path / "b.mat").write_bytes(b"3")
    assert tree_sha256(tmp_path, "*.mat")[0] != d1
    (tmp_path / "b.mat").write_bytes(b"2")
    assert tree_sha256(tmp_path, "*.mat")[0] == d1
    (tmp_path / "b.mat").rename(tmp_path / "c.mat")
    assert tree_sha256(tmp_path, "*.mat")[0] != d1
