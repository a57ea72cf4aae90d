"""G-buffer pass: depth/xyz on the model surface, instance ids vs CPU projection, orientation, float features."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import binary_dilation
from scipy.spatial import cKDTree

from refiner.gbuffer import FAR_M, MAX_FEATURE_DIM, NEAR_M, GBufferRenderer, opencv_projection
from refiner.geometry import axis_angle_to_rot, invert_T, make_T
from refiner.mesh import Mesh, load_mesh

pytestmark = pytest.mark.gl

W, H = 640, 480
K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
SCENE = ["002_master_chef_can", "025_mug", "035_power_drill", "006_mustard_bottle"]


def scene_poses() -> np.ndarray:
    """Four objects 0.6-0.9 m away, overlapping in the image (real occlusions), varied rotations."""
    axes = [(1.0, 0.2, 0.0), (0.0, 1.0, 0.3), (0.3, 0.0, 1.0), (1.0, 1.0, 0.0)]
    trans = [(-0.06, 0.00, 0.80), (0.02, 0.03, 0.65), (0.09, -0.02, 0.90), (-0.12, 0.05, 0.75)]
    T = []
    for i, (a, t) in enumerate(zip(axes, trans)):
        axis = np.asarray(a) / np.linalg.norm(a)
        T.append(make_T(axis_angle_to_rot(axis, 0.7 + 0.5 * i), np.asarray(t)))
    return np.stack(T)


@pytest.fixture(scope="module")
def meshes(ycbv_root):
    return [load_mesh(ycbv_root / "models" / n / "textured.obj") for n in SCENE]


@pytest.fixture(scope="module")
def renderer():
    return GBufferRenderer(W, H)


@pytest.fixture(scope="module")
def gbuf(renderer, meshes):
    return renderer.render(meshes, scene_poses(), K)


def backproject(depth: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    """Pixels (rows, cols) with depth z -> camera-frame points (P, 3), OpenCV pinhole with K."""
    z = depth[rows, cols].astype(np.float64)
    pix = np.stack([cols, rows, np.ones_like(cols)], axis=1).astype(np.float64)
    return (np.linalg.solve(K, pix.T).T) * z[:, None]


def point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Exact distances from points p (P, 3) to triangles tri (P, k, 3, 3) -> (P, k)."""
    a, b, c = tri[..., 0, :], tri[..., 1, :], tri[..., 2, :]
    q = p[:, None, :]
    n = np.cross(b - a, c - a)
    n_len = np.linalg.norm(n, axis=-1, keepdims=True)
    n = n / np.maximum(n_len, 1e-20)
    plane = np.sum((q - a) * n, axis=-1)
    proj = q - plane[..., None] * n
    inside = np.ones(plane.shape, dtype=bool)
    for u, v in ((a, b), (b, c), (c, a)):
        inside &= np.sum(np.cross(v - u, proj - u) * n, axis=-1) >= 0
    edge = np.full(plane.shape, np.inf)
    for u, v in ((a, b), (b, c), (c, a)):
        d = v - u
        s = np.clip(np.sum((q - u) * d, axis=-1) / np.maximum(np.sum(d * d, axis=-1), 1e-20), 0, 1)
        edge = np.minimum(edge, np.linalg.norm(q - (u + s[..., None] * d), axis=-1))
    return np.where(inside, np.abs(plane), edge)


def surface_distance(mesh: Mesh, pts: np.ndarray, k: int = 24) -> np.ndarray:
    """Distance (P,) of object-frame points to the mesh surface (exact over the k faces nearest by centroid)."""
    tris = mesh.vertices[mesh.faces].astype(np.float64)
    _, idx = cKDTree(tris.mean(axis=1)).query(pts, k=k)
    return point_triangle_distance(pts, tris[idx]).min(axis=1)


def test_depth_backprojects_onto_model_surface_and_matches_xyz(gbuf, meshes):
    T = scene_poses()
    rng = np.random.default_rng(0)
    for i, mesh in enumerate(meshes):
        rows, cols = np.nonzero(gbuf.inst == i + 1)
        assert len(rows) > 500, f"{mesh.name} barely visible"
        pick = rng.choice(len(rows), size=min(400, len(rows)), replace=False)
        rows, cols = rows[pick], cols[pick]
        X_cam = backproject(gbuf.depth, rows, cols)
        X_obj = (invert_T(T[i]) @ np.c_[X_cam, np.ones(len(X_cam))].T).T[:, :3]
        assert surface_distance(mesh, X_obj).max() < 5e-4
        assert np.abs(X_obj - gbuf.xyz_obj[rows, cols]).max() < 5e-4


def test_depth_is_true_camera_z(gbuf):
    """Depth equals the z of the xyz buffer mapped through T (not a depth-buffer value)."""
    T = scene_poses()
    for i in range(len(T)):
        mask = gbuf.inst == i + 1
        X = gbuf.xyz_obj[mask].astype(np.float64)
        z = X @ T[i, 2, :3] + T[i, 2, 3]
        assert np.abs(z - gbuf.depth[mask]).max() < 1e-4  # float32 interpolation
        assert NEAR_M < gbuf.depth[mask].min() and gbuf.depth[mask].max() < FAR_M


def test_background_is_zero(gbuf):
    bg = gbuf.inst == 0
    assert 0.3 < bg.mean() < 0.99
    assert np.all(gbuf.depth[bg] == 0) and np.all(gbuf.xyz_obj[bg] == 0)
    assert np.all(gbuf.depth[~bg] > 0)
    assert gbuf.feat is None
    assert gbuf.inst.dtype == np.int32 and gbuf.depth.dtype == np.float32 and gbuf.xyz_obj.dtype == np.float32


def test_instance_ids_match_cpu_projection_of_model_points(gbuf, ycbv_root):
    T = scene_poses()
    occluded_by_other = 0
    for i, name in enumerate(SCENE):
        pts = np.loadtxt(ycbv_root / "models" / name / "points.xyz")
        X = pts @ T[i, :3, :3].T + T[i, :3, 3]
        uv = X @ K.T
        cols = np.rint(uv[:, 0] / uv[:, 2]).astype(int)
        rows = np.rint(uv[:, 1] / uv[:, 2]).astype(int)
        ok = (cols >= 0) & (cols < W) & (rows >= 0) & (rows < H)
        cols, rows, z = cols[ok], rows[ok], X[ok, 2]
        inst, depth = gbuf.inst[rows, cols], gbuf.depth[rows, cols]
        # A point not drawn with its own id is hidden behind something nearer (depth test) or sits on the
        # silhouette, where rounding to the nearest pixel centre may leave the rasterised mask by < 1 px.
        hidden = (depth > 0) & (depth < z - 1e-3)
        on_silhouette = binary_dilation(gbuf.inst == i + 1, np.ones((3, 3), bool))[rows, cols]
        unexplained = (inst != i + 1) & ~hidden
        assert not np.any(unexplained & ~on_silhouette), f"{name}: points land far from their own mask"
        assert unexplained.mean() < 0.05, f"{name}: {unexplained.mean():.2%} of points off their mask"
        # Points at the front (visible by depth) land on their own id.
        front = np.abs(depth - z) < 1e-3
        assert front.sum() > 100 and np.mean(inst[front] == i + 1) > 0.99
        occluded_by_other += np.sum((inst != i + 1) & (inst > 0))
    assert occluded_by_other > 50, "scene should contain object-object occlusions"


def plane_mesh(half_w: float, half_h: float) -> Mesh:
    v = np.array([[-half_w, -half_h, 0], [half_w, -half_h, 0], [half_w, half_h, 0], [-half_w, half_h, 0]])
    return Mesh("plane", v, np.array([[0, 1, 2], [0, 2, 3]]))


def test_pixel_coverage_follows_opencv_pixel_centres(renderer):
    """A fronto-parallel rectangle covers exactly the pixels whose centres (integer u, v) project inside it."""
    z, hw, hh, tx, ty = 1.0, 0.0413, 0.0287, 0.0171, -0.0093
    g = renderer.render([plane_mesh(hw, hh)], make_T(np.eye(3), np.array([tx, ty, z]))[None], K)
    u = np.arange(W)
    v = np.arange(H)
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    expected = (np.abs(y - ty) < hh)[:, None] & (np.abs(x - tx) < hw)[None, :]
    assert expected.sum() > 1000
    assert np.array_equal(g.inst == 1, expected)


@pytest.mark.parametrize("axis, sign", [(0, 1), (0, -1), (1, 1), (1, -1)])
def test_not_mirrored(renderer, meshes, axis, sign):
    """+x renders right of the principal point, +y renders below it (row 0 is the image top)."""
    t = np.array([0.0, 0.0, 0.8])
    t[axis] = 0.1 * sign
    g = renderer.render([meshes[0]], make_T(np.eye(3), t)[None], K)
    rows, cols = np.nonzero(g.inst == 1)
    centre = (cols.mean(), rows.mean())[axis]
    expected = K[axis, 2] + K[axis, axis] * t[axis] / t[2]
    assert np.sign(centre - K[axis, 2]) == sign
    assert abs(centre - expected) < 15


def test_features_are_interpolated_float32(renderer, meshes):
    mesh = meshes[1].with_features(meshes[1].vertices[:, :1])
    T = scene_poses()[1:2]
    g = renderer.render([mesh], T, K)
    mask = g.inst == 1
    f = g.feat[..., 0][mask]
    assert g.feat.shape == (H, W, 1) and g.feat.dtype == np.float32
    np.testing.assert_allclose(f, g.xyz_obj[..., 0][mask], atol=1e-6)
    lo, hi = mesh.vertices[:, 0].min(), mesh.vertices[:, 0].max()
    assert lo - 1e-6 <= f.min() and f.max() <= hi + 1e-6 and f.max() - f.min() > 0.5 * (hi - lo)
    assert len(np.unique(f)) > 0.5 * mask.sum()
    on_255_grid = np.isclose(f * 255, np.round(f * 255), atol=1e-4)
    assert on_255_grid.mean() < 0.05
    assert np.all(g.feat[~mask] == 0)


def test_sixteen_feature_channels_and_mixed_meshes(renderer, meshes):
    feats = np.concatenate([meshes[0].vertices] * 6, axis=1)[:, :MAX_FEATURE_DIM]
    ms = [meshes[0].with_features(feats), meshes[1]]  # the second mesh has no features: zeros
    T = scene_poses()[:2]
    g = renderer.render(ms, T, K)
    assert g.feat.shape == (H, W, MAX_FEATURE_DIM)
    m0, m1 = g.inst == 1, g.inst == 2
    for c in range(MAX_FEATURE_DIM):
        np.testing.assert_allclose(g.feat[..., c][m0], g.xyz_obj[..., c % 3][m0], atol=1e-6)
    assert m1.sum() > 100 and np.all(g.feat[m1] == 0)
    with pytest.raises(ValueError, match="exceeds"):
        renderer.render([meshes[0].with_features(np.zeros((len(meshes[0].vertices), 17)))], T[:1], K)


@pytest.mark.parametrize("D", [1, 2, 4, 5, 7, 8, 13])
def test_every_feature_dim_round_trips(renderer, meshes, D):
    """Packed attachments of 1, 2 and 4 components: channel c carries feature c exactly."""
    v = meshes[0].vertices
    feats = np.stack([v[:, c % 3] * (1 + c) for c in range(D)], axis=1)
    g = renderer.render([meshes[0].with_features(feats)], scene_poses()[:1], K)
    mask = g.inst == 1
    assert g.feat.shape == (H, W, D) and mask.sum() > 1000
    for c in range(D):
        np.testing.assert_allclose(g.feat[..., c][mask], g.xyz_obj[..., c % 3][mask] * (1 + c), rtol=1e-5, atol=1e-5)


def test_bad_inputs(renderer, meshes):
    with pytest.raises(ValueError, match="poses"):
        renderer.render(meshes, scene_poses()[:2], K)
    a = meshes[0].with_features(np.zeros((len(meshes[0].vertices), 3)))
    b = meshes[1].with_features(np.zeros((len(meshes[1].vertices), 4)))
    with pytest.raises(ValueError, match="different feature dimensions"):
        renderer.render([a, b], scene_poses()[:2], K)


def test_projection_matrix_maps_principal_point_and_clip_planes():
    P = opencv_projection(K, W, H)
    for z, ndc_z in ((NEAR_M, -1.0), (FAR_M, 1.0)):
        clip = P @ np.array([0.0, 0.0, z, 1.0])
        ndc = clip[:3] / clip[3]
        # principal point (cx, cy) -> window (cx + 0.5, cy + 0.5)
        np.testing.assert_allclose((ndc[0] + 1) * W / 2, K[0, 2] + 0.5)
        np.testing.assert_allclose((ndc[1] + 1) * H / 2, K[1, 2] + 0.5)
        np.testing.assert_allclose(ndc[2], ndc_z)


def cube_mesh(half: float = 0.03, flip: bool = False) -> Mesh:
    """A closed cube, faces counter-clockwise seen from outside (``flip``: inside-out)."""
    v = np.array([[x, y, z] for x in (-half, half) for y in (-half, half) for z in (-half, half)])
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    f = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))])
    return Mesh("cube", v, f[:, ::-1] if flip else f)


def test_closed_outward_meshes(meshes):
    from refiner.gbuffer import closed_outward

    assert closed_outward(cube_mesh()) and not closed_outward(cube_mesh(flip=True))
    assert not closed_outward(plane_mesh(0.05, 0.05))  # open
    assert all(closed_outward(m) for m in meshes)  # YCB models once their UV seams are welded


def test_back_face_culling_keeps_the_image(renderer, meshes):
    """Culled render of the YCB scene: same instance map; object coordinates equal but at a few depth-buffer
    ties near silhouettes. Open meshes are drawn whole whichever side faces the camera."""
    T = scene_poses()
    full, culled = renderer.render(meshes, T, K), renderer.render(meshes, T, K, cull_back_faces=True)
    assert np.array_equal(culled.inst, full.inst)
    differ = (culled.xyz_obj != full.xyz_obj).any(-1)
    assert differ.sum() <= 1e-3 * (full.inst > 0).sum()
    assert np.abs(culled.xyz_obj - full.xyz_obj).max() < 1e-3  # metres
    plane = plane_mesh(0.04, 0.03)
    for angle in (0.0, np.pi):  # the plane's back, then its front towards the camera
        T_p = make_T(axis_angle_to_rot(np.array([0.0, 1.0, 0.0]), angle), np.array([0.0, 0.0, 1.0]))[None]
        culled = renderer.render([plane], T_p, K, cull_back_faces=True).inst
        assert (culled > 0).sum() > 1000 and np.array_equal(culled, renderer.render([plane], T_p, K).inst)
    cube = cube_mesh()
    front = make_T(axis_angle_to_rot(np.array([1.0, 1.0, 0.0]) / np.sqrt(2), 0.6), np.array([0.0, 0.0, 0.5]))[None]
    assert np.array_equal(
        renderer.render([cube], front, K, cull_back_faces=True).inst, renderer.render([cube], front, K).inst
    )
