"""RGB renderer: texture colours, flat colour, background compositing, camera consistency with the G-buffer."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import maximum_filter, minimum_filter
from scipy.spatial import cKDTree

from refiner.gbuffer import GBufferRenderer
from refiner.geometry import axis_angle_to_rot, make_T
from refiner.mesh import load_mesh
from refiner.render import LightSpec, _scene, render_rgb

# PyOpenGL 3.1.0 calls ndarray.tostring() (deprecated in numpy 2); refiner.gl silences it outside pytest.
pytestmark = [pytest.mark.gl, pytest.mark.filterwarnings("ignore:.*tostring.*:DeprecationWarning")]

W, H = 640, 480
K = np.array([[1066.778, 0.0, 312.9869], [0.0, 1067.487, 241.3109], [0.0, 0.0, 1.0]])
NO_LIGHTS = LightSpec(directional_intensity=0.0, point_intensity=0.0)
WHITE = np.full((H, W, 3), 255, np.uint8)
BLACK = np.zeros((H, W, 3), np.uint8)


@pytest.fixture(scope="module")
def banana(ycbv_root):
    return load_mesh(ycbv_root / "models" / "011_banana" / "textured.obj")


@pytest.fixture(scope="module")
def mug(ycbv_root):
    return load_mesh(ycbv_root / "models" / "025_mug" / "textured.obj")


@pytest.fixture(scope="module")
def can(ycbv_root):
    return load_mesh(ycbv_root / "models" / "002_master_chef_can" / "textured.obj")


def pose(axis, angle, t) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    return make_T(axis_angle_to_rot(axis / np.linalg.norm(axis), angle), np.asarray(t, dtype=np.float64))


BANANA_T = pose((1.0, 0.3, 0.0), 0.6, (0.01, 0.0, 0.45))


def interior(inst: np.ndarray, i: int) -> np.ndarray:
    """Pixels of instance i whose whole 3x3 window is instance i (away from antialiased edges)."""
    return (minimum_filter(inst, 3) == i) & (maximum_filter(inst, 3) == i)


def alpha_coverage(meshes, T, **kw) -> tuple[np.ndarray, np.ndarray]:
    """(coverage (H, W) in [0, 1] from black/white backgrounds, inst) of one scene."""
    on_black = render_rgb(meshes, T, K, W, H, background=BLACK, **kw)
    on_white = render_rgb(meshes, T, K, W, H, background=WHITE, **kw)
    diff = on_white.color.astype(np.float64) - on_black.color.astype(np.float64)
    return 1.0 - diff.mean(axis=2) / 255.0, on_black.inst


def test_textured_banana_shows_its_texture(banana):
    r = render_rgb([banana], BANANA_T[None], K, W, H, light=NO_LIGHTS, ambient=(1.0, 1.0, 1.0))
    g = GBufferRenderer(W, H).render([banana], BANANA_T[None], K)
    mask = interior(r.inst, 1)
    assert mask.sum() > 2000
    rgb = r.color[mask].astype(np.float64)
    assert np.median(rgb[:, 0]) > np.median(rgb[:, 2]) + 60 and np.median(rgb[:, 1]) > np.median(rgb[:, 2]) + 40
    assert len(np.unique(rgb, axis=0)) > 200  # a texture, not a flat colour
    # Each pixel shows the texel at its surface point's UV (nearest vertex), not the v-flipped one.
    _, nearest = cKDTree(banana.vertices).query(g.xyz_obj[mask])
    uv = banana.uv[nearest]
    th, tw = banana.texture.shape[:2]
    col = np.clip(np.rint(uv[:, 0] * (tw - 1)), 0, tw - 1).astype(int)
    row_obj = np.clip(np.rint((1.0 - uv[:, 1]) * (th - 1)), 0, th - 1).astype(int)
    err_obj = np.abs(banana.texture[row_obj, col].astype(np.float64) - rgb).mean()
    err_flipped = np.abs(banana.texture[th - 1 - row_obj, col].astype(np.float64) - rgb).mean()
    assert err_obj < 20 and err_obj < 0.6 * err_flipped


def test_untextured_mesh_renders_its_flat_colour(mug):
    assert mug.texture is None
    T = pose((0.0, 1.0, 0.0), 0.4, (0.0, 0.0, 0.6))[None]
    for flat in ((200, 60, 30), (40, 90, 250)):  # the colour may change between calls for the same mesh
        r = render_rgb([mug], T, K, W, H, light=NO_LIGHTS, ambient=(1.0, 1.0, 1.0), untextured_rgb=flat)
        rgb = r.color[interior(r.inst, 1)].astype(int)
        assert len(rgb) > 2000
        assert np.abs(np.median(rgb, axis=0) - flat).max() <= 2


def test_background_is_composited_behind_objects(banana, can):
    rng = np.random.default_rng(1)
    bg = rng.integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    T = np.stack([BANANA_T, pose((0.0, 0.0, 1.0), 0.3, (-0.1, 0.05, 0.8))])
    on_bg = render_rgb([banana, can], T, K, W, H, background=bg)
    on_black = render_rgb([banana, can], T, K, W, H)
    far_from_objects = maximum_filter(on_bg.inst, 3) == 0
    assert 0.5 < far_from_objects.mean() < 0.98
    assert np.array_equal(on_bg.color[far_from_objects], bg[far_from_objects])
    assert np.all(on_black.color[far_from_objects] == 0)
    inside = minimum_filter(on_bg.inst, 3) > 0
    assert np.array_equal(on_bg.color[inside], on_black.color[inside])
    with pytest.raises(ValueError, match="background"):
        render_rgb([banana], T[:1], K, W, H, background=bg[:100])


def test_colour_coverage_matches_gbuffer_instances(mug, can, banana):
    """Same camera in both renderers: alpha area and centroid match the G-buffer mask to sub-pixel accuracy."""
    T = np.stack([pose((0.0, 1.0, 0.2), 0.8, (0.12, -0.03, 0.7)), pose((1.0, 0.0, 0.0), 1.2, (-0.1, 0.06, 0.9))])
    alpha, inst = alpha_coverage([mug, can], T)
    assert np.mean((alpha > 0.5) == (inst > 0)) > 0.995
    for i in (1, 2):
        own = maximum_filter((inst == i).astype(np.uint8), 5) > 0  # this object's neighbourhood
        other = maximum_filter((inst == 3 - i).astype(np.uint8), 5) > 0
        region = own & ~other
        rows, cols = np.nonzero(inst == i)
        a = alpha * region
        assert abs(a.sum() / len(rows) - 1.0) < 0.01
        yy, xx = np.mgrid[:H, :W]
        assert abs((a * xx).sum() / a.sum() - cols.mean()) < 0.1
        assert abs((a * yy).sum() / a.sum() - rows.mean()) < 0.1


def test_pyrender_depth_agrees_with_gbuffer_depth(mug, can, banana):
    T = np.stack(
        [pose((0.0, 1.0, 0.2), 0.8, (0.05, -0.03, 0.7)), pose((1.0, 0.0, 0.0), 1.2, (-0.05, 0.03, 0.8)), BANANA_T]
    )
    meshes = [mug, can, banana]
    _, depth = _scene((W, H)).render(meshes, T, K, LightSpec(), (0.3, 0.3, 0.3), (170, 170, 170))
    g = GBufferRenderer(W, H).render(meshes, T, K)
    shared = (depth > 0) & (g.depth > 0)
    assert np.mean(shared == (g.inst > 0)) > 0.99
    # pyrender reads one MSAA sample (not the pixel centre): compare where the surface is locally smooth.
    smooth = shared & (maximum_filter(g.depth, 3) - minimum_filter(g.depth, 3) < 2e-3) & (minimum_filter(g.inst, 3) > 0)
    assert smooth.sum() > 10000
    diff = np.abs(depth[smooth] - g.depth[smooth])
    assert diff.max() < 1e-3 and np.median(diff) < 2e-4


@pytest.mark.parametrize("axis, sign", [(0, 1), (1, 1), (0, -1)])
def test_colour_image_not_mirrored(can, axis, sign):
    t = np.array([0.0, 0.0, 0.8])
    t[axis] = 0.1 * sign
    alpha, _ = alpha_coverage([can], make_T(np.eye(3), t)[None])
    rows, cols = np.nonzero(alpha > 0.5)
    centre = (cols.mean(), rows.mean())[axis]
    assert abs(centre - (K[axis, 2] + K[axis, axis] * t[axis] / t[2])) < 15


def test_lights_change_brightness_and_colour(mug):
    T = pose((0.0, 1.0, 0.0), 0.4, (0.0, 0.0, 0.6))[None]

    def median_rgb(light):
        r = render_rgb([mug], T, K, W, H, light=light, ambient=(0.1, 0.1, 0.1))
        return np.median(r.color[interior(r.inst, 1)].astype(float), axis=0)

    dim = median_rgb(LightSpec(directional_intensity=0.5, point_intensity=0.0))
    bright = median_rgb(LightSpec(directional_intensity=3.0, point_intensity=0.0))
    red = median_rgb(LightSpec(directional_intensity=3.0, directional_color=(1.0, 0.2, 0.2), point_intensity=0.0))
    assert bright.mean() > dim.mean() + 30
    assert red[0] > red[1] + 40 and red[0] > red[2] + 40


def test_same_mesh_twice_then_once(can):
    T2 = np.stack([make_T(np.eye(3), np.array([-0.1, 0.0, 0.8])), make_T(np.eye(3), np.array([0.1, 0.0, 0.8]))])
    alpha, inst = alpha_coverage([can, can], T2)
    assert (inst == 1).sum() > 1000 and (inst == 2).sum() > 1000
    assert abs(alpha.sum() / (inst > 0).sum() - 1.0) < 0.02
    alpha, inst = alpha_coverage([can], T2[:1])  # the temporary second node is gone
    assert (inst == 2).sum() == 0
    assert abs(alpha.sum() / (inst > 0).sum() - 1.0) < 0.02


def test_bad_inputs(can):
    T = make_T(np.eye(3), np.array([0.0, 0.0, 0.8]))[None]
    with pytest.raises(ValueError, match="poses"):
        render_rgb([can, can], T, K, W, H)
    skewed = K.copy()
    skewed[0, 1] = 3.0
    with pytest.raises(ValueError, match="skew"):
        render_rgb([can], T, skewed, W, H)


def test_empty_scene_is_background():
    bg = np.full((48, 64, 3), 77, np.uint8)
    small_K = np.array([[500.0, 0.0, 32.0], [0.0, 500.0, 24.0], [0.0, 0.0, 1.0]])
    r = render_rgb([], np.zeros((0, 4, 4)), small_K, 64, 48, background=bg)
    assert np.array_equal(r.color, bg) and not r.inst.any() and not r.depth.any()


def test_antialias_off_gives_hard_edges_matching_instances(mug, can):
    T = np.stack([pose((0.0, 1.0, 0.2), 0.8, (0.12, -0.03, 0.7)), pose((1.0, 0.0, 0.0), 1.2, (-0.1, 0.06, 0.9))])
    soft, _ = alpha_coverage([mug, can], T)
    hard, inst = alpha_coverage([mug, can], T, antialias=False)
    fractional = lambda a: np.mean((a > 0.02) & (a < 0.98))  # noqa: E731
    assert fractional(soft) > 1e-3 and fractional(hard) == 0.0
    assert np.mean((hard > 0.5) == (inst > 0)) > 0.999
