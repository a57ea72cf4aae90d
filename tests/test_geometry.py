import numpy as np
import pytest

from refiner import geometry as g


def test_quat_roundtrip_and_convention():
    # 90 deg about z: (w, x, y, z) = (cos45, 0, 0, sin45) maps x-axis to y-axis.
    q = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])
    R = g.quat_to_rot(q)
    np.testing.assert_allclose(R @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    rng = np.random.default_rng(0)
    Rs = g.random_rotation(rng, 50)
    np.testing.assert_allclose(g.quat_to_rot(g.rot_to_quat(Rs)), Rs, atol=1e-10)
    assert (g.rot_to_quat(Rs)[:, 0] >= 0).all()


def test_check_quat_flags_bad_norm_and_nan():
    ok = g.check_quat(np.array([[1, 0, 0, 0], [0.5, 0, 0, 0], [np.nan, 0, 0, 1], [0.999, 0.01, 0, 0]]))
    assert ok.tolist() == [True, False, False, True]


def test_invert_and_make():
    rng = np.random.default_rng(1)
    T = g.make_T(g.random_rotation(rng), [0.1, -0.2, 0.7])
    np.testing.assert_allclose(T @ g.invert_T(T), np.eye(4), atol=1e-12)


def test_orthonormalize_det_guard():
    rng = np.random.default_rng(2)
    R = g.random_rotation(rng)
    noisy = R + 1e-3 * rng.normal(size=(3, 3))
    Ro = g.orthonormalize(noisy)
    assert g.is_rotation(Ro, tol=1e-9)
    np.testing.assert_allclose(Ro, R, atol=5e-3)
    reflected = R @ np.diag([1, 1, -1])
    assert np.linalg.det(g.orthonormalize(reflected)) == pytest.approx(1.0)


def test_rotation_angle_and_perturb():
    R = g.axis_angle_to_rot(np.array([0, 0, 1.0]), 0.3)
    assert g.rotation_angle_rad(R, np.eye(3)) == pytest.approx(0.3)
    rng = np.random.default_rng(3)
    T = g.make_T(np.eye(3), [0, 0, 1])
    for _ in range(20):
        P = g.perturb_pose(T, rng, np.deg2rad(45), 0.05)
        assert g.rotation_angle_rad(P[:3, :3], T[:3, :3]) <= np.deg2rad(45) + 1e-9
        assert np.abs(P[:3, 3] - T[:3, 3]).max() <= 0.05
    assert not g.is_rotation(np.full((3, 3), np.nan))


def test_scale_intrinsics_keeps_pixel_centres():
    """Downsampling by s: a point projecting to the centre of full-res pixel block (s·u + (s−1)/2) lands on
    low-res pixel u (the coarse-to-fine refinement levels rely on it)."""
    K = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
    Ks = g.scale_intrinsics(K, 1 / 4)
    X = np.array([0.013, -0.02, 0.6])
    full = (K @ X)[:2] / X[2]
    low = (Ks @ X)[:2] / X[2]
    assert np.allclose(4 * low + 1.5, full)
    np.testing.assert_allclose(g.scale_intrinsics(K, 0.5, 0.25)[1, 1], K[1, 1] / 4)
