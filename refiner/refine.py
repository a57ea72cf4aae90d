"""Scene-level joint pose refinement by abstract render-and-compare (paper section V).

Every iteration renders all objects of the frame at their current poses (one G-buffer), compares the
rendered abstract image ``A_R`` with the observed one ``A_O`` and moves every pose along LightDR's
screen-space gradient (:mod:`refiner.lightdr`) with AdaGrad.

Loss (no normalisation): the paper's ``L = Σ_{p ∈ M} Σ_d (A_R[d, p] − A_O[d, p])²`` over the union
``M`` of the objects' dilated masks (plus ``obs_mask``, the pixels the observed abstraction labels as
object, when given), by default summed with coarser box-pyramid levels of the same masked residual
(``RefineConfig.loss_pyramid``). With the plain loss (``loss_pyramid=1``) pixels outside the dilated
masks cannot move with any pose, so ``obs_mask`` changes only the reported loss; with the pyramid their
residual reaches the pose gradient through the coarse levels.

Normalisation does not matter for the optimiser: AdaGrad's step is invariant to scaling the loss (up to
``eps``), so the loss stays the plain sum the paper describes.

AdaGrad as in the authors' code with the paper's exponential decay: per optimiser parameter θ (see
:class:`RefineConfig`: camera-frame translation and radius-scaled rotation by default, δ = B θ)
``g = Bᵀ dL/dδ; cache += g²; step = lr·decay^t · g / (√cache + eps); T ← apply_delta(T, −B·step)``; the
state persists across iterations, δ is re-zeroed after each update (each step linearises around the
current pose).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch
import torch.nn.functional as F

from refiner.depth import DEPTH_OUTLIER_M, DEPTH_SCALE_M, as_depth_tensor, depth_loss_and_gradient, downsample_depth
from refiner.geometry import scale_intrinsics
from refiner.lightdr import apply_delta, gbuffer_pixels, pose_gradient_from_pixels
from refiner.presets import DEFAULT_ITERATIONS, DEFAULT_PRESET, REFINE_PRESETS
from refiner.silhouette import fill_ring, instance_indicators, silhouette_potential

TRANSLATION_FRAMES = ("ray", "camera", "object")
FEATURE_REGIONS = ("union", "agree")
ROTATION_UNITS = ("radius", "radian")

AbstractRender = Callable[[object], tuple[torch.Tensor, torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]]
"""``(gbuf) -> (image (C,H,W), A_R (D,H,W), backward)``, ``backward(dL_dA_R (D,H,W)) -> dL_dimage (C,H,W)``."""


@dataclass(frozen=True)
class RefineConfig:
    """Optimiser settings. lr 1e-2, decay 0.99 per iteration, 50 iterations are the paper's.

    The defaults are the paper's setting (preset ``"paper"``): AdaGrad directly on the object-frame δ in
    metres / radians and the plain one-level loss. Preset ``"arc6d"`` (:meth:`preset`) moves AdaGrad's state
    to ray-frame translation and radius-unit rotation and adds a 5-level loss pyramid: a much larger basin
    with accurate descriptors (the oracle, measurements below), but with the shipped synthetic-trained
    descriptors it drifts from near-correct poses (CI subset, GT perturbed by ≤ 15° / 2 cm, learned: ADD
    MEAN 82.6 → 81.0 with arc6d vs → 89.8 with paper), hence not the default.

    ``record_history`` keeps every iteration's poses in :attr:`RefineResult.pose_history`;
    ``occlusion_test`` can switch LightDR's occlusion edge handling off (diagnostics only).

    Where AdaGrad keeps its per-parameter state (the gradient itself is always LightDR's object-frame
    dL/dδ, mapped by :func:`optimiser_basis`):

    - ``translation_frame``: ``"ray"`` (arc6d) — translation parameters along two lateral axes and the
      viewing ray through the object origin (:func:`ray_frame`, re-derived every iteration), so the weak
      depth direction has its own accumulator instead of sharing three with lateral motion; ``"camera"`` —
      camera x, y, z (z is the ray only for an object on the optical axis); ``"object"`` — the object-frame
      (a, b, c) of the linearised pose (the authors' code; default).
    - ``rotation_unit``: ``"radius"`` (arc6d) — rotation parameters are object-axis rotations expressed
      as the arc length in metres at the object's radius (:func:`object_radius`), so AdaGrad's step bound
      ``lr`` means 1 cm of surface motion for rotation as for translation (about 5.7° per step for a 10 cm
      object instead of 0.57°, whose 50-step budget of about 6° cannot undo a 10° error); ``"radian"`` —
      plain radians (the authors' code; default).
    - ``loss_pyramid`` (arc6d 5; default 1 = the paper's plain loss): the masked residual r = A_R − A_O is also
      compared on 2×, 4×, ... box-downsampled copies, ``L = Σ_l 4^l ‖avgpool_{2^l}(r)‖²`` over levels
      l < loss_pyramid (the authors' later test loss also sums a 3-level pyramid). LightDR only sees the
      1-px ring outside each silhouette; the coarse levels carry the residual of observed-object pixels
      further out (``obs_mask``) into the ring and edge pixels, so a rendering that is a few pixels too
      small still gets pulled outward. With it ``obs_mask`` changes the gradient, not only the loss.
    - ``feature_region``: ``"union"`` (the paper; features compared over the union of the dilated rendered masks
      and ``obs_mask``, the background counting as 0) or ``"agree"`` (features compared only where the rendered
      and the observed masks agree, with the image gradient taken on the ring-filled features of
      :func:`refiner.silhouette.fill_ring`, so no silhouette step enters the feature term; needs ``obs_mask``).
    - ``feature_weight`` (default 1): scales the feature term (0 = silhouettes only).
    - ``silhouette_weight`` (0 = off), ``silhouette_band_px``, ``silhouette_ramp_px``: the dead-zone silhouette
      region term of :mod:`refiner.silhouette` (needs ``obs_inst``): boundary errors of the observed
      segmentation up to the band exert no force. Preset ``robust`` = arc6d + ``agree`` + weight 1.
    - ``feature_margin_px``: with ``agree``, features are compared only this many pixels inside the observed
      mask (its boundary, where a segmentation errs, is left to the silhouette term).
    - ``depth_weight`` (default 0 = RGB only, the paper; preset ``rgbd`` > 0): weight w of the depth term of
      :mod:`refiner.depth` (rendered − observed depth over the rendered masks, truncated Huber on
      r / ``depth_scale_m``, so ``depth_scale_m`` = 1 cm of depth error costs like one abstract unit;
      residuals beyond ``depth_outlier_m`` — an occluder in front or background behind — cost nothing),
      added to the feature loss and gradient; needs ``refine_scene(..., depth_obs=...)``.
    - ``coarse_to_fine``: integer downsampling factors, e.g. ``(4, 2, 1)``; the iterations are split equally
      among them (render and compare at 1/s resolution, intrinsics scaled, A_obs s×s averaged, loss weighted
      by s²). Default ``()`` = full resolution only.

    Measured decision (oracle, 320×240, 3–5 YCB objects, 6 seeded scenes, 23 objects, 10° / 2 cm each,
    50 iterations), share of objects under 1° and 2 mm, median rotation / translation error:
    object/radian (authors') 0 %, 4.4° / 7.0 mm; camera/radian 0 %, 4.9° / 7.1 mm; ray/radian 0 %,
    5.0° / 9.2 mm; object/radius 0 %, 2.6° / 10.4 mm; camera/radius 30 %, 1.6° / 3.2 mm; ray/radius
    30 %, 1.1° / 2.2 mm (100 iterations: 57 %, 0.4° / 1.0 mm). The failures are objects left 1.5–3 cm
    too far along the ray with 2–4° of rotation error. lr 5e-3 / 2e-2 with ray/radius: 35 % / 0 %.
    Coarse-to-fine (4, 2, 1) / (2, 1) on camera/radius: 13 % / 22 % (vs 30 %; about twice as fast per
    run), hence off. Loss pyramid on ray/radius: 1 level 30 % (1.1° / 2.2 mm), 2: 39 %, 3: 61 %,
    4: 65 % (0.35° / 1.2 mm), 5: 70 % (0.39° / 0.73 mm), 6: 70 %; 5 levels without obs_mask 61 %; with
    the authors' parametrisation 0 %; with coarse-to-fine (2, 1) 57 %. Hence 5 levels. Still failing:
    7 of 23 objects — three left 1.6–2.6 cm too far along the ray, the others at 1.2–2.6° or 3–6 mm.
    """

    iterations: int = DEFAULT_ITERATIONS
    lr: float = 1e-2
    lr_decay: float = 0.99
    eps: float = 1e-8
    record_history: bool = False
    occlusion_test: bool = True
    translation_frame: str = "object"
    rotation_unit: str = "radian"
    coarse_to_fine: tuple[int, ...] = ()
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

    def __post_init__(self):
        if self.feature_region not in FEATURE_REGIONS:
            raise ValueError(f"RefineConfig.feature_region must be one of {FEATURE_REGIONS}, "
                             f"got {self.feature_region!r}")
        if not (np.isfinite(self.feature_weight) and self.feature_weight >= 0):
            raise ValueError(f"RefineConfig.feature_weight must be finite and >= 0, got {self.feature_weight!r}")
        if not (np.isfinite(self.silhouette_weight) and self.silhouette_weight >= 0):
            raise ValueError(f"RefineConfig.silhouette_weight must be finite and >= 0, got {self.silhouette_weight!r}")
        if not (self.silhouette_band_px >= 0 and self.silhouette_ramp_px > 0):
            raise ValueError("RefineConfig.silhouette_band_px must be >= 0 and silhouette_ramp_px > 0, got "
                             f"{self.silhouette_band_px!r}, {self.silhouette_ramp_px!r}")
        if self.translation_frame not in TRANSLATION_FRAMES:
            raise ValueError(f"RefineConfig.translation_frame must be one of {TRANSLATION_FRAMES}, "
                             f"got {self.translation_frame!r}")
        if self.rotation_unit not in ROTATION_UNITS:
            raise ValueError(f"RefineConfig.rotation_unit must be one of {ROTATION_UNITS}, got {self.rotation_unit!r}")
        if int(self.loss_pyramid) != self.loss_pyramid or self.loss_pyramid < 1:
            raise ValueError(f"RefineConfig.loss_pyramid must be an integer >= 1, got {self.loss_pyramid!r}")
        if any(int(s) != s or s < 1 for s in self.coarse_to_fine):
            raise ValueError(f"RefineConfig.coarse_to_fine must be positive integer scales, got {self.coarse_to_fine}")
        if not (self.depth_weight >= 0 and np.isfinite(self.depth_weight)):
            raise ValueError(f"RefineConfig.depth_weight must be finite and >= 0, got {self.depth_weight!r}")
        if not (self.depth_scale_m > 0 and self.depth_outlier_m > 0):
            raise ValueError("RefineConfig.depth_scale_m and depth_outlier_m must be > 0 (metres)")

    @classmethod
    def preset(cls, name: str = DEFAULT_PRESET, **overrides) -> "RefineConfig":
        """A named configuration: ``"paper"`` (the defaults: AdaGrad on the object-frame δ in metres/radians,
        plain one-level loss), ``"arc6d"`` (ray-frame translation, radius-unit rotation, 5-level loss
        pyramid) or ``"rgbd"`` (arc6d plus the depth term), with ``overrides`` applied on top (e.g.
        ``iterations``)."""
        if name not in REFINE_PRESETS:
            raise ValueError(f"unknown refinement preset {name!r}; choose one of {sorted(REFINE_PRESETS)}")
        return cls(**{**REFINE_PRESETS[name], **overrides})





@dataclass
class RefineResult:
    """Outcome of :func:`refine_scene`.

    poses: (N, 4, 4) float64 final poses (after the last update; this is what the method returns);
    loss: per iteration t the loss at the pose rendered in iteration t (before its update);
    pose_history: ``iterations + 1`` poses (N, 4, 4) (initial, then after each update) or None;
    best_iteration: argmin of ``loss``; best_poses: the poses rendered at that iteration (diagnostic);
    seconds: wall time; timings: seconds spent in ``render`` (G-buffer + abstraction), ``gradient``
    (loss + LightDR backward) and ``update`` (AdaGrad + re-orthonormalisation), summed over iterations.
    """

    poses: np.ndarray
    loss: list[float]
    pose_history: list[np.ndarray] | None
    best_iteration: int
    best_poses: np.ndarray
    seconds: float
    timings: dict[str, float] = field(default_factory=dict)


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


def optimiser_basis(T_cam_obj: np.ndarray, config: RefineConfig, radius_m: np.ndarray) -> np.ndarray:
    """(N, 6, 6) matrix B with δ = B · θ: AdaGrad's parameters θ -> LightDR's object-frame δ (a, b, c, α, β, γ).

    Camera-frame translation (metres): t ← t0 + θ_t, i.e. δ_t = R0ᵀ θ_t (object frame: δ_t = θ_t).
    Rotation about the object origin, object axes; unit ``radius``: θ_r = r · δ_r, the arc length in metres
    at the object's radius ``radius_m`` (N,) (unit ``radian``: θ_r = δ_r). dL/dθ = Bᵀ dL/dδ.
    """
    T = np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4)
    N = len(T)
    B = np.zeros((N, 6, 6))
    if config.translation_frame == "object":
        B[:, :3, :3] = np.eye(3)
    else:
        Q = ray_frame(T[:, :3, 3]) if config.translation_frame == "ray" else np.eye(3)
        B[:, :3, :3] = np.transpose(T[:, :3, :3], (0, 2, 1)) @ Q
    rot_scale = 1.0 / np.asarray(radius_m, dtype=np.float64) if config.rotation_unit == "radius" else np.ones(N)
    B[:, 3:, 3:] = rot_scale[:, None, None] * np.eye(3)
    return B


def ray_frame(t_cam: np.ndarray) -> np.ndarray:
    """(N, 3, 3) rotations whose columns are camera-frame axes (lateral x', lateral y', viewing ray through
    the object origin ``t_cam`` (N, 3)); x' is camera x made perpendicular to the ray."""
    t = np.asarray(t_cam, dtype=np.float64).reshape(-1, 3)
    ez = t / np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-12)
    ex = np.array([1.0, 0.0, 0.0]) - ez[:, :1] * ez
    ex /= np.maximum(np.linalg.norm(ex, axis=1, keepdims=True), 1e-12)
    ey = np.cross(ez, ex)
    return np.stack([ex, ey, ez], axis=2)


def object_radius(mesh) -> float:
    """Largest distance of the mesh's vertices from its origin (metres); objects without ``vertices`` (test
    shapes) give their ``radius`` attribute."""
    if getattr(mesh, "vertices", None) is not None:
        return float(np.linalg.norm(np.asarray(mesh.vertices, dtype=np.float64), axis=1).max())
    if hasattr(mesh, "radius"):
        return float(mesh.radius)
    raise ValueError(f"cannot tell the radius of {type(mesh).__name__} (no vertices, no radius)")


@dataclass
class _Level:
    """One resolution of a coarse-to-fine schedule: renderer, intrinsics and observation at 1/``scale``."""

    scale: int
    renderer: object
    K: np.ndarray
    height: int
    width: int
    A_obs_flat: torch.Tensor   # (H*W, D) channels last
    obs_flat: torch.Tensor | None
    union_mark: torch.Tensor
    psi: torch.Tensor | None = None   # (N, H*W) silhouette potential (refiner.silhouette), or None
    agree_flat: torch.Tensor | None = None   # (H*W,) bool observed mask eroded by feature_margin_px (agree)
    depth: torch.Tensor | None = None        # (H, W) observed depth in metres at this level (depth term), or None


def _level(scale, renderer, K, A_obs, obs_mask, obs_inst=None, config=None, num_objects=0) -> _Level:
    D, H, W = A_obs.shape
    if scale == 1:
        r, K_l, A, m = renderer, np.asarray(K, dtype=np.float64), A_obs, obs_mask
    else:
        if H % scale or W % scale:
            raise ValueError(f"coarse_to_fine scale {scale} does not divide the image size {W} x {H}")
        r = type(renderer)(W // scale, H // scale)
        K_l = scale_intrinsics(K, 1.0 / scale)   # s×s pixel blocks averaged
        A = F.avg_pool2d(A_obs[None].float(), scale)[0] if D else A_obs.new_zeros((0, H // scale, W // scale))
        m = None if obs_mask is None else F.max_pool2d(obs_mask.to(A_obs.device).float()[None, None], scale)[0, 0] > 0
    h, w = A.shape[1:]
    obs_flat = None if m is None else m.to(A_obs.device).reshape(-1).bool()
    psi = None
    if obs_inst is not None and config is not None and config.silhouette_weight > 0:
        inst_l = np.asarray(obs_inst)[scale // 2::scale, scale // 2::scale]
        psi = torch.as_tensor(silhouette_potential(inst_l, num_objects, config.silhouette_band_px / scale,
                                                   config.silhouette_ramp_px / scale),
                              device=A_obs.device).reshape(num_objects, h * w)
    agree = obs_flat
    margin = 0 if config is None else -(-config.feature_margin_px // scale)
    if obs_flat is not None and margin > 0:   # erode: a pixel stays if its (2m+1)² window is all observed object
        win = 2 * margin + 1
        agree = (-F.max_pool2d(-obs_flat.reshape(1, 1, h, w).float(), win, 1, margin) > 0).reshape(-1)
    return _Level(scale, r, K_l, h, w, A.permute(1, 2, 0).reshape(h * w, D).contiguous(), obs_flat,
                  torch.zeros(h * w, dtype=torch.bool, device=A_obs.device), psi, agree)


def pyramid_loss(diff, union, union_mark, H: int, W: int, levels: int):
    """``diff`` (U, D) residual A_R − A_O at flat pixel indices ``union`` (U,) of an H×W image, ``union_mark``
    (H*W,) bool the same pixels as a mask; the masked residual r (zero elsewhere, also beyond the border)
    compared on a box pyramid: ``L = Σ_l 4^l Σ (avgpool_{2^l} r)²`` over l < ``levels`` (l = 0: the plain
    loss). Returns ``(L, at)`` with ``at(pix (P,)) -> (P, D)`` dL/dA_R at flat pixels (zero outside ``union``).

    Coarser levels carry the residual of observed-object pixels beyond the 1-px ring into the ring and edge
    pixels, where LightDR can turn it into a pose gradient. Computed on the union's bounding box aligned to
    the coarsest block (exactly the full-image result: r is zero outside it), successive 2× pooling.
    """
    D = diff.shape[1]
    S = 2 ** (levels - 1)
    y, x = union // W, union % W
    y0 = int(y.min()) // S * S if len(union) else 0
    x0 = int(x.min()) // S * S if len(union) else 0
    h = -(-(int(y.max()) + 1 - y0) // S) * S if len(union) else S
    w = -(-(int(x.max()) + 1 - x0) // S) * S if len(union) else S
    r = torch.zeros((D, h, w), dtype=diff.dtype, device=diff.device)
    r[:, y - y0, x - x0] = diff.T
    loss = (r * r).sum()
    pooled = [r]
    for level in range(1, levels):
        pooled.append(F.avg_pool2d(pooled[-1][None], 2)[0])
        loss = loss + 4**level * (pooled[-1] * pooled[-1]).sum()
    acc = 2.0 * pooled[-1]
    for level in range(levels - 2, -1, -1):  # dL/dr = Σ_l 4^l · 2 · P_lᵀ p_l = Σ_l 2 · up_{2^l}(p_l)
        acc = acc.repeat_interleave(2, 1).repeat_interleave(2, 2) + 2.0 * pooled[level]

    def at(pix: torch.Tensor) -> torch.Tensor:
        py, px = pix // W - y0, pix % W - x0
        inside = (py >= 0) & (py < h) & (px >= 0) & (px < w) & union_mark[pix]
        out = acc[:, py.clamp(0, h - 1), px.clamp(0, w - 1)].T
        return out * inside[:, None].to(out.dtype)

    return loss, at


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
    if not isinstance(A_obs, torch.Tensor) or A_obs.ndim != 3:
        raise ValueError(f"A_obs must be a (D, H, W) torch tensor, got {type(A_obs).__name__} "
                         f"{tuple(getattr(A_obs, 'shape', ()))}")
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (len(meshes), 4, 4) or not np.isfinite(T_init).all():
        raise ValueError(f"T_init must be finite (N, 4, 4) with N = {len(meshes)} meshes, got {T_init.shape}")
    device = A_obs.device
    D = A_obs.shape[0]
    if obs_mask is not None and not isinstance(obs_mask, torch.Tensor):
        obs_mask = torch.as_tensor(np.asarray(obs_mask))
    if config.feature_region == "agree" and obs_mask is None:
        raise ValueError('feature_region="agree" needs obs_mask (the observed object pixels)')
    if config.silhouette_weight > 0 and obs_inst is None:
        raise ValueError("silhouette_weight > 0 needs obs_inst (the observed instance map)")
    if obs_inst is not None:
        obs_inst = obs_inst.cpu().numpy() if isinstance(obs_inst, torch.Tensor) else np.asarray(obs_inst)
    T = np.array(T_init, dtype=np.float64).reshape(-1, 4, 4)
    N = len(T)
    levels = [_level(s, renderer, K, A_obs, obs_mask, obs_inst, config, N) for s in (config.coarse_to_fine or (1,))]
    if config.depth_weight > 0:
        if depth_obs is None:
            raise ValueError("RefineConfig.depth_weight > 0 needs depth_obs, the observed depth (H, W) in metres")
        depth_full = as_depth_tensor(depth_obs, device)
        if tuple(depth_full.shape) != tuple(A_obs.shape[1:]):
            raise ValueError(f"depth_obs must be (H, W) = {tuple(A_obs.shape[1:])}, got {tuple(depth_full.shape)}")
        for lv in levels:
            lv.depth = downsample_depth(depth_full, lv.scale)
    elif D == 0:
        raise ValueError("A_obs has no channels and RefineConfig.depth_weight is 0: nothing to refine against")
    cache = np.zeros((N, 6))
    radius = np.array([object_radius(m) for m in meshes]) if config.rotation_unit == "radius" else np.ones(N)
    losses: list[float] = []
    history = [T.copy()] if config.record_history else None
    best_loss, best_it, best_T = np.inf, 0, T.copy()
    timings = {"render": 0.0, "gradient": 0.0, "update": 0.0}
    t_start = time.perf_counter()

    for it in range(config.iterations):
        lv = levels[min(it * len(levels) // config.iterations, len(levels) - 1)]
        H, W, K_l, A_obs_flat, obs_flat, union_mark = lv.height, lv.width, lv.K, lv.A_obs_flat, lv.obs_flat, lv.union_mark
        t0 = time.perf_counter()
        gbuf = lv.renderer.render(meshes, T, K_l)
        if abstract_render is None:
            image, A_R, backward = _default_abstract_render(gbuf, device, D)
        else:
            image, A_R, backward = abstract_render(gbuf)
        _sync(device)
        t1 = time.perf_counter()

        pixels = gbuffer_pixels(gbuf, device, config.occlusion_test)
        agree = config.feature_region == "agree"
        inst_t = torch.as_tensor(np.ascontiguousarray(gbuf.inst), device=device) if (agree or lv.psi is not None) else None
        union_mark.zero_()
        if agree:  # features compared only where the rendered and the observed masks agree
            union_mark |= (inst_t.reshape(-1) > 0) & lv.agree_flat
        else:
            union_mark[pixels.pix] = True
            if obs_flat is not None:
                union_mark |= obs_flat
        union = torch.nonzero(union_mark).squeeze(1)
        A_R_flat = A_R.permute(1, 2, 0).reshape(H * W, D)  # channels last, (H*W, D)
        diff = A_R_flat.index_select(0, union) - A_obs_flat.index_select(0, union)
        w_level = float(lv.scale**2)  # a pixel of level s stands for s² full-resolution pixels
        w2 = w_level * config.feature_weight
        if config.loss_pyramid <= 1 or D == 0:  # D = 0: no feature channels, the depth term alone
            loss = w2 * float((diff * diff).sum())
            if backward is None:  # image is A_R: dL/dI at the dilated pixels directly.
                dl = 2.0 * w2 * (A_R_flat.index_select(0, pixels.pix) - A_obs_flat.index_select(0, pixels.pix))
                if agree:
                    dl = dl * union_mark[pixels.pix][:, None].to(dl.dtype)
            else:
                dL_dA = torch.zeros_like(A_R_flat)
                dL_dA[union] = 2.0 * w2 * diff
        else:
            loss_t, at = pyramid_loss(diff, union, union_mark, H, W, config.loss_pyramid)
            loss = w2 * float(loss_t)
            if backward is None:
                dl = w2 * at(pixels.pix)
            else:
                dL_dA = torch.zeros_like(A_R_flat)
                dL_dA[union] = w2 * at(union)
        if backward is not None:
            dL_dimage = backward(dL_dA.reshape(H, W, D).permute(2, 0, 1))
            dl = dL_dimage.permute(1, 2, 0).reshape(H * W, -1).index_select(0, pixels.pix)
        grad_image = fill_ring(image, inst_t) if (agree and backward is None) else image
        if lv.psi is not None:  # the dead-zone silhouette region term (refiner.silhouette)
            ws = config.silhouette_weight * w_level
            S = instance_indicators(inst_t, N, grad_image.dtype)
            loss += ws * float((S.reshape(N, -1) * lv.psi).sum())
            dl_s = torch.zeros((len(pixels.pix), N), dtype=dl.dtype, device=device)
            dl_s[torch.arange(len(pixels.pix), device=device), pixels.obj] = ws * lv.psi[pixels.obj, pixels.pix].to(dl.dtype)
            grad_image = torch.cat([grad_image, S], 0)
            dl = torch.cat([dl, dl_s], 1)
        grad = pose_gradient_from_pixels(pixels, grad_image, dl, T, K_l, num_objects=N)
        if lv.depth is not None:
            d_loss, d_grad = depth_loss_and_gradient(gbuf, pixels, lv.depth, T, K_l,
                                                     weight=config.depth_weight, scale_m=config.depth_scale_m,
                                                     outlier_m=config.depth_outlier_m)
            loss += w_level * d_loss
            grad = grad + w_level * d_grad.to(grad.dtype)
        g = grad.detach().double().cpu().numpy()
        t2 = time.perf_counter()

        losses.append(loss)
        if loss < best_loss:
            best_loss, best_it, best_T = loss, it, T.copy()
        basis = optimiser_basis(T, config, radius)  # (N, 6, 6): optimiser parameters -> object-frame δ
        g_opt = np.einsum("nij,ni->nj", basis, g)  # dL/dθ = Bᵀ dL/dδ
        cache += g_opt * g_opt
        lr_t = config.lr * config.lr_decay**it
        step = lr_t * g_opt / (np.sqrt(cache) + config.eps)
        T = apply_delta(T, -np.einsum("nij,nj->ni", basis, step))
        if history is not None:
            history.append(T.copy())
        t3 = time.perf_counter()
        timings["render"] += t1 - t0
        timings["gradient"] += t2 - t1
        timings["update"] += t3 - t2

    return RefineResult(
        poses=T,
        loss=losses,
        pose_history=history,
        best_iteration=best_it,
        best_poses=best_T,
        seconds=time.perf_counter() - t_start,
        timings=timings,
    )
