"""bench.datasets.gt_cache: the columnar ground-truth cache equals the meta files and follows every change."""

from __future__ import annotations

import numpy as np
import pytest

from bench.datasets import YCBVideo
from bench.datasets.gt_cache import cache_path, cached_frames
from bench.datasets.ycbv_write import write_meta_mat
from bench.errors import InputError
from refiner.geometry import axis_angle_to_rot, make_T

K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1.0]])
KEYS = ["0048/000001", "0048/000002", "0049/000007"]


@pytest.fixture
def root(tmp_path, monkeypatch):
    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "ds"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text("a\nb\nc\n")
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(KEYS) + "\n")
    rng = np.random.default_rng(0)
    for n, key in enumerate(KEYS):
        poses = np.stack(
            [make_T(axis_angle_to_rot(rng.normal(size=3), rng.uniform(0, 3)), rng.normal(size=3)) for _ in range(n + 1)]
        )
        write_meta_mat(root / "data" / f"{key}-meta.mat", list(range(1, n + 2)), poses, K * (1 + n))
    return root


def assert_same_frames(a, b):
    assert len(a) == len(b)
    for fa, fb in zip(a, b):
        assert (fa.key, fa.index, fa.factor_depth, fa.meta_path, fa.color_path) == (
            fb.key,
            fb.index,
            fb.factor_depth,
            fb.meta_path,
            fb.color_path,
        )
        assert fa.K.tobytes() == fb.K.tobytes()
        assert [o.class_id for o in fa.objects] == [o.class_id for o in fb.objects]
        for oa, ob in zip(fa.objects, fb.objects):
            assert oa.T_cam_obj.tobytes() == ob.T_cam_obj.tobytes()  # same bits


def test_cache_is_written_once_and_equals_the_meta_files(root, monkeypatch):
    ds = YCBVideo(root)
    direct = [ds.frame(i) for i in range(len(ds))]
    first = cached_frames(ds)
    assert cache_path(ds).is_file()
    assert_same_frames(first, direct)
    # The second call reads the cache, not the meta files.
    monkeypatch.setattr(YCBVideo, "frame", lambda self, i: pytest.fail("meta.mat read despite the cache"))
    assert_same_frames(cached_frames(YCBVideo(root)), direct)


def test_a_changed_meta_file_invalidates_the_cache(root):
    ds = YCBVideo(root)
    old = cached_frames(ds)
    old_path = cache_path(ds)
    write_meta_mat(root / "data" / f"{KEYS[1]}-meta.mat", [3, 3], np.stack([np.eye(4), np.eye(4)]), K)
    ds = YCBVideo(root)
    assert cache_path(ds) != old_path
    new = cached_frames(ds)
    assert [o.class_id for o in new[1].objects] == [3, 3] != [o.class_id for o in old[1].objects]
    assert_same_frames(new, [ds.frame(i) for i in range(len(ds))])


def test_a_changed_keyframe_list_names_another_cache(root):
    path = cache_path(YCBVideo(root))
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(KEYS[:2]) + "\n")
    ds = YCBVideo(root)
    assert cache_path(ds) != path and len(cached_frames(ds)) == 2


def test_a_corrupt_cache_file_is_ignored_and_rewritten(root):
    ds = YCBVideo(root)
    cached_frames(ds)
    cache_path(ds).write_bytes(b"not an npz")
    assert_same_frames(cached_frames(ds), [ds.frame(i) for i in range(len(ds))])
    assert cache_path(ds).read_bytes() != b"not an npz"


def test_a_missing_meta_file_is_reported_by_the_reader(root):
    (root / "data" / f"{KEYS[2]}-meta.mat").unlink()
    with pytest.raises(InputError, match="meta"):
        cached_frames(YCBVideo(root))
