"""bench.mesh_cache: the refinement's model geometry from a cache file, equal to the trimesh parse bit for bit."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

import bench.mesh_cache as mesh_cache
from refiner.mesh import MeshFileError, load_mesh, material_libraries, parse_mesh

MODEL = "011_banana"  # one of the five models with a material file and a real texture


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("ARC6D_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    return tmp_path / "cache" / "meshes"


@pytest.fixture
def model_copy(tmp_path, ycbv_root):
    """A copy of one model folder (OBJ, its material file and texture) that a test may change."""
    folder = tmp_path / "models" / MODEL
    shutil.copytree(ycbv_root / "models" / MODEL, folder)
    return folder / "textured.obj"


def _same_geometry(a, b) -> bool:
    return a.name == b.name and all(
        np.array_equal(getattr(a, k), getattr(b, k)) and getattr(a, k).dtype == getattr(b, k).dtype
        for k in ("vertices", "faces", "uv")
    )


def _forbid_parsing(monkeypatch):
    def parse(path, texture=None):
        raise AssertionError(f"parsed {path} although the cache holds it")

    monkeypatch.setattr(mesh_cache, "parse_mesh", parse)


def test_cached_geometry_equals_the_parse_without_texture(cache, ycbv_root, monkeypatch):
    path = ycbv_root / "models" / MODEL / "textured.obj"
    parsed = load_mesh(path)
    first = mesh_cache.load_refinement_mesh(path)
    assert parsed.texture is not None
    assert _same_geometry(first, parsed) and first.texture is None and first.uv is not None
    assert len(list(cache.glob("*.npz"))) == 1
    assert mesh_cache.load_refinement_mesh(path) is first  # one object per file in a process
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    _forbid_parsing(monkeypatch)
    again = mesh_cache.load_refinement_mesh(path)  # a new process: read from the file
    assert again is not first and _same_geometry(again, parsed)


@pytest.mark.slow
def test_changed_obj_is_parsed_again(cache, model_copy):
    before = mesh_cache.load_refinement_mesh(model_copy)
    lines = model_copy.read_text().splitlines(keepends=True)
    i = next(k for k, line in enumerate(lines) if line.startswith("v "))
    x, y, z = (float(v) for v in lines[i].split()[1:4])
    lines[i] = f"v {x + 0.01:.6f} {y:.6f} {z:.6f}\n"
    model_copy.write_text("".join(lines))
    after = mesh_cache.load_refinement_mesh(model_copy)
    assert _same_geometry(after, parse_mesh(model_copy))
    assert not np.array_equal(after.vertices, before.vertices)
    assert len(list(cache.glob("*.npz"))) == 2


def test_changed_or_removed_material_file_is_parsed_again(cache, model_copy, monkeypatch):
    mesh_cache.load_refinement_mesh(model_copy)
    (mtl,) = material_libraries(model_copy)
    calls = []
    monkeypatch.setattr(mesh_cache, "parse_mesh", lambda p, texture=None: calls.append(p) or parse_mesh(p))
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh_cache.load_refinement_mesh(model_copy)
    assert calls == []  # unchanged: from the cache
    (model_copy.parent / mtl).write_text((model_copy.parent / mtl).read_text() + "\n# changed\n")
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh_cache.load_refinement_mesh(model_copy)
    assert len(calls) == 1
    (model_copy.parent / mtl).unlink()
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh = mesh_cache.load_refinement_mesh(model_copy)
    assert len(calls) == 2 and _same_geometry(mesh, parse_mesh(model_copy))


def test_unreadable_cache_file_is_parsed_and_written_again(cache, ycbv_root, monkeypatch):
    path = ycbv_root / "models" / MODEL / "textured.obj"
    mesh_cache.load_refinement_mesh(path)
    (entry,) = cache.glob("*.npz")
    entry.write_bytes(b"not an npz")
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    mesh = mesh_cache.load_refinement_mesh(path)
    assert _same_geometry(mesh, load_mesh(path))
    monkeypatch.setattr(mesh_cache, "_LOADED", {})
    _forbid_parsing(monkeypatch)
    assert _same_geometry(mesh_cache.load_refinement_mesh(path), mesh)  # the rewritten file reads


def test_missing_obj_names_the_file(cache, tmp_path):
    with pytest.raises(MeshFileError, match="nope.obj"):
        mesh_cache.load_refinement_mesh(tmp_path / "nope.obj")


def test_a_cache_hit_does_not_import_trimesh(cache, ycbv_root, tmp_path):
    path = ycbv_root / "models" / MODEL / "textured.obj"
    code = (
        "import json, sys\nfrom bench.mesh_cache import load_refinement_mesh\n"
        f"m = load_refinement_mesh({str(path)!r})\nprint(json.dumps(['trimesh' in sys.modules, len(m.faces)]))"
    )
    env = {**os.environ, "ARC6D_CACHE": str(tmp_path / "cache")}
    runs = [
        json.loads(
            subprocess.run(
                [sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True, timeout=300
            )
            .stdout.strip()
            .splitlines()[-1]
        )
        for _ in range(2)
    ]
    faces = len(load_mesh(path).faces)
    assert runs[0] == [True, faces] and runs[1] == [False, faces]
