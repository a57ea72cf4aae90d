"""refiner.lod: decimated meshes for the refinement's renders (face budget, surface, seams, features, cache)."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from refiner.gbuffer import closed_outward
from refiner.lod import decimated
from refiner.mesh import Mesh, weld_index, welded_faces

R = 0.05


def sphere(split_seams: bool = False) -> Mesh:
    """A 20480-face icosphere of radius R (metres); ``split_seams`` gives every face its own three vertices, as
    UV seams do (everywhere, the worst case) in a textured OBJ."""
    tm = trimesh.creation.icosphere(subdivisions=5, radius=R)
    V, F = np.asarray(tm.vertices), np.asarray(tm.faces)
    if split_seams:
        V, F = V[F.reshape(-1)], np.arange(3 * len(F)).reshape(-1, 3)
    return Mesh(name="sphere", vertices=V, faces=F, features=V.astype(np.float32) * 10.0)


def test_weld_index_joins_repeated_vertices_only():
    V = np.array([[0, 0, 0], [1e-3, 0, 0], [0, 0, 0], [1e-3, 0, 2e-7]])
    index, n = weld_index(V)
    assert n == 2 and index[0] == index[2] and index[1] == index[3] and index[0] != index[1]
    V4 = np.vstack([V, [[0, 1e-3, 0]]])
    index4, n4, F = welded_faces(V4, np.array([[0, 1, 4], [0, 2, 1]]))  # the second face: two corners on one point
    assert n4 == 3 and F.tolist() == [[index4[0], index4[1], index4[4]]] and len(set(index4[[0, 1, 4]])) == 3


def test_decimated_keeps_the_face_budget_and_the_surface():
    mesh = sphere()
    low = decimated(mesh, 1000)
    assert 900 <= len(low.faces) <= 1000
    r = np.linalg.norm(low.vertices, axis=1)
    assert np.abs(r - R).max() < 0.02 * R  # still a sphere: every vertex within 1 mm of it
    assert closed_outward(low)  # closed and outward: no cracks, culling still allowed


def test_decimated_welds_seams_instead_of_cracking():
    low = decimated(sphere(split_seams=True), 1000)
    assert len(low.faces) <= 1000 and closed_outward(low)
    assert np.abs(np.linalg.norm(low.vertices, axis=1) - R).max() < 0.02 * R


def test_decimated_features_are_the_nearest_original_vertex_features():
    mesh = sphere()
    low = decimated(mesh, 1000)
    assert low.features.shape == (len(low.vertices), 3)
    # the features were 10 x the position: each new vertex carries an original vertex's, one within 2 mm
    assert np.isin(low.features[:, 0], mesh.features[:, 0]).all()
    assert np.linalg.norm(low.features / 10.0 - low.vertices, axis=1).max() < 2e-3


def test_decimated_is_cached_deterministic_and_leaves_small_meshes_alone():
    mesh = sphere()
    a = decimated(mesh, 2000)
    assert decimated(mesh, 2000) is a and decimated(mesh, 1000) is not a
    b = decimated(sphere(), 2000)  # a new Mesh object: decimated again, the same bits
    assert np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces)
    assert decimated(mesh, len(mesh.faces)) is mesh
    with pytest.raises(ValueError, match="max_faces"):
        decimated(mesh, 2)
