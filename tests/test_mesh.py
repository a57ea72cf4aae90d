"""Mesh container and loader on the real YCB-Video models."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from refiner.mesh import Mesh, MeshFileError, load_mesh, parse_mesh


def obj_vertices(path, n: int) -> np.ndarray:
    rows = []
    with open(path) as f:
        for line in f:
            if line.startswith("v "):
                rows.append([float(x) for x in line.split()[1:4]])
                if len(rows) == n:
                    break
    return np.asarray(rows)


@pytest.fixture(scope="module")
def banana_path(ycbv_root):
    return ycbv_root / "models" / "011_banana" / "textured.obj"


@pytest.fixture(scope="module")
def mug_path(ycbv_root):
    return ycbv_root / "models" / "025_mug" / "textured.obj"


def test_textured_obj_loads_geometry_uv_and_texture(banana_path):
    m = load_mesh(banana_path)
    assert m.name == "011_banana"
    assert m.vertices.dtype == np.float32 and m.vertices.shape[1] == 3
    assert m.faces.dtype == np.int32 and m.faces.shape == (16384, 3) and m.faces.max() < len(m.vertices)
    assert m.uv.shape == (len(m.vertices), 2) and 0.0 <= m.uv.min() and m.uv.max() <= 1.0
    assert m.texture.shape == (4096, 4096, 3) and m.texture.dtype == np.uint8
    # YCB models are in metres (a banana is ~0.2 m long).
    assert 0.1 < np.ptp(m.vertices, axis=0).max() < 0.3
    # Vertex order follows the file (vertices at UV seams are duplicated, so only up to the first seam) ...
    np.testing.assert_allclose(m.vertices[:10], obj_vertices(banana_path, 10), atol=1e-6)
    file_vertices = obj_vertices(banana_path, 10**6)
    assert cKDTree(file_vertices).query(m.vertices)[0].max() < 1e-6
    assert m.features is None and m.feature_dim == 0


def test_obj_without_material_has_uv_but_no_texture(mug_path):
    m = load_mesh(mug_path)
    assert m.uv is not None and m.texture is None  # not trimesh's 2x2 placeholder image
    # Vertex order is identical on every (uncached) load: per-vertex features rely on it.
    again = parse_mesh(mug_path)
    assert np.array_equal(again.vertices, m.vertices) and np.array_equal(again.faces, m.faces)


def test_loads_are_cached_by_path(mug_path):
    assert load_mesh(mug_path) is load_mesh(str(mug_path))
    tex = np.zeros((8, 8, 3), np.uint8)
    textured = load_mesh(mug_path, texture=tex)
    assert textured is not load_mesh(mug_path) and textured.texture.shape == (8, 8, 3)


def test_with_features_and_with_texture_derive_new_meshes(mug_path, tmp_path):
    m = load_mesh(mug_path)
    f = np.random.default_rng(0).normal(size=(len(m.vertices), 3))
    mf = m.with_features(f)
    assert mf is not m and mf.vertices is m.vertices and m.features is None
    assert mf.features.dtype == np.float32 and mf.feature_dim == 3
    with pytest.raises(ValueError, match="features"):
        m.with_features(np.zeros((len(m.vertices) - 1, 3)))
    png = tmp_path / "tex.png"
    Image.fromarray(np.full((4, 6, 3), 200, np.uint8)).save(png)
    mt = m.with_texture(png)
    assert mt.texture.shape == (4, 6, 3) and np.all(mt.texture == 200) and m.texture is None
    assert m.with_texture(np.zeros((4, 4, 4), np.uint8)).texture.shape == (4, 4, 3)  # alpha dropped
    with pytest.raises(ValueError, match="uint8"):
        m.with_texture(np.zeros((4, 4, 3), np.float32))
    with pytest.raises(MeshFileError, match="texture"):
        m.with_texture(tmp_path / "missing.png")


def test_mesh_validates_shapes():
    v = np.zeros((3, 3))
    with pytest.raises(ValueError, match="out of range"):
        Mesh("tri", v, np.array([[0, 1, 3]]))
    with pytest.raises(ValueError, match="vertices"):
        Mesh("tri", np.zeros((3, 2)), np.array([[0, 1, 2]]))
    plain = Mesh("tri", v, np.array([[0, 1, 2]]))
    with pytest.raises(ValueError, match="UV"):
        plain.with_texture(np.zeros((2, 2, 3), np.uint8))
    assert plain == plain and plain != Mesh("tri", v, np.array([[0, 1, 2]]))  # identity semantics


def test_bad_files_raise_errors_naming_the_file(tmp_path):
    missing = tmp_path / "nope.obj"
    with pytest.raises(MeshFileError, match="nope.obj") as err:
        load_mesh(missing)
    assert err.value.path == str(missing)
    empty = tmp_path / "empty.obj"
    empty.write_text("# no geometry\n")
    with pytest.raises(MeshFileError, match="empty.obj"):
        load_mesh(empty)
