"""refine_scene: the exact AdaGrad recursion, best-so-far tracking, the pluggable abstract render, and
convergence on the GT oracle with real YCB meshes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from lightdr_scenes import RaycastRenderer, Shape, two_spheres, ycb_oracle_scene

from refiner.geometry import axis_angle_to_rot, make_T, random_rotation, rotation_angle_rad
from refiner.lightdr import apply_delta, dilate_masks, occlusion_valid, pose_gradient
from refiner.presets import RENDER_DETAILS
from refiner.refine import RefineConfig, object_radius, optimiser_basis, pyramid_loss, ray_frame, refine_scene

torch.set_num_threads(1)

K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
FULL = RENDER_DETAILS["full"]
"""Every iteration at full resolution with the full meshes (no coarse-to-fine schedule): the paper's render."""
AUTHORS = dict(translation_frame="object", rotation_unit="radian", loss_pyramid=1, **FULL)
"""The authors' parametrisation, the paper's plain loss and render: AdaGrad state on LightDR's object-frame δ."""


def _spheres():
    return two_spheres(K)


def _masked_loss(g, A_obs_hwc):
    inst = torch.from_numpy(g.inst)
    masks, _ = dilate_masks(
        inst, occlusion_valid(inst, torch.from_numpy(g.depth)), torch.from_numpy(g.xyz_obj), num_objects=int(inst.max())
    )
    union = masks.any(0).numpy()
    return float((((g.feat.astype(np.float64) - A_obs_hwc) ** 2)[union]).sum())


def test_adagrad_recursion_matches_reference():
    """Authors' parametrisation: AdaGrad directly on the object-frame δ."""
    renderer, shapes, _, T0, A_obs = _spheres()
    cfg = RefineConfig(iterations=4, lr=1e-2, lr_decay=0.99, record_history=True, **AUTHORS)
    res = refine_scene(renderer, shapes, T0, K, A_obs, cfg)
    A_hwc = A_obs.permute(1, 2, 0).numpy().astype(np.float64)
    T, cache = T0.copy(), np.zeros((2, 6))
    assert len(res.pose_history) == 5 and len(res.loss) == 4
    for t in range(4):
        g = renderer.render(shapes, T, K)
        img = torch.from_numpy(g.feat).permute(2, 0, 1)
        grad = pose_gradient(g, img, 2.0 * (img - A_obs), T, K).double().numpy()
        assert res.loss[t] == pytest.approx(_masked_loss(g, A_hwc), rel=1e-4)
        cache += grad**2
        step = 1e-2 * 0.99**t * grad / (np.sqrt(cache) + 1e-8)
        T = apply_delta(T, -step)
        assert np.allclose(res.pose_history[t + 1], T, atol=1e-6), t
    assert np.allclose(res.poses, T, atol=1e-6)
    # First AdaGrad step is lr in every parameter (|g| / sqrt(g²) = 1).
    first = res.pose_history[1]
    assert np.allclose(np.abs(np.linalg.solve(T0, first)[:, :3, 3]), 1e-2, rtol=1e-3)


def test_recursion_on_ray_frame_and_radius_units():
    """Default parametrisation: AdaGrad state on ray-frame translation and radius-scaled rotation (δ = B θ,
    g_θ = Bᵀ g_δ); plain loss so that the gradient is the reference's."""
    renderer, shapes, _, T0, A_obs = _spheres()
    res = refine_scene(
        renderer,
        shapes,
        T0,
        K,
        A_obs,
        RefineConfig.preset("ray-pyramid", iterations=3, record_history=True, loss_pyramid=1, **FULL),
    )
    radius = np.array([0.04, 0.05])
    T, cache = T0.copy(), np.zeros((2, 6))
    for t in range(3):
        g = renderer.render(shapes, T, K)
        img = torch.from_numpy(g.feat).permute(2, 0, 1)
        grad = pose_gradient(g, img, 2.0 * (img - A_obs), T, K).double().numpy()
        Q = ray_frame(T[:, :3, 3])
        g_t = np.einsum("nji,nj->ni", Q, np.einsum("nij,nj->ni", T[:, :3, :3], grad[:, :3]))  # Qᵀ R g
        g_r = grad[:, 3:] / radius[:, None]
        theta_g = np.concatenate([g_t, g_r], 1)
        cache += theta_g**2
        step = 1e-2 * 0.99**t * theta_g / (np.sqrt(cache) + 1e-8)
        delta = np.concatenate(
            [
                np.einsum("nji,nj->ni", T[:, :3, :3], np.einsum("nij,nj->ni", Q, step[:, :3])),
                step[:, 3:] / radius[:, None],
            ],
            1,
        )
        T_next = apply_delta(T, -delta)
        if t == 0:  # first step: exactly lr along each ray-frame axis, lr / r radians about each object axis
            moved = np.einsum("nji,nj->ni", Q, T_next[:, :3, 3] - T[:, :3, 3])
            assert np.allclose(np.abs(moved), 1e-2, rtol=1e-6)
            angle = rotation_angle_rad(T_next[:, :3, :3], T[:, :3, :3])
            # |ω| = √3·lr/r of the linearised step; SVD-orthonormalising I + [ω]× gives the angle atan|ω|
            assert np.allclose(angle, np.arctan(np.sqrt(3) * 1e-2 / radius), rtol=1e-4)
        T = T_next
        assert np.allclose(res.pose_history[t + 1], T, atol=1e-6), t


def test_optimiser_basis_and_ray_frame():
    rng = np.random.default_rng(3)
    T = np.stack([make_T(random_rotation(rng), [0.1, -0.05, 0.8]), make_T(random_rotation(rng), [0, 0, 0.5])])
    Q = ray_frame(T[:, :3, 3])
    assert np.allclose(Q @ np.transpose(Q, (0, 2, 1)), np.eye(3), atol=1e-12) and np.allclose(np.linalg.det(Q), 1)
    assert np.allclose(Q[:, :, 2], T[:, :3, 3] / np.linalg.norm(T[:, :3, 3], axis=1, keepdims=True))
    assert np.allclose(Q[1], np.eye(3))  # on the optical axis the ray frame is the camera frame
    radius = np.array([0.1, 0.05])
    theta = np.array([[0.0, 0.0, 0.003, 0, 0, 0], [0.001, 0, 0, 0, 0, 0.002]])
    for frame in ("ray", "camera", "object"):
        B = optimiser_basis(T, RefineConfig(translation_frame=frame, rotation_unit="radius"), radius)
        T1 = apply_delta(T, np.einsum("nij,nj->ni", B, theta))
        moved = T1[:, :3, 3] - T[:, :3, 3]
        expected = {
            "ray": np.einsum("nij,nj->ni", Q, theta[:, :3]),
            "camera": theta[:, :3],
            "object": np.einsum("nij,nj->ni", T[:, :3, :3], theta[:, :3]),
        }[frame]
        assert np.allclose(moved, expected, atol=1e-12), frame
        # rotation in radius units: arc length 2 mm at r = 5 cm is 0.04 rad, about the object origin
        assert rotation_angle_rad(T1[1, :3, :3], T[1, :3, :3]) == pytest.approx(0.04, rel=1e-3)
    B = optimiser_basis(T, RefineConfig(rotation_unit="radian"), radius)
    assert np.allclose(B[:, 3:, 3:], np.eye(3))


def test_object_radius_and_config_validation():
    from refiner.mesh import Mesh

    cube = Mesh(
        "c",
        np.array([[-0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.05]], np.float32),
        np.zeros((1, 3), np.int32),
        None,
        None,
        None,
    )
    assert object_radius(cube) == pytest.approx(0.2)
    assert object_radius(Shape("rect", (0.03, 0.04), lambda X: X)) == pytest.approx(0.05)
    with pytest.raises(ValueError, match="radius"):
        object_radius(object())
    with pytest.raises(ValueError, match="translation_frame"):
        RefineConfig(translation_frame="world")
    with pytest.raises(ValueError, match="rotation_unit"):
        RefineConfig(rotation_unit="degree")
    with pytest.raises(ValueError, match="coarse_to_fine"):
        RefineConfig(coarse_to_fine=(0,))
    with pytest.raises(ValueError, match="loss_pyramid"):
        RefineConfig(loss_pyramid=0)


@pytest.mark.parametrize("levels", [1, 3])
def test_pyramid_loss_value_and_gradient(levels):
    """Value = Σ_l 4^l ‖avgpool_{2^l}(r)‖² (7×10 image: the last blocks are zero-padded); gradient = autograd's,
    zero outside the compared pixels."""
    H, W, D = 7, 10, 2
    rng = np.random.default_rng(0)
    mark = torch.from_numpy(rng.random(H * W) < 0.6)
    union = torch.nonzero(mark).squeeze(1)
    diff = torch.tensor(rng.normal(size=(len(union), D)), requires_grad=True)
    loss, at = pyramid_loss(diff.detach(), union, mark, H, W, levels)
    dL_dA = at(torch.arange(H * W))
    r = torch.zeros(H * W, D, dtype=diff.dtype).index_put((union,), diff).T.reshape(D, H, W)
    ref = (r**2).sum()
    for lv in range(1, levels):
        s = 2**lv
        ref = (
            ref
            + s
            * s
            * (
                torch.nn.functional.avg_pool2d(torch.nn.functional.pad(r, (0, -W % s, 0, -H % s))[None], s)[0] ** 2
            ).sum()
        )
    ref.backward()
    assert float(loss) == pytest.approx(float(ref.detach()), rel=1e-12)
    assert torch.allclose(dL_dA[union], diff.grad) and not dL_dA[~mark].any()
    if levels > 1:
        assert float(loss) > float((diff.detach() ** 2).sum())


def test_coarse_to_fine_runs_each_level():
    """(2, 1) over 4 iterations: 2 renders at 80×60 with scaled intrinsics, then 2 at 160×120."""
    renderer, shapes, T_gt, T0, A_obs = _spheres()
    sizes = []

    class Recording(RaycastRenderer):
        def render(self, meshes, T, K_):
            sizes.append((self.width, self.height, float(K_[0, 0])))
            return super().render(meshes, T, K_)

    res = refine_scene(Recording(160, 120), shapes, T0, K, A_obs, RefineConfig(iterations=4, coarse_to_fine=(2, 1)))
    assert sizes == [(80, 60, 250.0)] * 2 + [(160, 120, 500.0)] * 2
    assert np.isfinite(res.loss).all()
    # the s² pixel weight keeps the levels' losses comparable: same start pose, half vs full resolution
    half = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=1, coarse_to_fine=(2,)))
    full = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=1, **FULL))
    assert half.loss[0] == pytest.approx(full.loss[0], rel=0.3)
    with pytest.raises(ValueError, match="divide"):
        refine_scene(Recording(160, 120), shapes, T0, K, A_obs, RefineConfig(iterations=1, coarse_to_fine=(7, 1)))


def test_loss_decreases_and_best_iteration_is_tracked():
    renderer, shapes, T_gt, T0, A_obs = _spheres()
    res = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=30, record_history=True, **FULL))
    assert res.loss[-1] < 0.5 * res.loss[0]
    assert res.best_iteration == int(np.argmin(res.loss))
    assert np.array_equal(res.best_poses, res.pose_history[res.best_iteration])
    assert set(res.timings) == {"render", "gradient", "update"} and res.seconds > 0
    err0 = np.linalg.norm(T0[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    err = np.linalg.norm(res.poses[:, :3, 3] - T_gt[:, :3, 3], axis=1)
    assert (err < 0.5 * err0).all()


def test_invisible_object_keeps_its_pose():
    """An object with no pixels (out of view) has a zero gradient: AdaGrad leaves it exactly in place."""
    renderer, shapes, T_gt, T0, A_obs = _spheres()
    T0 = T0.copy()
    T0[1, :3, 3] = [5.0, 0.0, 0.7]  # far outside the 160×120 image
    res = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=3))
    assert np.isfinite(res.poses).all()
    assert np.allclose(res.poses[1], T0[1], atol=1e-12)
    assert not np.allclose(res.poses[0], T0[0])


def test_abstract_render_hook_chains_backward():
    """A_R = M · image (a fixed linear 'network', 3 -> 2 channels): the update must use Mᵀ dL/dA_R."""
    renderer, shapes, T_gt, T0, _ = _spheres()
    M = torch.tensor([[1.0, -0.5, 0.2], [0.3, 0.8, -1.0]])
    calls = []

    def abstract(gbuf):
        image = torch.from_numpy(gbuf.feat).permute(2, 0, 1)
        calls.append(1)
        return image, torch.einsum("dc,chw->dhw", M, image), lambda dA: torch.einsum("dc,dhw->chw", M, dA)

    A_obs = torch.einsum("dc,chw->dhw", M, torch.from_numpy(renderer.render(shapes, T_gt, K).feat).permute(2, 0, 1))
    res = refine_scene(
        renderer,
        shapes,
        T0,
        K,
        A_obs,
        RefineConfig(iterations=1, record_history=True, **AUTHORS),
        abstract_render=abstract,
    )
    assert len(calls) == 1
    g = renderer.render(shapes, T0, K)
    img = torch.from_numpy(g.feat).permute(2, 0, 1)
    dA = 2.0 * (torch.einsum("dc,chw->dhw", M, img) - A_obs)
    # dL/dA_R is only non-zero on the union of the dilated masks; zero it elsewhere as refine_scene does.
    inst = torch.from_numpy(g.inst)
    masks, _ = dilate_masks(inst, occlusion_valid(inst, torch.from_numpy(g.depth)), torch.from_numpy(g.xyz_obj), 2)
    dA = dA * masks.any(0)
    grad = pose_gradient(g, img, torch.einsum("dc,dhw->chw", M, dA), T0, K).double().numpy()
    expected = apply_delta(T0, -1e-2 * grad / (np.abs(grad) + 1e-8))
    assert np.allclose(res.poses, expected, atol=1e-6)


def test_bad_inputs_are_rejected():
    renderer, shapes, T_gt, T0, A_obs = _spheres()

    class NoFeat:
        def render(self, meshes, T, K_):
            g = renderer.render(meshes, T, K_)
            g.feat = None
            return g

    with pytest.raises(ValueError, match="features"):
        refine_scene(NoFeat(), shapes, T0, K, A_obs, RefineConfig(iterations=1, **FULL))
    with pytest.raises(ValueError, match="N = 2"):
        refine_scene(renderer, shapes, T0[:1], K, A_obs)
    with pytest.raises(ValueError, match="finite"):
        refine_scene(renderer, shapes, np.full_like(T0, np.nan), K, A_obs)
    with pytest.raises(ValueError, match="A_obs"):
        refine_scene(renderer, shapes, T0, K, A_obs.numpy())


# ---------------------------------------------------------------- oracle convergence, real meshes
@pytest.fixture(scope="module")
def ycb_scene(ycbv_root):
    """Three YCB objects (mustard bottle, soup can, cracker box; the can partly hides the bottle) at
    0.65–0.85 m, 320×240, seeded GT rotations; oracle features."""
    renderer, meshes, Kc, T_gt, oracle = ycb_oracle_scene(
        ycbv_root / "models", SCENE_SEED, ([-0.09, 0.0, 0.75], [0.0, 0.02, 0.65], [0.1, -0.01, 0.85])
    )
    A_obs, mask = oracle.observe(T_gt, Kc, return_mask=True)
    return renderer, meshes, T_gt, Kc, A_obs, mask


SCENE_SEED = 1


def _perturb(T_gt, rng, angle_deg, trans_m):
    """Rotation of exactly ``angle_deg`` about a random axis (object origin fixed) and a translation of
    exactly ``trans_m`` in a random direction, per object."""
    T = T_gt.copy()
    for i in range(len(T)):
        T[i, :3, :3] = axis_angle_to_rot(rng.normal(size=3), np.deg2rad(angle_deg)) @ T[i, :3, :3]
        d = rng.normal(size=3)
        T[i, :3, 3] += trans_m * d / np.linalg.norm(d)
    return T


def _errors(T, T_gt):
    return (
        np.rad2deg(rotation_angle_rad(T[:, :3, :3], T_gt[:, :3, :3])),
        np.linalg.norm(T[:, :3, 3] - T_gt[:, :3, 3], axis=1),
    )


def _lateral_depth(T, T_gt):
    """Camera-frame translation error split into image-plane (x, y) norm and depth |z|, metres."""
    d = T[:, :3, 3] - T_gt[:, :3, 3]
    return np.linalg.norm(d[:, :2], axis=1), np.abs(d[:, 2])


@pytest.mark.slow
@pytest.mark.gl
def test_arc6d_preset_converges_from_10deg_2cm(ycb_scene):
    """arc6d preset (lr 1e-2, decay 0.99, 50 iterations; ray-frame translation, radius-unit rotation,
    5-level loss pyramid) from exactly 10° / 2 cm per object: every object under 1° and 2 mm (measured
    0.24 / 0.01 / 0.06° and 1.4 / 0.2 / 0.05 mm). The authors' parametrisation with the plain loss on the
    same start stays at several degrees (measured 3–6°): AdaGrad's 0.57°-per-step bound cannot undo 10°.

    Not general: over 6 seeded 3–5-object scenes (23 objects) the default meets 1° / 2 mm for 70 % of the
    objects (median 0.39° / 0.73 mm); three of the rest end 1.6–2.6 cm too far along the ray (RefineConfig)."""
    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    T0 = _perturb(T_gt, np.random.default_rng(7), 10.0, 0.02)
    res = refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig.preset("ray-pyramid"), obs_mask=mask)
    rot, trans = _errors(res.poses, T_gt)
    assert (rot < 1.0).all() and (trans < 0.002).all(), (rot, trans)
    authors = refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig(**AUTHORS), obs_mask=mask)
    rot_a, _ = _errors(authors.poses, T_gt)
    assert (rot_a > 2.0).all(), rot_a
    assert res.loss[-1] < authors.loss[-1]


@pytest.mark.slow
@pytest.mark.gl
def test_default_render_schedule_is_coarse_to_fine_with_decimated_meshes(ycb_scene):
    """The default render detail (``lod``): a third of the iterations each at 1/4, 1/2 and full resolution, every
    render with the meshes decimated to ``lod_faces`` faces; from 10° / 2 cm (arc6d preset) it ends as close as
    the full-detail render (every iteration at 320×240 with the 16384-face meshes)."""
    from refiner.gbuffer import GBufferRenderer

    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    seen = []

    class Recording(GBufferRenderer):
        def render(self, meshes_, T, K_, **kw):
            seen.append((self.width, max(len(m.faces) for m in meshes_)))
            return super().render(meshes_, T, K_, **kw)

    T0 = _perturb(T_gt, np.random.default_rng(7), 10.0, 0.02)
    lod = refine_scene(
        Recording(320, 240), meshes, T0, Kc, A_obs, RefineConfig.preset("ray-pyramid", iterations=6), obs_mask=mask
    )
    assert seen == [(80, 2048)] * 2 + [(160, 2048)] * 2 + [(320, 2048)] * 2 and lod.iterations == 6
    assert max(len(m.faces) for m in meshes) == 16384
    lod = refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig.preset("ray-pyramid"), obs_mask=mask)
    full = refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig.preset("ray-pyramid", **FULL), obs_mask=mask)
    rot, trans = _errors(lod.poses, T_gt)
    rot_f, trans_f = _errors(full.poses, T_gt)
    # measured: lod 0.40 / 0.63 / 0.36° and 1.1 / 0.4 / 1.5 mm; full 0.24 / 0.01 / 0.06° and 1.4 / 0.2 / 0.05 mm
    # (the decimated surface is up to about 1 mm off, a pixel at 320×240: the last tenths of a degree)
    assert (rot < 1.0).all() and (trans < 0.003).all(), (rot, trans)
    assert (rot_f < 1.0).all() and (trans_f < 0.002).all(), (rot_f, trans_f)


@pytest.mark.gl
def test_obs_mask_reaches_the_gradient_only_through_the_pyramid(ycb_scene):
    """Plain loss: observed-object pixels outside every dilated mask cannot move with a pose (same poses,
    larger loss). Loss pyramid: their residual reaches the ring through the coarse levels (poses differ)."""
    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    T0 = _perturb(T_gt, np.random.default_rng(7), 10.0, 0.02)
    plain = RefineConfig(iterations=3, loss_pyramid=1)
    with_mask = refine_scene(renderer, meshes, T0, Kc, A_obs, plain, obs_mask=mask)
    without = refine_scene(renderer, meshes, T0, Kc, A_obs, plain)
    assert np.allclose(with_mask.poses, without.poses, atol=1e-9)
    assert with_mask.loss[0] > without.loss[0]
    pyr = RefineConfig.preset("ray-pyramid", iterations=3)
    with_mask = refine_scene(renderer, meshes, T0, Kc, A_obs, pyr, obs_mask=mask)
    without = refine_scene(renderer, meshes, T0, Kc, A_obs, pyr)
    assert not np.allclose(with_mask.poses, without.poses, atol=1e-6)


def test_refine_presets():
    from refiner.refine import RefineConfig

    paper = RefineConfig.preset("paper", iterations=7)
    assert (paper.translation_frame, paper.rotation_unit, paper.loss_pyramid, paper.iterations) == (
        "object",
        "radian",
        1,
        7,
    )
    assert (paper.lr, paper.lr_decay) == (1e-2, 0.99)
    assert (paper.adagrad_state, paper.coarse_to_fine, paper.lod_faces) == ("parameter", (), 0)  # the paper's render
    assert RefineConfig.preset("paper-lod") == RefineConfig()
    assert RefineConfig.preset("paper") == RefineConfig(coarse_to_fine=(), lod_faces=0)
    ray = RefineConfig.preset("ray-pyramid")
    assert (ray.translation_frame, ray.rotation_unit, ray.loss_pyramid) == ("ray", "radius", 5)
    with pytest.warns(DeprecationWarning, match="'arc6d' is deprecated; it is 'ray-pyramid'"):
        assert RefineConfig.preset("arc6d") == ray  # the old name: the same setting
    robust = RefineConfig.preset("robust")
    assert (robust.feature_region, robust.feature_margin_px, robust.silhouette_weight, robust.silhouette_band_px) == (
        "agree",
        2,
        1.0,
        4.0,
    )
    assert (robust.translation_frame, robust.loss_pyramid, robust.depth_weight) == ("ray", 5, 0.0)
    assert RefineConfig.preset("rgbd").depth_weight > 0
    rgb = RefineConfig.preset("rgb")
    assert (
        rgb == dataclasses.replace(robust, adagrad_state="block", silhouette_band_px=2.0)
        and robust.adagrad_state == "parameter"
    )
    with pytest.raises(ValueError, match="unknown refinement preset"):
        RefineConfig.preset("nope")


def test_presets_module_is_the_one_home_and_torch_free():
    """bench's CLI choices and the config default come from refiner.presets, which imports no torch."""
    import ast
    from pathlib import Path

    import refiner.presets as presets
    from bench.runner.config import DEFAULT_PRESET, REFINE_PRESETS

    assert REFINE_PRESETS == tuple(presets.REFINE_PRESETS) and DEFAULT_PRESET == presets.DEFAULT_PRESET == "rgb"
    tree = ast.parse(Path(presets.__file__).read_text())
    imported = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
    imported |= {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"__future__", "warnings"}, imported  # the standard library's warnings: the deprecated names


def _eroded(A_obs, mask, px):
    """Oracle observation with every object's mask eroded by ``px`` pixels (features there become 0)."""
    import cv2

    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1, 2 * px + 1))
    keep = torch.as_tensor(cv2.erode(mask.numpy().astype(np.uint8), kernel).astype(bool))
    return A_obs * keep, keep


@pytest.mark.slow
@pytest.mark.gl
def test_robust_preset_survives_an_eroded_mask(ycb_scene):
    """The observed masks eroded by 2 px at 320×240 (4 px at 640×480): the arc6d preset (features over the union,
    step to the background) is pulled off, the robust preset (features where the masks agree + dead-zone
    silhouette term) still converges from 10° / 2 cm."""
    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    A_bad, mask_bad = _eroded(A_obs, mask, 2)
    gt = renderer.render(meshes, T_gt, Kc)
    obs_inst = np.where(mask_bad.numpy(), gt.inst, 0)
    T0 = _perturb(T_gt, np.random.default_rng(7), 10.0, 0.02)
    rob = refine_scene(
        renderer, meshes, T0, Kc, A_bad, RefineConfig.preset("robust"), obs_mask=mask_bad, obs_inst=obs_inst
    )
    arc = refine_scene(renderer, meshes, T0, Kc, A_bad, RefineConfig.preset("ray-pyramid"), obs_mask=mask_bad)
    rot_r, trans_r = _errors(rob.poses, T_gt)
    rot_a, trans_a = _errors(arc.poses, T_gt)
    # measured: robust 0.80 / 0.08 / 0.12° and 5.8 / 0.9 / 1.2 mm; arc6d 4.2 / 3.5 / 0.08° and 23 / 24 / 32 mm
    assert (rot_r < 2.0).all() and (trans_r < 0.01).all(), (rot_r, trans_r)
    assert trans_a.max() > 2 * trans_r.max() and rot_a.max() > 2 * rot_r.max(), (rot_a, trans_a)


@pytest.mark.slow
@pytest.mark.gl
def test_block_adagrad_keeps_the_depth_of_an_exact_translation(ycb_scene):
    """Rotation-only perturbation (10°, translation exact) against a slightly wrong observation (masks eroded by
    1 px, feature noise σ 0.2): per-parameter AdaGrad (robust) gives the weakly observed depth steps as large as
    the lateral ones and it drifts; block AdaGrad (rgb) keeps the gradient's direction and the depth stays."""
    import cv2

    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    kernel = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (3, 3))
    keep = torch.as_tensor(cv2.erode(mask.numpy().astype(np.uint8), kernel).astype(bool))
    A_bad = (A_obs + 0.2 * torch.randn(A_obs.shape, generator=torch.Generator().manual_seed(0))) * keep
    obs_inst = np.where(keep.numpy(), renderer.render(meshes, T_gt, Kc).inst, 0)
    T0 = T_gt.copy()
    rng = np.random.default_rng(7)
    for i in range(len(T0)):
        T0[i, :3, :3] = axis_angle_to_rot(rng.normal(size=3), np.deg2rad(10.0)) @ T0[i, :3, :3]
    depth_err, rot_err = {}, {}
    for name in ("robust", "rgb"):
        res = refine_scene(
            renderer, meshes, T0, Kc, A_bad, RefineConfig.preset(name, **FULL), obs_mask=keep, obs_inst=obs_inst
        )
        depth_err[name] = np.abs(res.poses[:, 2, 3] - T_gt[:, 2, 3])
        rot_err[name] = _errors(res.poses, T_gt)[0]
    # measured: robust 2.6 / 0.2 / 7.8 mm, rgb 0.0 / 0.7 / 1.5 mm; rotations 0.8-2.1° (robust), 0.5-1.1° (rgb)
    assert depth_err["rgb"].max() < 0.003 and depth_err["robust"].max() > 3 * depth_err["rgb"].max(), depth_err
    assert (rot_err["rgb"] < 2.5).all(), rot_err


def test_robust_loss_needs_its_observations():
    renderer, shapes, _, T0, A_obs = _spheres()
    with pytest.raises(ValueError, match="obs_mask"):
        refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(feature_region="agree"))
    with pytest.raises(ValueError, match="obs_inst"):
        refine_scene(
            renderer,
            shapes,
            T0,
            K,
            A_obs,
            RefineConfig(silhouette_weight=1.0),
            obs_mask=torch.ones(A_obs.shape[1:], dtype=torch.bool),
        )
    with pytest.raises(ValueError, match="feature_region"):
        RefineConfig(feature_region="both")
    with pytest.raises(ValueError, match="silhouette_weight"):
        RefineConfig(silhouette_weight=-1.0)
