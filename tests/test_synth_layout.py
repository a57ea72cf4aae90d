"""Scene sampling of bench synth: resting poses, no interpenetration, cameras looking at the table."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from bench.paths import models_dir
from bench.synth import layout
from refiner.geometry import is_rotation

MODELS = models_dir()
CLASSES = {1: "002_master_chef_can", 2: "003_cracker_box", 13: "024_bowl", 21: "061_foam_brick", 16: "036_wood_block"}


@pytest.fixture(scope="module")
def vertices(ycbv_models) -> dict[int, np.ndarray]:
    import trimesh

    out = {}
    for cid, name in CLASSES.items():
        tm = trimesh.load(MODELS / name / "textured.obj", force="mesh", process=False)
        out[cid] = np.asarray(tm.vertices, np.float64)
    return out


@pytest.fixture(scope="module")
def stable(vertices) -> dict[int, layout.StablePoses]:
    return {cid: layout.cached_stable_poses(CLASSES[cid], v) for cid, v in vertices.items()}


def _posed(v: np.ndarray, T: np.ndarray) -> np.ndarray:
    return v @ T[:3, :3].T + T[:3, 3]


def _points_inside_hull(hull_pts: np.ndarray, pts: np.ndarray) -> int:
    """Number of ``pts`` (P, 3) strictly inside the convex hull of ``hull_pts``."""
    eq = ConvexHull(hull_pts).equations  # (F, 4): inside <=> n.x + d < 0 for every face
    lo, hi = hull_pts.min(axis=0), hull_pts.max(axis=0)
    near = pts[((pts >= lo) & (pts <= hi)).all(axis=1)]
    return int((near @ eq[:, :3].T + eq[:, 3] < 0).all(axis=1).sum())


def test_stable_poses_rest_flat_on_the_plane(vertices, stable):
    for cid, sp in stable.items():
        assert np.isclose(sp.probs.sum(), 1.0) and (sp.probs > 0).all()
        for T in sp.transforms:
            assert is_rotation(T[:3, :3])
            z = _posed(vertices[cid], T)[:, 2]
            assert abs(z.min()) < 1e-6  # lowest model point exactly on the table
            # resting on a face, not balanced on a point: >= 3 hull points within 2 mm of the plane
            assert (_posed(sp.hull_vertices, T)[:, 2] < 0.002).sum() >= 3


def test_box_most_likely_rests_on_a_large_face(vertices, stable):
    T = stable[2].transforms[0]  # cracker box: most probable pose
    extent = np.ptp(_posed(vertices[2], T), axis=0)
    assert extent[2] < 0.5 * max(extent[0], extent[1])  # lying flat: height is the smallest dimension


def test_sampled_layouts_do_not_interpenetrate_and_rest_on_table(vertices, stable):
    rng = np.random.default_rng(3)
    for _ in range(6):
        lay = layout.sample_layout(rng, stable, n_objects=5, radius_m=0.15)
        assert len(set(lay.class_ids.tolist())) == len(lay.class_ids) >= 3
        posed = {int(c): _posed(vertices[int(c)], T) for c, T in zip(lay.class_ids, lay.T_table_obj)}
        for c, pts in posed.items():
            assert abs(pts[:, 2].min()) < 0.001  # within 1 mm of the table
        for a in posed:
            for b in posed:
                if a != b:
                    assert _points_inside_hull(posed[a], posed[b]) == 0, f"class {b} penetrates class {a}"


def test_penetration_check_detects_overlap(vertices):
    a = vertices[2]
    assert _points_inside_hull(a, a + np.array([0.02, 0, 0])) > 100


def test_layout_is_deterministic_per_seed(stable):
    a = layout.sample_layout(np.random.default_rng(7), stable, 4)
    b = layout.sample_layout(np.random.default_rng(7), stable, 4)
    c = layout.sample_layout(np.random.default_rng(8), stable, 4)
    assert np.array_equal(a.T_table_obj, b.T_table_obj) and np.array_equal(a.class_ids, b.class_ids)
    assert not (np.array_equal(a.class_ids, c.class_ids) and np.allclose(a.T_table_obj, c.T_table_obj))


def test_look_at_is_an_opencv_camera():
    target = np.array([0.1, -0.05, 0.0])
    T = layout.look_at(np.array([0.5, 0.2, 0.6]), target)
    assert is_rotation(T[:3, :3])
    p = T[:3, :3] @ target + T[:3, 3]
    assert p[2] > 0 and np.allclose(p[:2], 0, atol=1e-9)  # target straight ahead
    up = T[:3, :3] @ np.array([0, 0, 1.0])
    assert up[1] < 0  # world up points to image up (-y in OpenCV)


def test_camera_path_distances_and_elevations_in_range():
    target = np.zeros(3)
    cams = layout.sample_camera_path(np.random.default_rng(0), 12, target)
    assert cams.shape == (12, 4, 4)
    eyes = np.stack([-(T[:3, :3].T @ T[:3, 3]) for T in cams])
    dist = np.linalg.norm(eyes - target, axis=1)
    elev = np.rad2deg(np.arcsin(eyes[:, 2] / dist))
    assert (dist > 0.58).all() and (dist < 1.12).all()
    assert (elev > 27).all() and (elev < 78).all()
    assert np.ptp(np.arctan2(eyes[:, 1], eyes[:, 0])) > 0.5  # the camera moves around the scene
