"""bench.cache (``bench cache``): the entries of the cache folder, least-recently-used trimming, and the readers
that mark what they use."""

from __future__ import annotations

import fcntl
import hashlib
import os
import subprocess
import sys
import time

import numpy as np
import pytest

from bench import cache
from bench.atomic import save_npz_cache
from bench.datasets import YCBVideo
from bench.datasets.gt_cache import cache_path, cached_frames
from bench.datasets.ycbv_write import write_meta_mat

DAY = 86400.0
NOW = time.time()
"""The fixture's entries are aged relative to this (days do not pass during a test run)."""


def hashed(name: str) -> str:
    """A cache entry's file stem: a sha256 in hex, as every cache names its files."""
    return hashlib.sha256(name.encode()).hexdigest()


@pytest.fixture
def folder(tmp_path, monkeypatch):
    """A cache folder with entries of known size and age: gt/old (40 days), trees/mid (10), meshes/new (1),
    a dataset of an older generator (100 days), plus things that are not arc6d's."""
    root = tmp_path / "cache"
    monkeypatch.setenv("ARC6D_CACHE", str(root))
    made = {}
    for kind, name, size, age in [
        ("gt", "old", 3000, 40),
        ("trees", "mid", 2_000_000, 10),
        ("meshes", "new", 1_000_000, 1),
    ]:
        path = root / kind / f"{hashed(name)}.npz"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(b"x" * size)
        os.utime(path, (NOW - age * DAY, NOW - age * DAY))
        made[name] = path
    ds = root / "synth-mini-v1"
    (ds / "data").mkdir(parents=True)
    (ds / "data" / "a.png").write_bytes(b"y" * 500)
    (ds / "arc6d_synth.json").write_bytes(b"{}")
    os.utime(ds, (NOW - 100 * DAY, NOW - 100 * DAY))
    made["dataset"] = ds
    (root / "mine").mkdir()
    (root / "mine" / "keep.npz").write_bytes(b"z")  # not a cache kind of arc6d
    (root / "gt" / "notes.txt").write_bytes(b"z")
    (root / "synth-mini-old").mkdir()  # not a generated dataset's name
    return root, made


def test_entries_are_the_cache_files_and_generated_datasets_oldest_first(folder):
    root, made = folder
    found = cache.entries(root)
    assert [(e.kind, e.path) for e in found] == [
        ("datasets", made["dataset"]),
        ("gt", made["old"]),
        ("trees", made["mid"]),
        ("meshes", made["new"]),
    ]
    assert [e.size for e in found] == [502, 3000, 2_000_000, 1_000_000]
    assert found[0].last_used == pytest.approx(NOW - 100 * DAY)


def test_to_remove_by_age_then_least_recently_used_down_to_the_size(folder):
    root, made = folder
    found = cache.entries(root)
    paths = lambda chosen: [e.path for e in chosen]  # noqa: E731
    assert paths(cache.to_remove(found, older_than_days=30, now=NOW)) == [made["dataset"], made["old"]]
    assert paths(cache.to_remove(found, older_than_days=0, now=NOW)) == [e.path for e in found]
    assert cache.to_remove(found, older_than_days=200, now=NOW) == []
    # 2.86 MiB in all: a 2 MiB cap removes the oldest until the rest fits, so the 2 MB tree goes and the newest stays
    assert paths(cache.to_remove(found, max_mib=2.0, now=NOW)) == [made["dataset"], made["old"], made["mid"]]
    assert paths(cache.to_remove(found, max_mib=3.0, now=NOW)) == []
    assert paths(cache.to_remove(found, older_than_days=50, max_mib=2.0, now=NOW)) == [
        made["dataset"],
        made["old"],
        made["mid"],
    ]


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "bench.cli", "cache", *args], capture_output=True, text=True)


def test_cli_reports_dry_runs_and_removes(folder):
    root, made = folder
    old_tmp = root / "trees" / f".{hashed('x')}.npz.abc.tmp"
    old_tmp.write_bytes(b"t")
    os.utime(old_tmp, (time.time() - 2 * cache.LEFTOVER_AGE_S,) * 2)
    fresh_tmp = root / "trees" / f".{hashed('y')}.npz.abc.tmp"  # a writer at work now: kept
    fresh_tmp.write_bytes(b"t")

    shown = run_cli()
    assert shown.returncode == 0, shown.stderr
    assert f"cache folder {root}" in shown.stdout
    assert [line.split()[:2] for line in shown.stdout.splitlines()[2:]] == [
        ["gt", "1"],
        ["trees", "1"],
        ["meshes", "1"],
        ["datasets", "1"],
        ["total", "4"],
    ]

    dry = run_cli("--older-than", "30", "--dry-run")
    assert dry.returncode == 0, dry.stderr
    assert "would remove synth-mini-v1" in dry.stdout and f"would remove gt/{made['old'].name}" in dry.stdout
    assert "would remove 2 entries" in dry.stdout and "1 leftover temporary files" in dry.stdout
    assert made["old"].is_file() and made["dataset"].is_dir() and old_tmp.is_file()

    done = run_cli("--older-than", "30")
    assert done.returncode == 0, done.stderr
    assert "removed 2 entries" in done.stdout
    assert not made["old"].exists() and not made["dataset"].exists() and not old_tmp.exists()
    assert made["mid"].is_file() and made["new"].is_file() and fresh_tmp.is_file()
    assert (root / "mine" / "keep.npz").is_file() and (root / "gt" / "notes.txt").is_file()
    assert (root / "synth-mini-old").is_dir()


@pytest.mark.parametrize(
    "args, field",
    [(["--max-size", "-1"], "--max-size"), (["--older-than", "nan"], "--older-than"), (["--dry-run"], "--dry-run")],
)
def test_cli_bad_values_are_one_line_exit_2_and_remove_nothing(folder, args, field):
    root, made = folder
    out = run_cli(*args)
    assert out.returncode == 2
    assert f"field '{field}'" in out.stderr and len(out.stderr.strip().splitlines()) == 1
    assert len(cache.entries(root)) == 4


def test_a_dataset_being_generated_is_kept(folder):
    root, made = folder
    entry = next(e for e in cache.entries(root) if e.kind == cache.DATASETS)
    with open(root / f".{entry.path.name}.lock", "w") as lock:  # bench.synth.generation_lock, held while it renders
        fcntl.flock(lock, fcntl.LOCK_EX)
        assert cache.remove(entry) is False
        assert entry.path.is_dir()
    assert cache.remove(entry) is True
    assert not entry.path.exists()
    assert cache.remove(entry) is False  # gone already


def test_a_cache_hit_marks_the_entry_used(tmp_path, monkeypatch):
    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "ds"
    (root / "image_sets").mkdir(parents=True)
    (root / "image_sets" / "classes.txt").write_text("a\n")
    (root / "image_sets" / "keyframe.txt").write_text("0048/000001\n")
    write_meta_mat(root / "data" / "0048/000001-meta.mat", [1], np.eye(4)[None], np.eye(3))
    cached_frames(YCBVideo(root))  # writes the entry
    entry = cache_path(YCBVideo(root))
    os.utime(entry, (NOW - 50 * DAY,) * 2)
    cached_frames(YCBVideo(root))  # reads it
    assert time.time() - entry.stat().st_mtime < 60
    assert [e.path for e in cache.to_remove(cache.entries(), older_than_days=1)] == []


def test_the_model_tree_cache_marks_its_entry_used(tmp_path, monkeypatch):
    from bench import scoring

    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path))
    pts = np.random.default_rng(0).uniform(-0.05, 0.05, size=(500, 3))
    scoring._cached_tree(pts)
    path = scoring._tree_cache_path(pts)
    os.utime(path, (NOW - 50 * DAY,) * 2)
    scoring._cached_tree(pts)
    assert time.time() - path.stat().st_mtime < 60


def test_an_unwritable_entry_is_no_error(tmp_path):
    from bench.atomic import mark_used

    mark_used(tmp_path / "missing.npz")  # nothing to touch: no exception
    save_npz_cache(tmp_path / "a.npz", {"x": np.zeros(2)})
    os.utime(tmp_path / "a.npz", (NOW - DAY,) * 2)
    mark_used(tmp_path / "a.npz")
    assert (tmp_path / "a.npz").stat().st_mtime > NOW - 60


def test_an_entry_that_cannot_be_removed_is_a_one_line_error(folder, monkeypatch, capsys):
    from pathlib import Path

    from bench.cli import main

    _, made = folder

    def refuse(self, missing_ok=False):
        raise PermissionError(13, "Permission denied")

    monkeypatch.setattr(Path, "unlink", refuse)
    assert main(["cache", "--older-than", "30"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.endswith(f"gt/{made['old'].name}: cannot remove it: Permission denied") and len(err.splitlines()) == 1
