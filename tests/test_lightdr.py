"""LightDR: image gradients, occlusion test, dilation, pose Jacobian, pose update.

Hand-built G-buffers (tiny arrays, exact ray-cast spheres/planes from ``lightdr_scenes``) check the maths
without OpenGL; the ``gl`` tests use the real YCB meshes and the project's G-buffer renderer.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lightdr_scenes import Shape, raycast

from refiner.geometry import axis_angle_to_rot, is_rotation, make_T
from refiner.lightdr import (
    apply_delta,
    delta_matrix,
    dilate_masks,
    dilated_pixels,
    image_gradients,
    occlusion_valid,
    pose_gradient,
)

torch.set_num_threads(1)


def _cos(a, b):
    return float(np.dot(a, b) / (np.linalg.norm(a) * np.linalg.norm(b)))


def _loss(feat, A_obs):
    """Full-image squared difference Σ_p Σ_c (A_R − A_O)² (FD reference loss; pixels outside the dilated
    masks do not move to first order, so its derivative is what pose_gradient approximates)."""
    return float(((np.asarray(feat, np.float64) - A_obs) ** 2).sum())


def _analytic_and_fd(render, T0, K, A_obs, h_trans=0.002, h_rot=0.01, **kw):
    """(analytic (N,6), central finite differences (N,6)) of the full-image loss at T0; A_obs (H,W,D)."""
    g = render(T0)
    img = torch.from_numpy(g.feat).permute(2, 0, 1)
    dL = 2.0 * (img - torch.from_numpy(A_obs.astype(np.float32)).permute(2, 0, 1))
    analytic = pose_gradient(g, img, dL, T0, K, **kw).double().numpy()
    N = len(T0)
    fd = np.zeros((N, 6))
    for o in range(N):
        for k in range(6):
            e = np.zeros((N, 6))
            e[o, k] = h_trans if k < 3 else h_rot
            fd[o, k] = (
                _loss(render(apply_delta(T0, e)).feat, A_obs) - _loss(render(apply_delta(T0, -e)).feat, A_obs)
            ) / (2 * e[o, k])
    return analytic, fd


# ---------------------------------------------------------------- image gradients
def test_image_gradients_central_difference_in_pixels():
    H, W = 4, 5
    y, x = torch.meshgrid(torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32), indexing="ij")
    img = torch.stack([3.0 * x, -2.0 * y + x * x])
    gx, gy = image_gradients(img)
    assert torch.allclose(gx[0, :, 1:-1], torch.full((H, W - 2), 3.0))
    assert torch.allclose(gx[0, :, 0], torch.full((H,), 1.5))  # replicate border: half one-sided
    assert torch.allclose(gy[0], torch.zeros(H, W))
    assert torch.allclose(gy[1, 1:-1], torch.full((H - 2, W), -2.0))
    assert torch.allclose(gx[1, :, 1:-1], 2.0 * x[:, 1:-1])  # central difference of x² is exactly 2x


def test_sparse_image_gradients_same_bits_in_both_memory_layouts():
    """Channels-first images (a torch.cat of images) gather per channel plane, channels-last ones per row:
    the same values as the dense central differences, bit for bit."""
    from refiner.lightdr import sparse_image_gradients

    g = torch.Generator().manual_seed(1)
    hwc = torch.randn(7, 9, 5, generator=g)
    pix = torch.tensor([0, 8, 9, 30, 62, 54, 40])
    gx, gy = image_gradients(hwc.permute(2, 0, 1))
    dense = (gx.reshape(5, -1)[:, pix].T, gy.reshape(5, -1)[:, pix].T)
    for img in (hwc.permute(2, 0, 1), hwc.permute(2, 0, 1).contiguous()):
        sx, sy = sparse_image_gradients(img, pix)
        assert sx.shape == (7, 5) and sx.is_contiguous()
        assert torch.equal(sx, dense[0]) and torch.equal(sy, dense[1])


# ---------------------------------------------------------------- occlusion test and dilation
def _two_boxes():
    """Object 1 (depth 1.0) left of object 2 (depth 0.5, closer), touching; 5×6 image."""
    inst = torch.tensor(
        [
            [0, 0, 0, 0, 0, 0],
            [0, 1, 1, 2, 2, 0],
            [0, 1, 1, 2, 2, 0],
            [0, 0, 0, 0, 0, 0],
            [0, 0, 0, 0, 0, 0],
        ],
        dtype=torch.int32,
    )
    depth = torch.where(inst == 1, 1.0, torch.where(inst == 2, 0.5, 0.0))
    y, x = torch.meshgrid(torch.arange(5.0), torch.arange(6.0), indexing="ij")
    xyz = torch.stack([y, x, 10 * y + x], -1)
    return inst, depth, xyz


def test_occlusion_valid_marks_far_side_of_occlusion_edge():
    inst, depth, _ = _two_boxes()
    valid = occlusion_valid(inst, depth)
    expected = torch.ones(5, 6, dtype=torch.bool)
    expected[1, 2] = expected[2, 2] = False  # object 1's column next to the closer object 2
    assert torch.equal(valid, expected)
    # Swap the depth order: now object 2's touching column is invalid instead.
    valid = occlusion_valid(inst, torch.where(inst == 1, 0.5, torch.where(inst == 2, 1.0, 0.0)))
    expected = torch.ones(5, 6, dtype=torch.bool)
    expected[1, 3] = expected[2, 3] = False
    assert torch.equal(valid, expected)


def test_occlusion_valid_equal_depth_and_diagonal_neighbour():
    inst = torch.tensor([[1, 0, 0], [0, 2, 0], [0, 0, 3]], dtype=torch.int32)
    depth = torch.tensor([[2.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]])
    valid = occlusion_valid(inst, depth)
    # 1 is behind its diagonal neighbour 2; 2 and 3 have equal depth: neither is "closer".
    assert torch.equal(valid, torch.tensor([[False, True, True], [True, True, True], [True, True, True]]))


def test_dilate_masks_grows_one_pixel_through_valid_windows_only():
    inst, depth, xyz = _two_boxes()
    valid = occlusion_valid(inst, depth)
    masks, xyz_dil = dilate_masks(inst, valid, xyz)
    exp1 = torch.zeros(5, 6, dtype=torch.bool)
    exp1[1:3, 1:3] = True
    for p in [(0, 0), (1, 0), (2, 0), (3, 0)]:  # windows touching (1,2)/(2,2) are blocked
        exp1[p] = True
    exp2 = torch.zeros(5, 6, dtype=torch.bool)
    exp2[1:3, 3:5] = True
    for p in [(0, 4), (0, 5), (1, 5), (2, 5), (3, 4), (3, 5)]:
        exp2[p] = True
    assert torch.equal(masks[0], exp1)
    assert torch.equal(masks[1], exp2)
    # Ring pixels copy the first in-mask neighbour in NEIGHBOUR_OFFSETS (raster) order.
    src = {
        (0, 0, 0): (1, 1),
        (0, 1, 0): (1, 1),
        (0, 2, 0): (1, 1),
        (0, 3, 0): (2, 1),
        (1, 0, 4): (1, 3),
        (1, 0, 5): (1, 4),
        (1, 1, 5): (1, 4),
        (1, 2, 5): (1, 4),
        (1, 3, 4): (2, 3),
        (1, 3, 5): (2, 4),
    }
    for (o, y, x), (sy, sx) in src.items():
        assert torch.equal(xyz_dil[o, y, x], xyz[sy, sx]), (o, y, x)
    # In-mask pixels keep their own coordinates.
    assert torch.equal(xyz_dil[1, 2, 3], xyz[2, 3])


def test_dilation_ring_shared_by_two_objects_and_marked():
    inst = torch.zeros(3, 5, dtype=torch.int32)
    inst[1, 1], inst[1, 3] = 1, 2  # one background pixel (1, 2) between them
    valid = torch.ones(3, 5, dtype=torch.bool)
    dp = dilated_pixels(inst, valid, torch.zeros(3, 5, 3))
    # Each object's ring is its full 3x3 neighbourhood (8 pixels); column 2 joins both rings.
    assert int(dp.ring.sum()) == 16
    for y in range(3):
        assert int((dp.ring & (dp.pix == y * 5 + 2)).sum()) == 2
    masks, _ = dilate_masks(inst, valid, torch.zeros(3, 5, 3))
    assert masks[0, :, 0:3].all() and not masks[0, :, 3:].any()
    assert masks[1, :, 2:5].all() and not masks[1, :, :2].any()


# ---------------------------------------------------------------- pose update
def test_delta_matrix_and_apply_delta_ordering():
    rng = np.random.default_rng(0)
    T0 = make_T(axis_angle_to_rot(rng.normal(size=3), 0.7), [0.1, -0.05, 0.8])[None]
    d = np.array([[1e-4, -2e-4, 3e-4, 2e-4, -1e-4, 3e-4]])
    M = delta_matrix(d)[0]
    assert np.allclose(M, [[1, -3e-4, -1e-4, 1e-4], [3e-4, 1, -2e-4, -2e-4], [1e-4, 2e-4, 1, 3e-4], [0, 0, 0, 1]])
    T = apply_delta(T0, d)
    assert np.allclose(T, T0 @ M, atol=1e-7)  # SVD only removes O(δ²)
    # α, β, γ are rotations about the object's x, y, z axes; (a, b, c) translate along them.
    for k, axis in zip(range(3, 6), np.eye(3)):
        e = np.zeros((1, 6))
        e[0, k] = 1e-3
        assert np.allclose(apply_delta(T0, e), T0 @ make_T(axis_angle_to_rot(axis, 1e-3), np.zeros(3)), atol=1e-9)
    e = np.array([[0.0, 0.02, 0.0, 0, 0, 0]])
    assert np.allclose(apply_delta(T0, e)[0, :3, 3], T0[0, :3, 3] + 0.02 * T0[0, :3, 1])


def test_apply_delta_large_steps_stay_rotations_and_torch_roundtrip():
    rng = np.random.default_rng(1)
    T0 = np.stack([make_T(axis_angle_to_rot(rng.normal(size=3), a), rng.normal(size=3)) for a in (0.1, 2.0, 3.0)])
    d = rng.normal(scale=0.5, size=(3, 6))
    T = apply_delta(T0, d)
    assert is_rotation(T[:, :3, :3], tol=1e-9).all()
    assert np.allclose(np.linalg.det(T[:, :3, :3]), 1.0)
    Tt = apply_delta(torch.as_tensor(T0), torch.as_tensor(d))
    assert isinstance(Tt, torch.Tensor) and torch.allclose(Tt, torch.as_tensor(T))
    # A delta whose linear matrix has det < 0 must still give det +1.
    flip = apply_delta(np.eye(4)[None], np.array([[0, 0, 0, 0.0, 0.0, 3.0]]))
    assert np.linalg.det(flip[0, :3, :3]) > 0.99


# ---------------------------------------------------------------- gradients on hand-built scenes
K_SMALL = np.array([[500.0, 0, 160], [0, 500.0, 120], [0, 0, 1]])


def _sphere_scene():
    r1, r2 = 0.05, 0.06
    shapes = [
        Shape("sphere", r1, lambda X: X / r1),
        Shape("sphere", r2, lambda X: np.stack([X[..., 0], 2 * X[..., 1], X[..., 2]], -1) / r2),
    ]
    T_gt = np.stack(
        [
            make_T(axis_angle_to_rot([0, 1, 0], 0.3), [0.0, 0, 0.6]),
            make_T(axis_angle_to_rot([1, 0, 0], 0.5), [0.07, 0.02, 0.75]),
        ]
    )  # sphere 2 partly hidden
    T0 = apply_delta(
        T_gt, np.array([[0.004, -0.003, 0.005, 0.05, -0.04, 0.06], [-0.004, 0.004, -0.006, -0.05, 0.05, 0.04]])
    )
    render = lambda T: raycast(shapes, T, K_SMALL, 320, 240)  # noqa: E731
    return render, T_gt, T0


def test_pose_gradient_matches_finite_differences_with_occlusion():
    """Two ray-cast spheres, the front one hiding part of the back one. Smooth features (object
    coordinates / radius), h = 2 mm (≈ 1.5 px) and 0.01 rad: the FD of the full-image loss averages the
    pixel quantisation of the silhouettes."""
    render, T_gt, T0 = _sphere_scene()
    g = render(T0)
    assert (g.inst == 2).sum() > 1000 and (g.inst == 1).sum() > 1000
    analytic, fd = _analytic_and_fd(render, T0, K_SMALL, render(T_gt).feat)
    for o in range(2):
        assert _cos(analytic[o, :3], fd[o, :3]) >= 0.9, (o, analytic[o], fd[o])
        assert _cos(analytic[o, 3:], fd[o, 3:]) >= 0.9, (o, analytic[o], fd[o])


def test_occlusion_test_keeps_background_gradient_clean_on_spheres():
    """Without the occlusion test the back sphere's edge pixels pick up the occluder's step (paper IV-A)."""
    render, T_gt, T0 = _sphere_scene()
    analytic, fd = _analytic_and_fd(render, T0, K_SMALL, render(T_gt).feat)
    g = render(T0)
    img = torch.from_numpy(g.feat).permute(2, 0, 1)
    dL = 2.0 * (img - torch.from_numpy(render(T_gt).feat).permute(2, 0, 1))
    plain = pose_gradient(g, img, dL, T0, K_SMALL, occlusion_test=False).double().numpy()
    assert _cos(analytic[1, :3], fd[1, :3]) > _cos(plain[1, :3], fd[1, :3]) + 0.05
    assert _cos(analytic[1, 3:], fd[1, 3:]) > _cos(plain[1, 3:], fd[1, 3:]) + 0.2
    # The front sphere's own edge is handled identically either way (its pixels are all valid).
    assert _cos(analytic[0], plain[0]) > 0.99


def test_background_plane_gradient_not_polluted_by_occluder_edge():
    """A uniform plane fills the frame behind a sphere: moving the plane changes nothing in the image, so
    its true gradient is exactly 0. Only the occlusion test gives that; the occluder still gets its own."""
    shapes = [
        Shape("sphere", 0.05, lambda X: 0.5 + X / 0.1),
        Shape("rect", (2.0, 2.0), lambda X: np.broadcast_to([0.3, 0.7, 0.2], X.shape)),
    ]
    T = np.stack([make_T(np.eye(3), [0.0, 0.0, 0.6]), make_T(axis_angle_to_rot([1, 1, 0], 0.2), [0, 0, 1.0])])
    T_obs = T.copy()
    T_obs[0, :3, 3] += [0.01, -0.005, 0.0]
    g = raycast(shapes, T, K_SMALL, 320, 240)
    assert (g.inst == 0).sum() == 0
    img = torch.from_numpy(g.feat).permute(2, 0, 1)
    dL = 2.0 * (img - torch.from_numpy(raycast(shapes, T_obs, K_SMALL, 320, 240).feat).permute(2, 0, 1))
    grad = pose_gradient(g, img, dL, T, K_SMALL).numpy()
    plain = pose_gradient(g, img, dL, T, K_SMALL, occlusion_test=False).numpy()
    assert np.abs(grad[1]).max() == 0.0
    assert np.abs(plain[1]).max() > 1.0
    # The sphere is pulled towards the observation (+x, −y in camera = object axes here).
    assert grad[0, 0] < 0 and grad[0, 1] > 0


def test_pose_gradient_uses_true_depth_pinhole_jacobian():
    """Doubling the distance (and the size, so the image is identical) halves the translation gradient
    (J_proj ∝ 1/z) and leaves the rotation gradient unchanged."""

    def scene(scale):
        r = 0.05 * scale
        shapes = [Shape("sphere", r, lambda X: X / r)]
        T = make_T(axis_angle_to_rot([0, 1, 0], 0.3), [0.01 * scale, 0, 0.6 * scale])[None]
        T_obs = apply_delta(T, np.array([[0.003 * scale, 0, 0, 0.05, 0, 0]]))
        g = raycast(shapes, T, K_SMALL, 320, 240)
        img = torch.from_numpy(g.feat).permute(2, 0, 1)
        dL = 2 * (img - torch.from_numpy(raycast(shapes, T_obs, K_SMALL, 320, 240).feat).permute(2, 0, 1))
        return pose_gradient(g, img, dL, T, K_SMALL).double().numpy()[0]

    g1, g2 = scene(1.0), scene(2.0)
    assert np.allclose(g2[:3], g1[:3] / 2, rtol=1e-3, atol=1e-2 * np.abs(g1[:3]).max())
    assert np.allclose(g2[3:], g1[3:], rtol=1e-3, atol=1e-2 * np.abs(g1[3:]).max())


@pytest.mark.cuda
def test_pose_gradient_cuda_matches_cpu():
    render, T_gt, T0 = _sphere_scene()
    g = render(T0)
    img = torch.from_numpy(g.feat).permute(2, 0, 1)
    dL = 2.0 * (img - torch.from_numpy(render(T_gt).feat).permute(2, 0, 1))
    cpu = pose_gradient(g, img, dL, T0, K_SMALL)
    cuda = pose_gradient(g, img.cuda(), dL.cuda(), T0, K_SMALL)
    assert cuda.device.type == "cuda"
    assert torch.allclose(cuda.cpu(), cpu, rtol=1e-4, atol=1e-3 * float(cpu.abs().max()))


# ---------------------------------------------------------------- real meshes, OpenGL G-buffer
@pytest.fixture(scope="module")
def gl_renderer_cls():
    from refiner.gl import GLUnavailableError

    try:
        from refiner.gbuffer import GBufferRenderer

        GBufferRenderer(8, 8)
    except GLUnavailableError as err:  # pragma: no cover - depends on the machine
        pytest.skip(f"no headless GL: {err}")
    return GBufferRenderer


def _ycb_meshes(ycbv_root, names):
    from refiner.mesh import load_mesh
    from refiner.oracle import with_oracle_features

    return with_oracle_features([load_mesh(ycbv_root / "models" / n / "textured.obj") for n in names])


@pytest.mark.slow
@pytest.mark.gl
def test_sign_of_each_pose_parameter_on_ycb_keyframe(ycbv_root, gl_renderer_cls):
    """Perturb the GT pose of every object of keyframe 0048/000001 by +ε in one parameter (5 mm / 0.02 rad);
    the gradient of the loss against the GT oracle render is positive in that component for every object."""
    from bench.datasets.ycbv import YCBVideo
    from refiner.oracle import OracleAbstraction

    ds = YCBVideo(ycbv_root)
    frame = ds.frame("0048/000001")
    T_gt = np.stack([o.T_cam_obj for o in frame.objects])
    meshes = _ycb_meshes(ycbv_root, [ds.class_names[o.class_id - 1] for o in frame.objects])
    renderer = gl_renderer_cls(640, 480)
    A_obs = OracleAbstraction(renderer, meshes).observe(T_gt, frame.K)
    for k in range(6):
        d = np.zeros((len(T_gt), 6))
        d[:, k] = 0.005 if k < 3 else 0.02
        T = apply_delta(T_gt, d)
        g = renderer.render(meshes, T, frame.K)
        img = torch.from_numpy(g.feat).permute(2, 0, 1)
        grad = pose_gradient(g, img, 2.0 * (img - A_obs), T, frame.K)
        assert (grad[:, k] > 0).all(), (k, grad[:, k])


@pytest.mark.gl
def test_finite_differences_two_ycb_objects_with_occlusion(ycbv_root, gl_renderer_cls):
    """Sugar box partly in front of the cracker box (real meshes, 320×240, oracle features, h = 2 mm and
    0.01 rad). Measured cosines ≈ 0.99 / 0.99 (front) and 1.00 / 1.00 (back). (With the small soup can
    in front its rotation cosine is only ≈ 0.90: its rotation signal is mostly the occlusion edge, where
    the blocked ring leaves LightDR half the step.)"""
    meshes = _ycb_meshes(ycbv_root, ["004_sugar_box", "003_cracker_box"])
    K = np.array([[533.0, 0, 159.5], [0, 533.0, 119.5], [0, 0, 1]])
    T_gt = np.stack(
        [
            make_T(axis_angle_to_rot([1, 0.3, 0], 1.9), [0.02, 0.02, 0.55]),
            make_T(axis_angle_to_rot([0.2, 1, 0.1], 2.5), [-0.04, 0.0, 0.75]),
        ]
    )
    renderer = gl_renderer_cls(320, 240)
    render = lambda T: renderer.render(meshes, T, K)  # noqa: E731
    g = render(T_gt)
    assert occlusion_valid(torch.from_numpy(g.inst), torch.from_numpy(g.depth)).logical_not().sum() > 20
    T0 = apply_delta(
        T_gt, np.array([[0.003, -0.003, 0.004, 0.03, -0.03, 0.04], [-0.004, 0.003, -0.005, -0.03, 0.04, 0.03]])
    )
    analytic, fd = _analytic_and_fd(render, T0, K, g.feat.astype(np.float64))
    for o in range(2):
        assert _cos(analytic[o, :3], fd[o, :3]) >= 0.9, (o, analytic[o], fd[o])
        assert _cos(analytic[o, 3:], fd[o, 3:]) >= 0.9, (o, analytic[o], fd[o])
