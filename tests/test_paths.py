"""bench.paths: the one home of the data, models, cache and shipped-network locations and their variables."""
from __future__ import annotations

import re
from pathlib import Path

import pytest

from bench import paths

REPO = Path(__file__).resolve().parents[1]
PATH_VARIABLES = (paths.SHARED_ENV, paths.MODELS_ENV, paths.CACHE_ENV)


def test_each_variable_moves_its_folder(monkeypatch, tmp_path):
    for name in PATH_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv(paths.SHARED_ENV, str(tmp_path / "s"))
    assert paths.shared_dir() == tmp_path / "s" and paths.ycbv_dir() == tmp_path / "s" / "ycbv"
    assert paths.models_dir() == tmp_path / "s" / "ycbv" / "models"          # follows the shared folder
    monkeypatch.setenv(paths.MODELS_ENV, str(tmp_path / "m"))
    assert paths.models_dir() == tmp_path / "m"
    monkeypatch.setenv(paths.CACHE_ENV, str(tmp_path / "c"))
    assert paths.cache_dir() == tmp_path / "c"
    monkeypatch.setenv(paths.CACHE_ENV, "  ")                                    # blank: the default
    assert paths.cache_dir() == Path.home() / ".cache" / "arc6d"


def test_the_shared_folder_defaults_to_beside_the_checkout(monkeypatch):
    monkeypatch.delenv(paths.SHARED_ENV, raising=False)
    assert paths.CHECKOUT == REPO                       # the tests run from a checkout
    assert paths.shared_dir() == REPO.parent / "shared"


def test_only_bench_paths_reads_the_path_variables():
    names = "|".join(PATH_VARIABLES) + "|SHARED_ENV|MODELS_ENV|CACHE_ENV"
    key = rf"""(?:["'](?:{names})["']|(?:paths\.)?(?:{names}))"""
    read = re.compile(rf"(?:environ\.get|getenv)\(\s*{key}|environ\[{key}\](?!\s*=[^=])")
    assert read.search('os.environ.get("ARC6D_CACHE")') and read.search("os.environ.get(CACHE_ENV, '')")
    assert not read.search('os.environ["ARC6D_CACHE"] = "x"')        # setting one for a child process is fine
    readers = [str(f.relative_to(REPO)) for d in ("bench", "refiner", "metrics", "data_manifests", "scripts", "benchmarks")
               for f in sorted((REPO / d).rglob("*.py")) if read.search(f.read_text())]
    assert readers == []
