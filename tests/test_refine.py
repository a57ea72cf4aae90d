"""refine_scene: the exact AdaGrad recursion, best-so-far tracking, the pluggable abstract render, and
convergence on the GT oracle with real YCB meshes."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from lightdr_scenes import RaycastRenderer, Shape
from refiner.geometry import axis_angle_to_rot, make_T, random_rotation, rotation_angle_rad
from refiner.lightdr import apply_delta, dilate_masks, occlusion_valid, pose_gradient
from refiner.refine import RefineConfig, refine_scene

torch.set_num_threads(1)

K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])


def _spheres():
    r1, r2 = 0.04, 0.05
    shapes = [Shape("sphere", r1, lambda X: 0.6 + 0.4 * X / r1),
              Shape("sphere", r2, lambda X: 0.6 + 0.4 * np.stack([X[..., 1], X[..., 0], X[..., 2]], -1) / r2)]
    T_gt = np.stack([make_T(axis_angle_to_rot([0, 1, 0], 0.3), [-0.01, 0, 0.6]),
                     make_T(axis_angle_to_rot([1, 0, 0], 0.5), [0.05, 0.01, 0.7])])
    T0 = apply_delta(T_gt, np.array([[0.004, -0.003, 0.003, 0.05, -0.04, 0.06],
                                     [-0.003, 0.004, -0.004, -0.05, 0.05, 0.04]]))
    renderer = RaycastRenderer(160, 120)
    A_obs = torch.from_numpy(renderer.render(shapes, T_gt, K).feat).permute(2, 0, 1).contiguous()
    return renderer, shapes, T_gt, T0, A_obs


def _masked_loss(g, A_obs_hwc):
    inst = torch.from_numpy(g.inst)
    masks, _ = dilate_masks(inst, occlusion_valid(inst, torch.from_numpy(g.depth)), torch.from_numpy(g.xyz_obj),
                            num_objects=int(inst.max()))
    union = masks.any(0).numpy()
    return float((((g.feat.astype(np.float64) - A_obs_hwc) ** 2)[union]).sum())


def test_adagrad_recursion_matches_reference():
    renderer, shapes, _, T0, A_obs = _spheres()
    cfg = RefineConfig(iterations=4, lr=1e-2, lr_decay=0.99, record_history=True)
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


def test_loss_decreases_and_best_iteration_is_tracked():
    renderer, shapes, T_gt, T0, A_obs = _spheres()
    res = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=30, record_history=True))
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
    res = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=1, record_history=True),
                       abstract_render=abstract)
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
        refine_scene(NoFeat(), shapes, T0, K, A_obs, RefineConfig(iterations=1))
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
    from refiner.gl import GLUnavailableError
    from refiner.mesh import load_mesh
    from refiner.oracle import OracleAbstraction, with_oracle_features

    try:
        from refiner.gbuffer import GBufferRenderer

        renderer = GBufferRenderer(320, 240)
    except GLUnavailableError as err:  # pragma: no cover - depends on the machine
        pytest.skip(f"no headless GL: {err}")
    names = ["006_mustard_bottle", "005_tomato_soup_can", "003_cracker_box"]
    meshes = with_oracle_features([load_mesh(ycbv_root / "models" / n / "textured.obj") for n in names])
    Kc = np.array([[533.0, 0, 159.5], [0, 533.0, 119.5], [0, 0, 1]])
    rng = np.random.default_rng(SCENE_SEED)
    T_gt = np.stack([make_T(random_rotation(rng), p)
                     for p in ([-0.09, 0.0, 0.75], [0.0, 0.02, 0.65], [0.1, -0.01, 0.85])])
    A_obs, mask = OracleAbstraction(renderer, meshes).observe(T_gt, Kc, return_mask=True)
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
    return (np.rad2deg(rotation_angle_rad(T[:, :3, :3], T_gt[:, :3, :3])),
            np.linalg.norm(T[:, :3, 3] - T_gt[:, :3, 3], axis=1))


def _lateral_depth(T, T_gt):
    """Camera-frame translation error split into image-plane (x, y) norm and depth |z|, metres."""
    d = T[:, :3, 3] - T_gt[:, :3, 3]
    return np.linalg.norm(d[:, :2], axis=1), np.abs(d[:, 2])


@pytest.mark.gl
def test_paper_defaults_from_10deg_2cm(ycb_scene):
    """Paper settings (AdaGrad lr 1e-2, decay ×0.99, 50 iterations) from exactly 10° / 2 cm per object.

    Measured (seeded, 320×240): rotation 10° -> about 3.2 / 6.4 / 3.4°, image-plane error < 2 mm, but depth
    error still 6–13 mm: depth along the viewing ray is the weak direction and AdaGrad's first step moves
    every object-frame parameter by lr = 1 cm. The < 1° / 2 mm target is NOT reached with these settings
    (see test_small_lr_converges_near_basin and the report)."""
    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    T0 = _perturb(T_gt, np.random.default_rng(7), 10.0, 0.02)
    res = refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig(), obs_mask=mask)
    rot, _ = _errors(res.poses, T_gt)
    lateral, depth = _lateral_depth(res.poses, T_gt)
    assert res.loss[-1] < 0.2 * res.loss[0]
    assert (rot < 8.0).all() and rot.mean() < 5.0, rot
    assert (lateral < 0.003).all(), lateral
    assert (depth < 0.02).all(), depth


@pytest.mark.gl
@pytest.mark.slow
def test_small_lr_converges_near_basin(ycb_scene):
    """From 3° / 5 mm with lr 3e-3, no decay, 150 iterations (NOT the paper's defaults; stated config):
    every object under 1° and under 2.5 mm (measured about 0.4 / 0.3 / 0.1° and 2.3 / 0.5 / 0.1 mm — the
    occluded mustard bottle's depth is the last to converge)."""
    renderer, meshes, T_gt, Kc, A_obs, mask = ycb_scene
    T0 = _perturb(T_gt, np.random.default_rng(7), 3.0, 0.005)
    res = refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig(iterations=150, lr=3e-3, lr_decay=1.0),
                       obs_mask=mask)
    rot, trans = _errors(res.poses, T_gt)
    assert (rot < 1.0).all() and (trans < 0.0025).all(), (rot, trans)
    lateral, _ = _lateral_depth(res.poses, T_gt)
    assert (lateral < 0.001).all(), lateral
