"""Scene-level joint pose refinement by abstract render-and-compare (paper section V).

Every iteration renders all objects of the frame at their current poses (one G-buffer), compares the
rendered abstract image ``A_R`` with the observed one ``A_O`` (the loss, :mod:`refiner.loss`), turns the
loss gradient at LightDR's dilated pixels into a screen-space pose gradient (:mod:`refiner.lightdr`) and
moves every pose with AdaGrad (:mod:`refiner.optim`).

The defaults (:class:`RefineConfig`, preset ``"paper-lod"``; ``"paper"`` also renders as the paper does) are the
paper's: AdaGrad on the object-frame
linearised pose δ in metres and radians, lr 1e-2 decayed by 0.99 per iteration, 50 iterations, and the plain
one-level loss over the union of the objects' dilated masks. What every preset shares, and the paper does not
do, is the render schedule: coarse-to-fine (1/4, 1/2, full resolution) with decimated meshes (:mod:`refiner.lod`),
about 2.5x faster at the same AUC (``refiner.presets.RENDER_DETAILS["full"]`` is the paper's, every iteration at
full resolution with the full meshes). The other presets (:mod:`refiner.presets`) move
AdaGrad's state to ray-frame translation and radius-unit rotation and add a loss pyramid, a mask-robust
feature region with a silhouette term, or a depth term (:mod:`refiner.depth`).
"""

from __future__ import annotations

import time
import weakref
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np
import torch

from refiner.depth import DEPTH_OUTLIER_M, DEPTH_SCALE_M, as_depth_tensor, depth_loss_and_gradient, downsample_depth
from refiner.gbuffer import NEAR_M
from refiner.geometry import rotation_angle_rad, scale_intrinsics
from refiner.lightdr import gbuffer_pixels, pose_gradient_from_pixels
from refiner.lod import decimated
from refiner.loss import Targets, observation_targets, pyramid_loss, value_and_grad  # noqa: F401 (re-exported)
from refiner.optim import AdaGrad, object_radius, optimiser_basis, ray_frame  # noqa: F401 (re-exported)
from refiner.presets import DEFAULT_ITERATIONS, DEFAULT_PRESET, REFINE_PRESETS, resolve_preset

TRANSLATION_FRAMES = ("ray", "camera", "object")
FEATURE_REGIONS = ("union", "agree")
ROTATION_UNITS = ("radius", "radian")
ADAGRAD_STATES = ("parameter", "block")


@runtime_checkable
class HasVertices(Protocol):
    """A mesh whose vertices (V, 3) object frame, metres, bound what it renders: its renders can be cropped to the
    projection of their convex hull (:func:`hull_points`)."""

    vertices: Any


@runtime_checkable
class HasFaces(Protocol):
    """A triangle mesh (``faces`` (F, 3) vertex indices) that :func:`refiner.lod.decimated` can simplify."""

    faces: Any


AbstractRender = Callable[[object], tuple[torch.Tensor, torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]]
"""``(gbuf) -> (image (C,H,W), A_R (D,H,W), backward)``, ``backward(dL_dA_R (D,H,W)) -> dL_dimage (C,H,W)``."""


@dataclass(frozen=True)
class RefineConfig:
    """Optimiser, loss and render settings of :func:`refine_scene`; the optimiser's and the loss's defaults are
    the paper's (preset ``"paper-lod"``; preset ``"paper"`` adds the paper's full render), the render schedule's
    are not (``coarse_to_fine``, ``lod_faces``).

    Optimiser: ``iterations`` (:data:`refiner.presets.DEFAULT_ITERATIONS`), AdaGrad ``lr`` (1e-2, a step
    bound in the parameters' units), ``lr_decay`` per iteration (0.99), ``eps``. Where AdaGrad keeps its
    per-parameter state (:func:`refiner.optim.optimiser_basis`): ``translation_frame`` ``"object"`` (default,
    metres in the object frame), ``"camera"`` or ``"ray"`` (:func:`refiner.optim.ray_frame`);
    ``rotation_unit`` ``"radian"`` (default) or ``"radius"`` (arc length in metres at the object's radius).
    ``adagrad_state`` ``"parameter"`` (default, the paper's: one accumulator per parameter, so every parameter
    steps by about ``lr`` whatever its gradient's size) or ``"block"`` (one accumulator per object for its three
    translation parameters and one for its three rotation parameters: the step keeps the gradient's direction
    within each block, so a weakly constrained direction, such as depth from an RGB image, moves little).
    ``coarse_to_fine``: downsampling factors sharing the iterations equally (default ``(4, 2, 1)``: a third at
    160×120 for a 640×480 frame, a third at 320×240, the last third at full resolution; ``()``: every iteration
    at full resolution, as in the paper).

    Loss (:mod:`refiner.loss`): ``loss_pyramid`` box-pyramid levels of the masked residual (default 1, the
    plain loss); ``feature_region`` ``"union"`` (default) or ``"agree"`` (needs ``obs_mask``), with
    ``feature_margin_px`` (pixels); ``feature_weight``; the dead-zone silhouette term ``silhouette_weight``
    (0 = off; needs ``obs_inst``), ``silhouette_band_px``, ``silhouette_ramp_px`` (pixels); the depth term
    ``depth_weight`` (0 = off; needs ``depth_obs``), ``depth_scale_m``, ``depth_outlier_m`` (metres,
    :mod:`refiner.depth`).

    Speed: ``lod_faces`` (default 2048; 0 = the full meshes, as in the paper) renders every iteration with each
    mesh decimated to at most that many faces (:func:`refiner.lod.decimated`, cached per mesh; the default
    abstract render only: a render-abstraction variant's colours keep the full mesh). llvmpipe pays per
    triangle, and a YCB-Video model has 16384 faces, about one per covered pixel; 2048 faces stay within about
    1 mm of the surface (p99 0.4-1.7 mm over the 21 models, ``benchmarks/bm_lod.py``). With ``coarse_to_fine`` it
    makes the refinement
    about 2.5x faster on the CPU (docs/benchmarks.md); ``refiner.presets.RENDER_DETAILS["full"]`` switches
    both off. ``crop`` (default True) renders and differentiates only the region of interest of every iteration
    (:func:`crop_box`: the projected bounds of the meshes at the current poses, the observed mask, LightDR's
    margins, aligned to the loss pyramid's coarsest block); the result is the full-frame one (same pixels,
    same sums), ``crop=False`` is the full-frame path. It applies to the default abstract render only (a
    render-abstraction variant, ``abstract_render``, may look at the whole image), with a renderer that
    renders a region (``supports_region``, :class:`refiner.gbuffer.GBufferRenderer`) and meshes with
    ``vertices``. ``cull_back_faces`` (default False) skips the back faces of closed, outward-oriented meshes
    in the G-buffer render (:meth:`refiner.gbuffer.GBufferRenderer.render`, :func:`refiner.gbuffer.closed_outward`;
    about a third less render time; not exact: at depth-buffer ties near silhouettes a back face can win, about
    3e-5 of the object pixels differ, by < 0.5 mm, on the validation frames). ``early_stop`` (default
    False) ends the refinement once, for ``stop_patience`` consecutive iterations, no object's update moved
    it by more than ``stop_translation_m`` (metres) and ``stop_rotation_deg`` (degrees);
    ``RefineResult.iterations`` records the updates done.

    Diagnostics: ``record_history`` keeps every iteration's poses; ``occlusion_test=False`` switches LightDR's
    occlusion edge handling off. The measurements behind the presets and these choices are in
    ``results/refine_config_experiments.md``.
    """

    iterations: int = DEFAULT_ITERATIONS
    lr: float = 1e-2
    lr_decay: float = 0.99
    eps: float = 1e-8
    record_history: bool = False
    occlusion_test: bool = True
    translation_frame: str = "object"
    rotation_unit: str = "radian"
    adagrad_state: str = "parameter"
    coarse_to_fine: tuple[int, ...] = (4, 2, 1)
    loss_pyramid: int = 1
    feature_region: str = "union"
    feature_weight: float = 1.0
    silhouette_weight: float = 0.0
    silhouette_band_px: float = 3.0
    silhouette_ramp_px: float = 4.0
    feature_margin_px: int = 0
    depth_weight: float = 0.0
    depth_scale_m: float = DEPTH_SCALE_M
    depth_outlier_m: float = DEPTH_OUTLIER_M
    crop: bool = True
    cull_back_faces: bool = False
    early_stop: bool = False
    lod_faces: int = 2048
    stop_translation_m: float = 1e-4
    stop_rotation_deg: float = 0.01
    stop_patience: int = 3

    def __post_init__(self):
        if self.feature_region not in FEATURE_REGIONS:
            raise ValueError(
                f"RefineConfig.feature_region must be one of {FEATURE_REGIONS}, got {self.feature_region!r}"
            )
        if not (np.isfinite(self.feature_weight) and self.feature_weight >= 0):
            raise ValueError(f"RefineConfig.feature_weight must be finite and >= 0, got {self.feature_weight!r}")
        if not (np.isfinite(self.silhouette_weight) and self.silhouette_weight >= 0):
            raise ValueError(f"RefineConfig.silhouette_weight must be finite and >= 0, got {self.silhouette_weight!r}")
        if not (self.silhouette_band_px >= 0 and self.silhouette_ramp_px > 0):
            raise ValueError(
                "RefineConfig.silhouette_band_px must be >= 0 and silhouette_ramp_px > 0, got "
                f"{self.silhouette_band_px!r}, {self.silhouette_ramp_px!r}"
            )
        if self.adagrad_state not in ADAGRAD_STATES:
            raise ValueError(f"RefineConfig.adagrad_state must be one of {ADAGRAD_STATES}, got {self.adagrad_state!r}")
        if self.translation_frame not in TRANSLATION_FRAMES:
            raise ValueError(
                f"RefineConfig.translation_frame must be one of {TRANSLATION_FRAMES}, got {self.translation_frame!r}"
            )
        if self.rotation_unit not in ROTATION_UNITS:
            raise ValueError(f"RefineConfig.rotation_unit must be one of {ROTATION_UNITS}, got {self.rotation_unit!r}")
        if int(self.loss_pyramid) != self.loss_pyramid or self.loss_pyramid < 1:
            raise ValueError(f"RefineConfig.loss_pyramid must be an integer >= 1, got {self.loss_pyramid!r}")
        if any(int(s) != s or s < 1 for s in self.coarse_to_fine):
            raise ValueError(f"RefineConfig.coarse_to_fine must be positive integer scales, got {self.coarse_to_fine}")
        if int(self.lod_faces) != self.lod_faces or not (self.lod_faces == 0 or self.lod_faces >= 4):
            raise ValueError(
                f"RefineConfig.lod_faces must be 0 (full meshes) or an integer >= 4, got {self.lod_faces!r}"
            )
        if not (self.depth_weight >= 0 and np.isfinite(self.depth_weight)):
            raise ValueError(f"RefineConfig.depth_weight must be finite and >= 0, got {self.depth_weight!r}")
        if not (self.depth_scale_m > 0 and self.depth_outlier_m > 0):
            raise ValueError("RefineConfig.depth_scale_m and depth_outlier_m must be > 0 (metres)")
        if not (self.stop_translation_m >= 0 and self.stop_rotation_deg >= 0):
            raise ValueError("RefineConfig.stop_translation_m and stop_rotation_deg must be >= 0")
        if int(self.stop_patience) != self.stop_patience or self.stop_patience < 1:
            raise ValueError(f"RefineConfig.stop_patience must be an integer >= 1, got {self.stop_patience!r}")

    @classmethod
    def preset(cls, name: str = DEFAULT_PRESET, **overrides) -> "RefineConfig":
        """A named configuration of :mod:`refiner.presets` (``"paper"``, ``"paper-lod"``, ``"ray-pyramid"``,
        ``"robust"``, ``"rgb"``, ``"rgbd"``; a deprecated alias such as ``"arc6d"`` warns and gives its preset),
        with ``overrides`` applied on top (e.g. ``iterations``)."""
        resolved = resolve_preset(name)
        if resolved not in REFINE_PRESETS:
            raise ValueError(f"unknown refinement preset {name!r}; choose one of {sorted(REFINE_PRESETS)}")
        return cls(**{**REFINE_PRESETS[resolved], **overrides})


@dataclass
class RefineResult:
    """Outcome of :func:`refine_scene`.

    poses: (N, 4, 4) float64 final poses (after the last update; this is what the method returns);
    loss: per iteration t the loss at the pose rendered in iteration t (before its update);
    pose_history: ``iterations + 1`` poses (N, 4, 4) (initial, then after each update) or None;
    best_iteration: argmin of ``loss``; best_poses: the poses rendered at that iteration (diagnostic);
    seconds: wall time; timings: seconds spent in ``render`` (G-buffer + abstraction), ``gradient``
    (loss + LightDR backward) and ``update`` (AdaGrad + re-orthonormalisation), summed over iterations;
    iterations: the updates done (``config.iterations`` unless ``early_stop`` ended earlier);
    crop_fraction: mean over the iterations of the rendered area / the image area (1.0 without ``crop``).
    """

    poses: np.ndarray
    loss: list[float]
    pose_history: list[np.ndarray] | None
    best_iteration: int
    best_poses: np.ndarray
    seconds: float
    timings: dict[str, float] = field(default_factory=dict)
    iterations: int = 0
    crop_fraction: float = 1.0


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _default_abstract_render(gbuf, device, D: int):
    """A_R = the G-buffer features of the feature-annotated meshes; image = A_R, backward = identity.
    ``D = 0`` (no feature channels, depth term only): empty (0, H, W) images."""
    if D == 0:
        empty = torch.zeros((0, *np.shape(gbuf.inst)), dtype=torch.float32, device=device)
        return empty, empty, None
    if gbuf.feat is None:
        raise ValueError("meshes carry no features: annotate them (Mesh.with_features) or pass abstract_render")
    feat = torch.as_tensor(gbuf.feat, device=device).permute(2, 0, 1)
    return feat, feat, None


@dataclass
class _Level:
    """One resolution of a coarse-to-fine schedule: renderer and intrinsics at 1/scale, the loss's targets,
    (depth term) the observed depth (H, W) in metres, and the bounding box ``(x0, y0, x1, y1)`` (pixels,
    exclusive ends) of the observed pixels the loss compares whatever the render (None: none)."""

    renderer: Any
    K: np.ndarray
    targets: Targets
    depth: torch.Tensor | None = None
    obs_box: tuple[int, int, int, int] | None = None


def _level(scale, renderer, K, A_obs, obs_mask, obs_inst=None, config=None, num_objects=0) -> _Level:
    targets = observation_targets(scale, A_obs, obs_mask, obs_inst, config, num_objects)
    obs_box = None
    if targets.obs_flat is not None and (config is None or config.feature_region == "union"):
        ys, xs = torch.nonzero(targets.obs_flat.reshape(targets.height, targets.width), as_tuple=True)
        if len(ys):
            obs_box = (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
    if scale == 1:
        return _Level(renderer, np.asarray(K, dtype=np.float64), targets, obs_box=obs_box)
    H, W = A_obs.shape[1:]
    return _Level(
        level_renderer(renderer, W // scale, H // scale), scale_intrinsics(K, 1.0 / scale), targets, obs_box=obs_box
    )  # s×s averaged


_LEVEL_RENDERERS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def level_renderer(renderer, width: int, height: int):
    """A renderer of ``renderer``'s type for ``width`` x ``height`` images, made once per (renderer, size): its
    framebuffers are kept for the next frame instead of allocated (and, as GL objects, never freed) per call."""
    per = _LEVEL_RENDERERS.setdefault(renderer, {})
    key = (int(width), int(height))
    if key not in per:
        per[key] = type(renderer)(*key)
    return per[key]


CROP_MARGIN_PX = 2
"""Pixels around every rendered object pixel that the iteration reads: LightDR's 1-px dilation ring and the
central differences at the ring (one more pixel); :func:`refiner.silhouette.fill_ring`'s 3×3 window is inside."""

_HULLS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def hull_points(mesh) -> np.ndarray:
    """(K, 3) float64 object-frame vertices (metres) of ``mesh``'s convex hull (all vertices if qhull fails),
    cached per Mesh object: every rendered pixel of the mesh projects inside their projected bounds."""
    pts = _HULLS.get(mesh)
    if pts is None:
        V = np.asarray(mesh.vertices, dtype=np.float64)
        try:
            from scipy.spatial import ConvexHull

            pts = V[ConvexHull(V).vertices]
        except Exception:  # flat or degenerate meshes (qhull refuses): the vertices themselves bound it
            pts = V
        _HULLS[mesh] = pts
    return pts


def crop_box(
    hulls: list[np.ndarray],
    T: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    obs_box: tuple[int, int, int, int] | None = None,
    align: int = 1,
    margin: int = CROP_MARGIN_PX,
) -> tuple[int, int, int, int] | None:
    """The region of interest ``(x0, y0, w, h)`` (pixels) of one iteration, or None for the whole image.

    hulls: per object (K_i, 3) object-frame points bounding the mesh (:func:`hull_points`); T (N, 4, 4)
    object-to-camera poses (metres); K (3, 3) the level's intrinsics; width, height: the level's image size;
    obs_box: ``(x0, y0, x1, y1)`` (exclusive ends) of observed pixels the loss compares, or None; align: the
    loss pyramid's coarsest block (the origin is rounded down to a multiple of it, the far side up);
    margin: pixels kept around every pixel an object can cover (:data:`CROP_MARGIN_PX`).

    A pixel (x, y) is rendered only when its centre lies in a projected triangle, hence between the
    hull's projected extremes; one more pixel absorbs the GPU's float32 rounding. None when a hull point is
    not in front of the near plane (its projection bounds nothing) or the box covers the whole image.
    """
    K = np.asarray(K, dtype=np.float64)
    lo, hi = np.array([np.inf, np.inf]), np.array([-np.inf, -np.inf])
    for pts, T_i in zip(hulls, np.asarray(T, dtype=np.float64).reshape(-1, 4, 4)):
        Xc = pts @ T_i[:3, :3].T + T_i[:3, 3]
        if not (Xc[:, 2] > NEAR_M).all():
            return None
        uv = (Xc @ K.T)[:, :2] / Xc[:, 2:3]
        lo, hi = np.minimum(lo, uv.min(0)), np.maximum(hi, uv.max(0))
    pad = 1 + margin
    x0, y0 = np.floor(lo) - pad
    x1, y1 = np.ceil(hi) + pad + 1  # exclusive
    if obs_box is not None:
        x0, y0 = min(x0, obs_box[0]), min(y0, obs_box[1])
        x1, y1 = max(x1, obs_box[2]), max(y1, obs_box[3])
    x0, y0 = max(int(x0), 0) // align * align, max(int(y0), 0) // align * align
    x1 = min(-(-int(min(x1, width)) // align) * align, width)
    y1 = min(-(-int(min(y1, height)) // align) * align, height)
    if x1 <= x0 or y1 <= y0 or (x0, y0, x1, y1) == (0, 0, width, height):
        return None
    return x0, y0, x1 - x0, y1 - y0


def crop_holds(
    inst: np.ndarray, box: tuple[int, int, int, int], width: int, height: int, margin: int = CROP_MARGIN_PX
) -> bool:
    """True when the cropped render ``inst`` (h, w) of ``box`` = (x0, y0, w, h) has no object pixel within
    ``margin`` pixels of a crop side that is not an image side (the check behind :func:`crop_box`)."""
    x0, y0, w, h = box
    m = np.asarray(inst) > 0
    sides = []
    if y0 > 0:
        sides.append(m[:margin])
    if y0 + h < height:
        sides.append(m[h - margin :])
    if x0 > 0:
        sides.append(m[:, :margin])
    if x0 + w < width:
        sides.append(m[:, w - margin :])
    return not any(s.any() for s in sides)


def _step_sizes(T_old: np.ndarray, T_new: np.ndarray) -> tuple[float, float]:
    """Largest translation (metres) and rotation (degrees) between two pose sets (N, 4, 4)."""
    dt = float(np.linalg.norm(T_new[:, :3, 3] - T_old[:, :3, 3], axis=1).max())
    return dt, float(np.degrees(rotation_angle_rad(T_old[:, :3, :3], T_new[:, :3, :3])).max())


def refine_scene(
    renderer,
    meshes,
    T_init,
    K,
    A_obs: torch.Tensor,
    config: RefineConfig = RefineConfig(),
    *,
    abstract_render: AbstractRender | None = None,
    obs_mask: torch.Tensor | np.ndarray | None = None,
    obs_inst: np.ndarray | torch.Tensor | None = None,
    depth_obs: torch.Tensor | np.ndarray | None = None,
) -> RefineResult:
    """Refine all objects of one frame jointly.

    renderer: a :class:`refiner.gbuffer.GBufferRenderer` (``render(meshes, T (N,4,4), K) -> GBuffer``);
    meshes: N meshes (feature-annotated for the default pipeline); T_init (N, 4, 4) object-to-camera,
    metres; K (3, 3); A_obs (D, H, W) torch observed abstract image (its device is used for all maths);
    abstract_render: optional render-abstraction variant (see :data:`AbstractRender`), default A_R =
    ``gbuf.feat``; obs_mask: optional (H, W) bool pixels that the observation labels as object (loss only;
    required by ``feature_region="agree"``); obs_inst: optional (H, W) int observed instance map, ``i + 1`` =
    meshes[i], anything else = none of them (required by ``silhouette_weight > 0``);
    depth_obs: observed depth (H, W) metres, 0 = no reading, needed when ``config.depth_weight > 0``
    (:mod:`refiner.depth`; its loss and gradient are added to the feature term's). ``A_obs`` with D = 0
    channels refines with the depth term alone.
    """
    T, obs_mask, obs_inst = _checked_inputs(meshes, T_init, A_obs, config, obs_mask, obs_inst)
    N = len(T)
    levels = [_level(s, renderer, K, A_obs, obs_mask, obs_inst, config, N) for s in (config.coarse_to_fine or (1,))]
    _attach_depth(levels, A_obs, depth_obs, config)
    radius = np.array([object_radius(m) for m in meshes]) if config.rotation_unit == "radius" else np.ones(N)
    optimiser = AdaGrad(config, radius)
    plan = _render_plan(renderer, meshes, config, abstract_render, A_obs)
    track = _Progress.start(T, config.record_history)
    t_start = time.perf_counter()

    for it in range(config.iterations):
        lv = levels[min(it * len(levels) // config.iterations, len(levels) - 1)]
        t0 = time.perf_counter()
        view = _render_view(plan, lv, T)
        track.area += view.area
        _sync(plan.device)
        t1 = time.perf_counter()
        loss, g = _loss_and_pose_gradient(view, lv, T, config, plan.device)
        t2 = time.perf_counter()
        T_prev, T = T, track.step(optimiser, T, g, loss, it)
        track.time(t0, t1, t2, time.perf_counter())
        if config.early_stop and lv is levels[-1] and track.settled(T_prev, T, config):
            break

    return track.result(T, time.perf_counter() - t_start)


@dataclass(frozen=True)
class _RenderPlan:
    """What every iteration of :func:`refine_scene` renders and how: the (decimated) meshes, their hulls when the
    render is cropped (None: the whole image), the render keywords, the crop's alignment (the loss pyramid's
    coarsest block), the abstract render (None: the G-buffer features) and the torch device of the maths."""

    meshes: list
    hulls: list[np.ndarray] | None
    render_kw: dict[str, bool]
    align: int
    abstract_render: AbstractRender | None
    device: torch.device
    channels: int


def _render_plan(renderer, meshes, config: RefineConfig, abstract_render, A_obs: torch.Tensor) -> _RenderPlan:
    cropping = (
        config.crop
        and abstract_render is None
        and getattr(renderer, "supports_region", False)
        and all(isinstance(m, HasVertices) for m in meshes)
    )
    lod = config.lod_faces > 0 and abstract_render is None and all(isinstance(m, HasFaces) for m in meshes)
    render_meshes = [decimated(m, config.lod_faces) for m in meshes] if lod else list(meshes)  # every level's
    return _RenderPlan(
        meshes=render_meshes,
        hulls=[hull_points(m) for m in render_meshes] if cropping else None,
        render_kw={"cull_back_faces": True} if config.cull_back_faces else {},
        align=2 ** (config.loss_pyramid - 1),
        abstract_render=abstract_render,
        device=A_obs.device,
        channels=A_obs.shape[0],
    )


@dataclass(frozen=True)
class _View:
    """One iteration's render: the G-buffer (of the crop, when cropped), the targets, intrinsics and observed
    depth of that same region, the fraction of the level's image rendered, and the abstract render's output."""

    gbuf: Any
    targets: Targets
    K: np.ndarray
    depth: torch.Tensor | None
    area: float
    image: torch.Tensor
    A_R: torch.Tensor
    backward: Callable[[torch.Tensor], torch.Tensor] | None


def _render_view(plan: _RenderPlan, lv: _Level, T: np.ndarray) -> _View:
    """Render the objects at poses T at level ``lv``, cropped to the region the loss reads where that is safe."""
    H, W = lv.targets.height, lv.targets.width
    box = crop_box(plan.hulls, T, lv.K, W, H, lv.obs_box, plan.align) if plan.hulls is not None else None
    region = {} if box is None else {"region": box}
    gbuf = lv.renderer.render(plan.meshes, T, lv.K, **plan.render_kw, **region)
    if box is not None and not crop_holds(gbuf.inst, box, W, H):  # never expected: the bound is conservative
        box, gbuf = None, lv.renderer.render(plan.meshes, T, lv.K, **plan.render_kw)
    targets, K_it, depth = lv.targets, lv.K, lv.depth
    if box is not None:  # the crop's pixel (0, 0) is the image's (x0, y0)
        x0, y0, w, h = box
        targets = lv.targets.crop(x0, y0, w, h)
        K_it = lv.K.copy()
        K_it[0, 2] -= x0
        K_it[1, 2] -= y0
        depth = None if lv.depth is None else lv.depth[y0 : y0 + h, x0 : x0 + w]
    area = 1.0 if box is None else box[2] * box[3] / (W * H)
    if plan.abstract_render is None:
        image, A_R, backward = _default_abstract_render(gbuf, plan.device, plan.channels)
    else:
        image, A_R, backward = plan.abstract_render(gbuf)
    return _View(gbuf, targets, K_it, depth, area, image, A_R, backward)


def _loss_and_pose_gradient(view: _View, lv: _Level, T: np.ndarray, config: RefineConfig, device: torch.device):
    """The iteration's loss (float) and pose gradient (N, 6) float64 numpy: the feature term's through LightDR's
    pixels, plus the depth term's when the level has an observed depth."""
    N = len(T)
    pixels = gbuffer_pixels(view.gbuf, device, config.occlusion_test)
    loss, grad_image, dl = value_and_grad(
        view.targets, view.gbuf.inst, pixels, view.image, view.A_R, view.backward, config, N
    )
    grad = pose_gradient_from_pixels(pixels, grad_image, dl, T, view.K, num_objects=N)
    if view.depth is not None:
        w_level = float(lv.targets.scale**2)  # a pixel of level s stands for s² full-resolution pixels
        d_loss, d_grad = depth_loss_and_gradient(
            view.gbuf,
            pixels,
            view.depth,
            T,
            view.K,
            weight=config.depth_weight,
            scale_m=config.depth_scale_m,
            outlier_m=config.depth_outlier_m,
        )
        loss += w_level * d_loss
        grad = grad + w_level * d_grad.to(grad.dtype)
    return loss, grad.detach().double().cpu().numpy()


@dataclass
class _Progress:
    """What :func:`refine_scene` keeps across iterations: the losses, the best iterate, the pose history (None:
    not recorded), the seconds per phase, the rendered area (in level images) and the still iterations in a row."""

    losses: list[float]
    history: list[np.ndarray] | None
    best_loss: float
    best_it: int
    best_T: np.ndarray
    timings: dict[str, float]
    area: float = 0.0
    still: int = 0
    done: int = 0

    @classmethod
    def start(cls, T: np.ndarray, record_history: bool) -> "_Progress":
        timings = {"render": 0.0, "gradient": 0.0, "update": 0.0}
        return cls([], [T.copy()] if record_history else None, np.inf, 0, T.copy(), timings)

    def step(self, optimiser: AdaGrad, T: np.ndarray, g: np.ndarray, loss: float, it: int) -> np.ndarray:
        """Record iteration ``it``'s loss at poses T, then move them one optimiser step; the new poses."""
        self.losses.append(loss)
        if loss < self.best_loss:
            self.best_loss, self.best_it, self.best_T = loss, it, T.copy()
        T = optimiser.step(T, g, it)
        self.done = it + 1
        if self.history is not None:
            self.history.append(T.copy())
        return T

    def time(self, t0: float, t1: float, t2: float, t3: float) -> None:
        self.timings["render"] += t1 - t0
        self.timings["gradient"] += t2 - t1
        self.timings["update"] += t3 - t2

    def settled(self, T_prev: np.ndarray, T: np.ndarray, config: RefineConfig) -> bool:
        """Early stop: True once ``config.stop_patience`` steps in a row moved every pose less than the bounds."""
        dt, dr = _step_sizes(T_prev, T)
        self.still = self.still + 1 if (dt < config.stop_translation_m and dr < config.stop_rotation_deg) else 0
        return self.still >= config.stop_patience

    def result(self, T: np.ndarray, seconds: float) -> RefineResult:
        return RefineResult(
            poses=T,
            loss=self.losses,
            pose_history=self.history,
            best_iteration=self.best_it,
            best_poses=self.best_T,
            seconds=seconds,
            timings=self.timings,
            iterations=self.done,
            crop_fraction=self.area / self.done if self.done else 1.0,
        )


def _checked_inputs(meshes, T_init, A_obs, config: RefineConfig, obs_mask, obs_inst):
    """Validate :func:`refine_scene`'s inputs. Returns ``(T (N, 4, 4) float64 copy, obs_mask as torch or None,
    obs_inst as numpy or None)``; ValueError naming the argument otherwise."""
    if not isinstance(A_obs, torch.Tensor) or A_obs.ndim != 3:
        raise ValueError(
            f"A_obs must be a (D, H, W) torch tensor, got {type(A_obs).__name__} {tuple(getattr(A_obs, 'shape', ()))}"
        )
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (len(meshes), 4, 4) or not np.isfinite(T_init).all():
        raise ValueError(f"T_init must be finite (N, 4, 4) with N = {len(meshes)} meshes, got {T_init.shape}")
    if obs_mask is not None and not isinstance(obs_mask, torch.Tensor):
        obs_mask = torch.as_tensor(np.asarray(obs_mask))
    if config.feature_region == "agree" and obs_mask is None:
        raise ValueError('feature_region="agree" needs obs_mask (the observed object pixels)')
    if config.silhouette_weight > 0 and obs_inst is None:
        raise ValueError("silhouette_weight > 0 needs obs_inst (the observed instance map)")
    if obs_inst is not None:
        obs_inst = obs_inst.cpu().numpy() if isinstance(obs_inst, torch.Tensor) else np.asarray(obs_inst)
    return np.array(T_init, dtype=np.float64).reshape(-1, 4, 4), obs_mask, obs_inst


def _attach_depth(levels: list[_Level], A_obs: torch.Tensor, depth_obs, config: RefineConfig) -> None:
    """Give each level its downsampled observed depth when the depth term is on; ValueError when there is
    nothing to refine against (no depth where it is needed, or no feature channels and no depth term)."""
    if config.depth_weight > 0:
        if depth_obs is None:
            raise ValueError("RefineConfig.depth_weight > 0 needs depth_obs, the observed depth (H, W) in metres")
        depth_full = as_depth_tensor(depth_obs, A_obs.device)
        if tuple(depth_full.shape) != tuple(A_obs.shape[1:]):
            raise ValueError(f"depth_obs must be (H, W) = {tuple(A_obs.shape[1:])}, got {tuple(depth_full.shape)}")
        for lv in levels:
            lv.depth = downsample_depth(depth_full, lv.targets.scale)
    elif A_obs.shape[0] == 0:
        raise ValueError("A_obs has no channels and RefineConfig.depth_weight is 0: nothing to refine against")
