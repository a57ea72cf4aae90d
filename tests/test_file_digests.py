"""bench.file_digests: sha256 of input files, re-read only when a file's stat changed."""

from __future__ import annotations

import hashlib
import os
import time

import pytest

import bench.file_digests as fd


@pytest.fixture
def files(tmp_path, monkeypatch):
    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    d = tmp_path / "in"
    d.mkdir()
    paths = []
    for i in range(3):
        p = d / f"{i:04d}.mat"
        p.write_bytes(bytes([i]) * (100 + i))
        paths.append(p)
    return paths


@pytest.fixture
def hashed(monkeypatch):
    """The files actually read and hashed, in order."""
    seen = []
    real = fd._hash_file

    def counting(path):
        seen.append(os.path.basename(path))
        return real(path)

    monkeypatch.setattr(fd, "_hash_file", counting)
    return seen


def sha(p):
    return hashlib.sha256(p.read_bytes()).digest()


def settle(monkeypatch):
    """Treat files as old enough to be remembered (the racy window shrunk to 0), after one timestamp tick."""
    monkeypatch.setattr(fd, "RACY_NS", 0)
    time.sleep(0.05)


def test_digests_equal_the_contents_and_warm_files_are_not_read(files, hashed, monkeypatch):
    settle(monkeypatch)
    assert fd.file_digests(files) == [sha(p) for p in files]
    assert hashed == ["0000.mat", "0001.mat", "0002.mat"]
    assert fd.file_digests(files[::-1]) == [sha(p) for p in files[::-1]]
    assert len(hashed) == 3  # all from the memo


def test_a_rewritten_file_with_its_old_size_and_mtime_is_hashed_again(files, hashed, monkeypatch):
    settle(monkeypatch)
    fd.file_digests(files)
    st = files[1].stat()
    time.sleep(0.05)
    files[1].write_bytes(b"\xff" * st.st_size)  # same size ...
    os.utime(files[1], ns=(st.st_atime_ns, st.st_mtime_ns))  # ... and mtime: only ctime tells
    time.sleep(0.05)
    assert fd.file_digests(files) == [sha(p) for p in files]
    assert fd.file_digests(files)[1] == hashlib.sha256(b"\xff" * st.st_size).digest()
    assert hashed[3:] == ["0001.mat"]


def test_a_replaced_file_is_hashed_again(files, hashed, monkeypatch):
    settle(monkeypatch)
    fd.file_digests(files)
    tmp = files[0].with_name("new")
    tmp.write_bytes(b"\x07" * 100)
    os.replace(tmp, files[0])  # another inode
    time.sleep(0.05)
    assert fd.file_digests(files)[0] == hashlib.sha256(b"\x07" * 100).digest()
    assert hashed[3:] == ["0000.mat"]


def test_files_changed_just_now_are_not_remembered(files, hashed):
    # With the real racy window, files written a moment ago are hashed on every call.
    assert fd.file_digests(files) == [sha(p) for p in files]
    assert fd.file_digests(files) == [sha(p) for p in files]
    assert len(hashed) == 6


def test_a_missing_or_unreadable_file_gives_none(files, monkeypatch):
    settle(monkeypatch)
    assert fd.file_digests(files + [files[0].with_name("absent.mat")]) is None
    fd.file_digests(files)

    def unreadable(path):
        raise PermissionError(path)

    files[2].write_bytes(b"changed")
    time.sleep(0.05)
    monkeypatch.setattr(fd, "_hash_file", unreadable)
    assert fd.file_digests(files) is None


def test_a_corrupt_memo_is_ignored(files, hashed, monkeypatch):
    settle(monkeypatch)
    fd.file_digests(files)
    memo = fd._memo_path(os.path.dirname(os.path.abspath(files[0])))
    memo.write_bytes(b"not a zip")
    assert fd.file_digests(files) == [sha(p) for p in files]
    assert len(hashed) == 6


def test_tree_sha256_through_the_memo_equals_reading_every_file(files, monkeypatch):
    from data_manifests import tree_sha256

    settle(monkeypatch)
    (files[0].parent / "sub").mkdir()  # a folder matching the pattern is not a file
    expected = tree_sha256(files[0].parent, "*")
    assert expected[1] == 3
    assert tree_sha256(files[0].parent, "*", digests=fd.file_digests) == expected
    assert tree_sha256(files[0].parent, "*", digests=fd.file_digests) == expected  # warm
