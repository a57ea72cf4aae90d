"""bench.inits.result_cache: parsed result files from one columnar file, equal to reading them, following changes."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.io

from bench.errors import InputError
from bench.inits.per_keyframe import SimpleMatResults
from bench.inits.result_cache import cached_reads


@pytest.fixture
def results(tmp_path, monkeypatch):
    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    d = tmp_path / "res"
    d.mkdir()
    rng = np.random.default_rng(0)
    for i in range(3):
        q = rng.normal(size=(i + 1, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        poses = np.concatenate([q, rng.normal(size=(i + 1, 3))], axis=1)
        if i == 2:
            poses[1] = 0.0  # an all-zero row: a miss
        scipy.io.savemat(str(d / f"{i:04d}.mat"), {"class_ids": np.arange(1, i + 2)[None], "poses": poses})
    return d


def same(a, b):
    assert a[0].tolist() == b[0].tolist() and len(a[1]) == len(b[1])
    for x, y in zip(a[1], b[1]):
        assert (x is None and y is None) or x.tobytes() == y.tobytes()


def test_cached_reads_equal_the_files_and_skip_them_when_warm(results, monkeypatch):
    src = SimpleMatResults("simple", results, num_classes=5)
    paths = sorted(results.glob("*.mat"))
    first = cached_reads(src, paths)
    for p in paths:
        same(first[p], src.read(p))
    assert first[paths[2]][1][1] is None
    monkeypatch.setattr(SimpleMatResults, "read", lambda self, p: pytest.fail("file parsed despite the cache"))
    for p, parsed in cached_reads(src, paths).items():
        same(parsed, first[p])


def test_a_changed_file_or_parameter_is_read_again(results):
    src = SimpleMatResults("simple", results, num_classes=5)
    paths = sorted(results.glob("*.mat"))
    cached_reads(src, paths)
    scipy.io.savemat(str(paths[0]), {"class_ids": np.array([[4]]), "poses": np.array([[1.0, 0, 0, 0, 0.1, 0, 0]])})
    assert cached_reads(src, paths)[paths[0]][0].tolist() == [4]
    with pytest.raises(InputError, match="class"):  # class 4 > 3 classes: checked again
        cached_reads(SimpleMatResults("simple", results, num_classes=3), paths)


def test_a_corrupt_file_is_reported_by_name(results):
    src = SimpleMatResults("simple", results, num_classes=5)
    paths = sorted(results.glob("*.mat"))
    paths[1].write_bytes(b"garbage")
    with pytest.raises(InputError) as err:
        cached_reads(src, paths)
    assert paths[1].name in str(err.value)
