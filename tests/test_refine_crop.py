"""refine_scene's exact crop (``RefineConfig.crop``) and early stop (``RefineConfig.early_stop``): the
region of interest, the region render, and crop on = crop off on real YCB meshes."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lightdr_scenes import two_spheres, ycb_oracle_scene

from refiner.geometry import make_T
from refiner.lightdr import apply_delta
from refiner.presets import RENDER_DETAILS
from refiner.refine import CROP_MARGIN_PX, RefineConfig, crop_box, crop_holds, refine_scene

torch.set_num_threads(1)
FULL = RENDER_DETAILS["full"]  # early stop counts the updates of one level: no coarse-to-fine schedule

K = np.array([[500.0, 0, 80], [0, 500.0, 60], [0, 0, 1]])
CUBE = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)])


def test_crop_box_bounds_the_projection_with_margin_and_alignment():
    T = make_T(np.eye(3), [0.0, 0.0, 0.5])[None]
    # projected extremes: 80 ± 500·0.02/0.48 = 80 ± 20.83 (near face), rows 60 ± 20.83
    box = crop_box([CUBE], T, K, 160, 120)
    x0, y0, w, h = box
    pad = 1 + CROP_MARGIN_PX
    assert (x0, y0) == (int(np.floor(80 - 500 * 0.02 / 0.48)) - pad, int(np.floor(60 - 500 * 0.02 / 0.48)) - pad)
    assert x0 + w - 1 == int(np.ceil(80 + 500 * 0.02 / 0.48)) + pad
    aligned = crop_box([CUBE], T, K, 160, 120, align=16)
    assert aligned[0] % 16 == 0 and aligned[1] % 16 == 0 and aligned[2] % 16 == 0 and aligned[3] % 16 == 0
    assert aligned[0] <= x0 and aligned[0] + aligned[2] >= x0 + w and aligned[1] <= y0
    # the observed box widens it
    wide = crop_box([CUBE], T, K, 160, 120, obs_box=(2, 50, 30, 70))
    assert wide[0] == 2 and wide[1] == y0


def test_crop_box_clips_to_the_border_and_falls_back_to_the_full_frame():
    T = make_T(np.eye(3), [-0.07, 0.0, 0.5])[None]  # centre projects at u = 10: cut by the left border
    x0, y0, w, h = crop_box([CUBE], T, K, 160, 120, align=16)
    assert x0 == 0 and w < 160 and y0 > 0
    behind = make_T(np.eye(3), [0.0, 0.0, 0.01])[None]  # points behind the near plane: nothing bounded
    assert crop_box([CUBE], behind, K, 160, 120) is None
    near = make_T(np.eye(3), [0.0, 0.0, 0.05])[None]  # covers the whole image
    assert crop_box([CUBE], near, K, 160, 120) is None


def test_crop_holds_only_checks_inner_sides():
    inst = np.zeros((20, 30), np.int32)
    inst[10, 0] = 1  # touches the crop's left side
    assert not crop_holds(inst, (5, 5, 30, 20), 100, 100)
    assert crop_holds(inst, (0, 5, 30, 20), 100, 100)  # ... which is the image's left side
    inst[:] = 0
    inst[CROP_MARGIN_PX, CROP_MARGIN_PX] = 1
    assert crop_holds(inst, (5, 5, 30, 20), 100, 100)


# ---------------------------------------------------------------- early stop (no GL)
def _spheres():
    renderer, shapes, _, T0, A_obs = two_spheres(K)
    return renderer, shapes, T0, A_obs


def test_early_stop_is_a_prefix_of_the_full_run():
    renderer, shapes, T0, A_obs = _spheres()
    full = refine_scene(renderer, shapes, T0, K, A_obs, RefineConfig(iterations=6, record_history=True, **FULL))
    assert full.iterations == 6 and len(full.loss) == 6
    # every step of the full run is below 5 cm / 10 deg: the stop comes after stop_patience updates
    stop = refine_scene(
        renderer,
        shapes,
        T0,
        K,
        A_obs,
        RefineConfig(
            iterations=6, early_stop=True, stop_translation_m=0.05, stop_rotation_deg=10.0, stop_patience=2, **FULL
        ),
    )
    assert stop.iterations == 2 and len(stop.loss) == 2
    np.testing.assert_array_equal(stop.poses, full.pose_history[2])
    never = refine_scene(
        renderer,
        shapes,
        T0,
        K,
        A_obs,
        RefineConfig(iterations=6, early_stop=True, stop_translation_m=0.0, stop_rotation_deg=0.0, **FULL),
    )
    assert never.iterations == 6
    np.testing.assert_array_equal(never.poses, full.poses)
    with pytest.raises(ValueError, match="stop_patience"):
        RefineConfig(stop_patience=0)


# ---------------------------------------------------------------- crop on = crop off, real meshes (GL)
@pytest.fixture(scope="module")
def gl_scene(ycbv_root):
    """Three YCB objects at 320×240 in the middle of the image, oracle features, GT render (inst, depth)."""
    return ycb_oracle_scene(ycbv_root / "models", 3, ([-0.06, 0.0, 0.9], [0.0, 0.02, 0.8], [0.07, -0.01, 1.0]))


def _perturbed(T_gt, seed):
    rng = np.random.default_rng(seed)
    d = np.concatenate([rng.normal(scale=0.01, size=(len(T_gt), 3)), rng.normal(scale=0.1, size=(len(T_gt), 3))], 1)
    return apply_delta(T_gt, d)


def _crop_on_off(renderer, meshes, T0, Kc, A_obs, preset, **kw):
    runs = [
        refine_scene(renderer, meshes, T0, Kc, A_obs, RefineConfig.preset(preset, iterations=10, crop=crop), **kw)
        for crop in (False, True)
    ]
    return runs


@pytest.mark.gl
def test_region_render_is_the_full_render_cut(gl_scene):
    renderer, meshes, Kc, T_gt, _ = gl_scene
    full = renderer.render(meshes, T_gt, Kc)
    part = renderer.render(meshes, T_gt, Kc, region=(32, 16, 200, 180))
    cut = (slice(16, 196), slice(32, 232))
    np.testing.assert_array_equal(part.inst, full.inst[cut])
    np.testing.assert_array_equal(part.depth, full.depth[cut])
    np.testing.assert_array_equal(part.xyz_obj, full.xyz_obj[cut])
    np.testing.assert_array_equal(part.feat, full.feat[cut])
    np.testing.assert_array_equal(renderer.render(meshes, T_gt, Kc).inst, full.inst)  # scissor reset
    with pytest.raises(ValueError, match="region"):
        renderer.render(meshes, T_gt, Kc, region=(300, 0, 40, 10))


@pytest.mark.gl
@pytest.mark.parametrize("preset", ["paper", "ray-pyramid", "robust", "rgbd"])
def test_crop_gives_the_full_frame_result(gl_scene, preset):
    renderer, meshes, Kc, T_gt, oracle = gl_scene
    A_obs, mask = oracle.observe(T_gt, Kc, return_mask=True)
    gt = renderer.render(meshes, T_gt, Kc)
    T0 = _perturbed(T_gt, 5)
    off, on = _crop_on_off(renderer, meshes, T0, Kc, A_obs, preset, obs_mask=mask, obs_inst=gt.inst, depth_obs=gt.depth)
    assert off.crop_fraction == 1.0 and on.crop_fraction < 0.8, on.crop_fraction  # the crop was used
    assert np.abs(on.poses[:, :3, 3] - off.poses[:, :3, 3]).max() < 1e-6  # metres
    assert np.abs(on.poses[:, :3, :3] - off.poses[:, :3, :3]).max() < 1e-6  # rotation entries (~rad)
    np.testing.assert_allclose(on.loss, off.loss, rtol=1e-5)
    assert on.iterations == off.iterations == 10


@pytest.mark.slow
@pytest.mark.gl
@pytest.mark.parametrize("preset", ["paper", "robust"])
def test_crop_touching_the_image_border(gl_scene, preset):
    """The scene shifted so that the can leaves the image at the left and the bottle at the top."""
    renderer, meshes, Kc, T_gt, oracle = gl_scene
    T_gt = T_gt.copy()
    T_gt[:, 0, 3] -= 0.2
    T_gt[:, 1, 3] -= 0.17
    A_obs, mask = oracle.observe(T_gt, Kc, return_mask=True)
    gt = renderer.render(meshes, T_gt, Kc)
    assert gt.inst[:, 0].any() and gt.inst[0].any()  # objects cut by the border
    off, on = _crop_on_off(renderer, meshes, _perturbed(T_gt, 6), Kc, A_obs, preset, obs_mask=mask, obs_inst=gt.inst)
    assert on.crop_fraction < 0.8, on.crop_fraction
    assert np.abs(on.poses - off.poses).max() < 1e-6
    np.testing.assert_allclose(on.loss, off.loss, rtol=1e-5)


@pytest.mark.slow
@pytest.mark.gl
def test_coarse_to_fine_levels_crop_too(gl_scene):
    renderer, meshes, Kc, T_gt, oracle = gl_scene
    A_obs, mask = oracle.observe(T_gt, Kc, return_mask=True)
    T0 = _perturbed(T_gt, 7)
    runs = [
        refine_scene(
            renderer,
            meshes,
            T0,
            Kc,
            A_obs,
            RefineConfig.preset("ray-pyramid", iterations=6, coarse_to_fine=(2, 1), crop=crop),
            obs_mask=mask,
        )
        for crop in (False, True)
    ]
    assert runs[1].crop_fraction < 0.8
    assert np.abs(runs[1].poses - runs[0].poses).max() < 1e-6
