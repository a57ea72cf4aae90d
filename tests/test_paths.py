"""bench.paths: the one home of the data, models, cache and shipped-network locations and their variables."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

from bench import paths
from bench.cli import main as bench_main
from bench.errors import InputError

REPO = Path(__file__).resolve().parents[1]
PATH_VARIABLES = (paths.SHARED_ENV, paths.MODELS_ENV, paths.CACHE_ENV, paths.TEXTURES_ENV)


def test_each_variable_moves_its_folder(monkeypatch, tmp_path):
    for name in PATH_VARIABLES:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv(paths.SHARED_ENV, str(tmp_path / "s"))
    assert paths.shared_dir() == tmp_path / "s" and paths.ycbv_dir() == tmp_path / "s" / "ycbv"
    assert paths.models_dir() == tmp_path / "s" / "ycbv" / "models"  # follows the shared folder
    assert paths.textures_dir() == tmp_path / "s" / "ycbv_public" / "elpis-lab_YCB_Dataset" / "ycb"
    monkeypatch.setenv(paths.TEXTURES_ENV, str(tmp_path / "t"))
    assert paths.textures_dir() == tmp_path / "t"
    monkeypatch.setenv(paths.MODELS_ENV, str(tmp_path / "m"))
    assert paths.models_dir() == tmp_path / "m"
    monkeypatch.setenv(paths.CACHE_ENV, str(tmp_path / "c"))
    assert paths.cache_dir() == tmp_path / "c"
    monkeypatch.setenv(paths.CACHE_ENV, "  ")  # blank: the default
    assert paths.cache_dir() == Path.home() / ".cache" / "arc6d"


def test_the_shared_folder_defaults_to_beside_the_checkout(monkeypatch):
    monkeypatch.delenv(paths.SHARED_ENV, raising=False)
    assert paths.CHECKOUT == REPO  # the tests run from a checkout
    assert paths.shared_dir() == REPO.parent / "shared"


def test_only_bench_paths_reads_the_path_variables():
    names = "|".join(PATH_VARIABLES) + "|SHARED_ENV|MODELS_ENV|CACHE_ENV|TEXTURES_ENV"
    key = rf"""(?:["'](?:{names})["']|(?:paths\.)?(?:{names}))"""
    read = re.compile(rf"(?:environ\.get|getenv)\(\s*{key}|environ\[{key}\](?!\s*=[^=])")
    assert read.search('os.environ.get("ARC6D_CACHE")') and read.search("os.environ.get(CACHE_ENV, '')")
    assert not read.search('os.environ["ARC6D_CACHE"] = "x"')  # setting one for a child process is fine
    readers = [
        str(f.relative_to(REPO))
        for d in ("bench", "refiner", "metrics", "data_manifests", "scripts", "benchmarks")
        for f in sorted((REPO / d).rglob("*.py"))
        if read.search(f.read_text())
    ]
    assert readers == []


def test_a_missing_shipped_network_is_an_error_that_says_how_to_get_one(monkeypatch, tmp_path):
    monkeypatch.setattr(paths, "NETWORKS_DIR", tmp_path)
    with pytest.raises(InputError, match="shipped network not found: reinstall arc6d") as err:
        paths.shipped_network()
    assert "\n" not in str(err.value) and "bench train-descriptors" in str(err.value)


@pytest.mark.parametrize("where", ["synthetic default", "real, --abstraction learned"])
def test_bench_run_without_its_network_exits_2_with_one_line_and_never_runs_the_oracle(
    monkeypatch, tmp_path, capsys, ycbv_root, where
):
    """The default on synthetic data, and --abstraction learned anywhere, need the shipped network."""
    monkeypatch.setattr(paths, "NETWORKS_DIR", tmp_path / "no_networks")
    data = [] if where == "synthetic default" else ["--data-root", str(ycbv_root), "--abstraction", "learned"]
    run = ["run", "--init", "gt", "--limit", "1", *data, "--workers", "1", "--no-progress"]
    status = bench_main([*run, "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert status == 2
    assert len(err) == 1 and err[0].startswith("bench run: error: ") and "shipped network not found" in err[0]
    assert not (tmp_path / "out" / "shards").exists() or not any((tmp_path / "out" / "shards").iterdir())


def test_every_shipped_network_file_is_package_data():
    """The pyproject globs cover every file of bench/networks/, so a non-editable install carries them all."""
    globs = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]["package-data"]["bench"]
    shipped = {p.relative_to(REPO / "bench") for p in paths.NETWORKS_DIR.rglob("*") if p.is_file()}
    covered = {p.relative_to(REPO / "bench") for g in globs for p in (REPO / "bench").glob(g)}
    assert paths.DESCRIPTOR_CHECKPOINT.is_file() and paths.SEGMENTATION_CHECKPOINT.is_file()
    assert len(list((paths.NETWORKS_DIR / paths.FUSED_DIR_NAME).glob("*.npz"))) == 21
    assert shipped and shipped == covered
