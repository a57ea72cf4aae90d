"""ADD, ADD-S, rotation and translation error on hand-computed cases."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from metrics import add, adds, model_tree, rotation_error_deg, translation_error
from metrics.pose_error import adds_naive


def rot_z(angle_rad: float) -> np.ndarray:
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture
def cloud() -> np.ndarray:
    return np.random.default_rng(0).normal(scale=0.05, size=(300, 3))


def random_poses(rng: np.random.Generator, n: int):
    R = Rotation.random(n, random_state=rng).as_matrix()
    t = rng.normal(scale=0.3, size=(n, 3)) + [0, 0, 1.0]
    return R, t


def test_identity_pose_scores_zero(cloud):
    R, t = np.eye(3), np.array([0.1, -0.2, 0.9])
    assert add(cloud, R, t, R, t) == pytest.approx(0.0, abs=1e-15)
    assert adds(cloud, R, t, R, t) == pytest.approx(0.0, abs=1e-12)


def test_add_of_pure_translation_offset_is_its_length(cloud):
    R = Rotation.random(random_state=1).as_matrix()
    t_gt = np.array([0.0, 0.0, 1.0])
    dt = np.array([0.003, -0.004, 0.012])  # |dt| = 0.013
    assert add(cloud, R, t_gt + dt, R, t_gt) == pytest.approx(0.013, abs=1e-15)


def test_add_of_rotation_about_centre_hand_computed():
    # Two points at (+-1 cm, 0, 0) rotated by 90 deg about z: each moves sqrt(2) cm.
    pts = np.array([[0.01, 0.0, 0.0], [-0.01, 0.0, 0.0]])
    t = np.array([0.0, 0.0, 1.0])
    assert add(pts, rot_z(np.pi / 2), t, np.eye(3), t) == pytest.approx(0.01 * np.sqrt(2), rel=1e-12)


def test_adds_of_symmetric_set_under_its_symmetry_is_zero_while_add_is_not():
    # A regular octagon in the xy plane is invariant to rotations by 45 deg about z.
    angles = np.arange(8) * np.pi / 4
    pts = 0.05 * np.stack([np.cos(angles), np.sin(angles), np.zeros(8)], axis=1)
    R_gt, t = np.eye(3), np.array([0.0, 0.1, 0.8])
    R_est = rot_z(np.pi / 4)
    assert adds(pts, R_est, t, R_gt, t) == pytest.approx(0.0, abs=1e-12)
    assert add(pts, R_est, t, R_gt, t) == pytest.approx(2 * 0.05 * np.sin(np.pi / 8), rel=1e-12)


def test_fast_adds_equals_naive_on_random_poses(cloud):
    rng = np.random.default_rng(2)
    R_est, t_est = random_poses(rng, 40)
    # Half the estimates close to GT (small errors, where nearest neighbours matter), half far.
    R_gt = R_est @ Rotation.from_rotvec(rng.normal(scale=0.2, size=(40, 3))).as_matrix()
    t_gt = t_est + rng.normal(scale=0.02, size=(40, 3))
    R_gt[20:], t_gt[20:] = random_poses(rng, 20)
    fast = adds(cloud, R_est, t_est, R_gt, t_gt, tree=model_tree(cloud))
    slow = adds_naive(cloud, R_est, t_est, R_gt, t_gt)
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
    assert (fast > 0).all()


def test_adds_never_exceeds_add(cloud):
    rng = np.random.default_rng(3)
    R_est, t_est = random_poses(rng, 25)
    R_gt, t_gt = random_poses(rng, 25)
    assert (adds(cloud, R_est, t_est, R_gt, t_gt) <= add(cloud, R_est, t_est, R_gt, t_gt) + 1e-15).all()


def test_batch_shapes_and_broadcasting(cloud):
    rng = np.random.default_rng(4)
    R_est, t_est = random_poses(rng, 6)
    R_gt, t_gt = random_poses(rng, 6)
    R_est, t_est, R_gt, t_gt = (
        R_est.reshape(2, 3, 3, 3),
        t_est.reshape(2, 3, 3),
        R_gt.reshape(2, 3, 3, 3),
        t_gt.reshape(2, 3, 3),
    )
    a = add(cloud, R_est, t_est, R_gt, t_gt)
    s = adds(cloud, R_est, t_est, R_gt, t_gt)
    assert a.shape == s.shape == (2, 3)
    assert a[1, 2] == pytest.approx(add(cloud, R_est[1, 2], t_est[1, 2], R_gt[1, 2], t_gt[1, 2]), rel=1e-14)
    assert s[0, 1] == pytest.approx(adds(cloud, R_est[0, 1], t_est[0, 1], R_gt[0, 1], t_gt[0, 1]), rel=1e-14)
    # one GT broadcast against many estimates
    assert add(cloud, R_est, t_est, np.eye(3), np.zeros(3)).shape == (2, 3)
    assert rotation_error_deg(R_est, R_gt).shape == (2, 3)
    assert translation_error(t_est, t_gt).shape == (2, 3)
    assert np.ndim(add(cloud, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3))) == 0


def test_chunked_batches_match_single_calls(cloud, monkeypatch):
    import metrics.pose_error as pe

    monkeypatch.setattr(pe, "CHUNK_POINTS", 2 * len(cloud))  # two instances per chunk, odd count
    rng = np.random.default_rng(5)
    R_est, t_est = random_poses(rng, 7)
    R_gt, t_gt = random_poses(rng, 7)
    a = pe.add(cloud, R_est, t_est, R_gt, t_gt)
    s = pe.adds(cloud, R_est, t_est, R_gt, t_gt)
    for i in range(7):
        assert a[i] == pytest.approx(pe.add(cloud, R_est[i], t_est[i], R_gt[i], t_gt[i]), rel=1e-14)
        assert s[i] == pytest.approx(pe.adds_naive(cloud, R_est[i], t_est[i], R_gt[i], t_gt[i]), abs=1e-12)


def test_non_finite_estimate_is_a_miss(cloud):
    R = np.stack([np.eye(3), np.full((3, 3), np.nan)])
    t = np.array([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]])
    assert add(cloud, R, t, np.eye(3), t).tolist() == [0.0, np.inf]
    s = adds(cloud, R, t, np.eye(3), t)
    assert s[0] == pytest.approx(0.0, abs=1e-12) and s[1] == np.inf


def test_rotation_error_of_known_angles():
    assert rotation_error_deg(rot_z(np.radians(30.0)), np.eye(3)) == pytest.approx(30.0, abs=1e-9)
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    R_gt = Rotation.random(random_state=6).as_matrix()
    R_est = Rotation.from_rotvec(np.radians(123.0) * axis).as_matrix() @ R_gt
    assert rotation_error_deg(R_est, R_gt) == pytest.approx(123.0, abs=1e-9)
    assert rotation_error_deg(rot_z(np.pi), np.eye(3)) == pytest.approx(180.0, abs=1e-6)
    assert rotation_error_deg(np.eye(3), np.eye(3)) == 0.0


def test_translation_error_is_euclidean():
    assert translation_error(np.array([0.3, 0.0, 0.4]), np.zeros(3)) == pytest.approx(0.5)


def test_bad_shapes_are_rejected(cloud):
    with pytest.raises(ValueError, match="pts"):
        add(cloud[:, :2], np.eye(3), np.zeros(3), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="R_est"):
        add(cloud, np.eye(4), np.zeros(3), np.eye(3), np.zeros(3))
    with pytest.raises(ValueError, match="tree"):
        adds(cloud, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), tree=model_tree(cloud[:10]))
    with pytest.raises(ValueError, match="tree"):
        adds(cloud, np.eye(3), np.zeros(3), np.eye(3), np.zeros(3), tree=model_tree(cloud + 0.001))


def test_non_orthogonal_estimate_is_scored_like_the_toolbox(cloud):
    rng = np.random.default_rng(7)
    R_est, t_est = random_poses(rng, 3)
    R_gt, t_gt = random_poses(rng, 3)
    R_est[1] *= 1.1  # scaled: not an isometry
    np.testing.assert_allclose(
        adds(cloud, R_est, t_est, R_gt, t_gt), adds_naive(cloud, R_est, t_est, R_gt, t_gt), rtol=0, atol=1e-12
    )


@pytest.mark.parametrize("n_points", [1, 2, 300, 2620])
def test_point_grid_distances_equal_pykdtree_bit_for_bit(n_points):
    from pykdtree.kdtree import KDTree

    from metrics.nearest import PointGrid

    rng = np.random.default_rng(n_points)
    pts = rng.normal(scale=0.05, size=(n_points, 3)) * [1.0, 0.5, 0.2]
    # queries on the surface, near it, across the grid's reach and far outside it
    query = np.concatenate(
        [
            pts[rng.integers(0, n_points, 500)] + rng.normal(scale=s, size=(500, 3))
            for s in (0.0, 1e-3, 5e-3, 0.02, 0.2, 3.0)
        ]
    )
    expected, _ = KDTree(pts).query(query, k=1)
    got = PointGrid(pts).nearest_distance(query)
    assert got.tobytes() == expected.tobytes()


def test_point_grid_on_repeated_and_collinear_points():
    from pykdtree.kdtree import KDTree

    from metrics.nearest import PointGrid

    rng = np.random.default_rng(8)
    for pts in (np.tile([[0.01, 0.02, 0.5]], (50, 1)), np.outer(np.linspace(-0.1, 0.1, 200), [1.0, 2.0, -1.0])):
        query = rng.normal(scale=0.1, size=(2000, 3))
        expected, _ = KDTree(pts).query(query, k=1)
        assert PointGrid(pts).nearest_distance(query).tobytes() == expected.tobytes()


def test_small_and_large_queries_give_the_same_bits(cloud, monkeypatch):
    import metrics.pose_error as pe

    rng = np.random.default_rng(9)
    R_est, t_est = random_poses(rng, 12)
    R_gt = R_est @ Rotation.from_rotvec(rng.normal(scale=0.1, size=(12, 3))).as_matrix()
    t_gt = t_est + rng.normal(scale=0.01, size=(12, 3))
    kd_tree = model_tree(cloud)
    via_kd = adds(cloud, R_est, t_est, R_gt, t_gt, tree=kd_tree)
    assert kd_tree._grid is None  # 12 x 300 queries: below the grid threshold
    monkeypatch.setattr(pe, "GRID_MIN_QUERIES", 1)
    grid_tree = model_tree(cloud)
    via_grid = adds(cloud, R_est, t_est, R_gt, t_gt, tree=grid_tree)
    assert grid_tree._grid is not None and via_grid.tobytes() == via_kd.tobytes()


def test_box_tree_from_its_state_answers_like_the_built_one_and_rejects_a_bad_state():
    from pykdtree.kdtree import KDTree

    from metrics.nearest import BoxTree

    rng = np.random.default_rng(12)
    pts = rng.normal(scale=0.05, size=(700, 3))
    query = np.concatenate([rng.normal(scale=s, size=(300, 3)) for s in (0.01, 0.3)] + [[[np.nan, 0.0, 0.0]]])
    rows = np.arange(len(query))
    built, restored = np.empty(len(query)), np.empty(len(query))
    tree = BoxTree(pts)
    tree.nearest_distance_into(query, rows, built)
    BoxTree.from_state(pts, tree.state()).nearest_distance_into(query, rows, restored)
    expected, _ = KDTree(pts).query(query[:-1], k=1)
    assert built[:-1].tobytes() == expected.tobytes() and built[-1] == np.inf  # non-finite query: inf
    assert restored.tobytes() == built.tobytes()
    bad = dict(tree.state(), perm=np.zeros(700, dtype=np.int64))  # not a permutation
    with pytest.raises(ValueError):
        BoxTree.from_state(pts, bad)
    with pytest.raises(ValueError):
        BoxTree.from_state(pts[:-1], tree.state())  # other points
