"""Scene-level joint pose refinement by abstract render-and-compare (paper section V).

Every iteration renders all objects of the frame at their current poses (one G-buffer), compares the
rendered abstract image ``A_R`` with the observed one ``A_O`` and moves every pose along LightDR's
screen-space gradient (:mod:`refiner.lightdr`) with AdaGrad.

Loss (no normalisation): ``L = Σ_{p ∈ M} Σ_d (A_R[d, p] − A_O[d, p])²`` over the union ``M`` of the
objects' dilated masks (plus ``obs_mask``, the pixels the observed abstraction labels as object, when
given). Pixels outside the dilated masks cannot move with any pose, so ``obs_mask`` changes the reported
loss (and the best-iteration choice), not the gradient.

AdaGrad as in the authors' code with the paper's exponential decay: per pose parameter
``cache += g²; step = lr·decay^t · g / (√cache + eps); T ← apply_delta(T, −step)``; the state persists
across iterations, δ is re-zeroed after each update (each step linearises around the current pose).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import torch

from refiner.lightdr import apply_delta, gbuffer_pixels, pose_gradient_from_pixels

AbstractRender = Callable[[object], tuple[torch.Tensor, torch.Tensor, Callable[[torch.Tensor], torch.Tensor]]]
"""``(gbuf) -> (image (C,H,W), A_R (D,H,W), backward)``, ``backward(dL_dA_R (D,H,W)) -> dL_dimage (C,H,W)``."""


@dataclass(frozen=True)
class RefineConfig:
    """Optimiser settings; defaults are the paper's (AdaGrad, lr 1e-2, decay 0.99 per iteration, 50 its).

    ``record_history`` keeps every iteration's poses in :attr:`RefineResult.pose_history`;
    ``occlusion_test`` can switch LightDR's occlusion edge handling off (diagnostics only).
    """

    iterations: int = 50
    lr: float = 1e-2
    lr_decay: float = 0.99
    eps: float = 1e-8
    record_history: bool = False
    occlusion_test: bool = True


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


def _default_abstract_render(gbuf, device):
    """A_R = the G-buffer features of the feature-annotated meshes; image = A_R, backward = identity."""
    if gbuf.feat is None:
        raise ValueError("meshes carry no features: annotate them (Mesh.with_features) or pass abstract_render")
    feat = torch.as_tensor(gbuf.feat, device=device).permute(2, 0, 1)
    return feat, feat, None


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
) -> RefineResult:
    """Refine all objects of one frame jointly.

    renderer: a :class:`refiner.gbuffer.GBufferRenderer` (``render(meshes, T (N,4,4), K) -> GBuffer``);
    meshes: N meshes (feature-annotated for the default pipeline); T_init (N, 4, 4) object-to-camera,
    metres; K (3, 3); A_obs (D, H, W) torch observed abstract image (its device is used for all maths);
    abstract_render: optional render-abstraction variant (see :data:`AbstractRender`), default A_R =
    ``gbuf.feat``; obs_mask: optional (H, W) bool pixels that the observation labels as object (loss only).
    """
    if not isinstance(A_obs, torch.Tensor) or A_obs.ndim != 3:
        raise ValueError(f"A_obs must be a (D, H, W) torch tensor, got {type(A_obs).__name__} "
                         f"{tuple(getattr(A_obs, 'shape', ()))}")
    T_init = np.asarray(T_init, dtype=np.float64)
    if T_init.shape != (len(meshes), 4, 4) or not np.isfinite(T_init).all():
        raise ValueError(f"T_init must be finite (N, 4, 4) with N = {len(meshes)} meshes, got {T_init.shape}")
    device = A_obs.device
    D, H, W = A_obs.shape
    A_obs_flat = A_obs.permute(1, 2, 0).reshape(H * W, D).contiguous()  # channels last
    obs_flat = None
    if obs_mask is not None:
        obs_flat = torch.as_tensor(np.asarray(obs_mask) if not isinstance(obs_mask, torch.Tensor) else obs_mask,
                                   device=device).reshape(-1).bool()
    T = np.array(T_init, dtype=np.float64).reshape(-1, 4, 4)
    N = len(T)
    cache = np.zeros((N, 6))
    losses: list[float] = []
    history = [T.copy()] if config.record_history else None
    best_loss, best_it, best_T = np.inf, 0, T.copy()
    timings = {"render": 0.0, "gradient": 0.0, "update": 0.0}
    union_mark = torch.zeros(H * W, dtype=torch.bool, device=device)
    t_start = time.perf_counter()

    for it in range(config.iterations):
        t0 = time.perf_counter()
        gbuf = renderer.render(meshes, T, K)
        if abstract_render is None:
            image, A_R, backward = _default_abstract_render(gbuf, device)
        else:
            image, A_R, backward = abstract_render(gbuf)
        _sync(device)
        t1 = time.perf_counter()

        pixels = gbuffer_pixels(gbuf, device, config.occlusion_test)
        union_mark.zero_()
        union_mark[pixels.pix] = True
        if obs_flat is not None:
            union_mark |= obs_flat
        union = torch.nonzero(union_mark).squeeze(1)
        A_R_flat = A_R.permute(1, 2, 0).reshape(H * W, D)  # channels last, (H*W, D)
        diff = A_R_flat.index_select(0, union) - A_obs_flat.index_select(0, union)
        loss = float((diff * diff).sum())
        if backward is None:  # image is A_R: dL/dI at the dilated pixels directly.
            dl = 2.0 * (A_R_flat.index_select(0, pixels.pix) - A_obs_flat.index_select(0, pixels.pix))
        else:
            dL_dA = torch.zeros_like(A_R_flat)
            dL_dA[union] = 2.0 * diff
            dL_dimage = backward(dL_dA.reshape(H, W, D).permute(2, 0, 1))
            dl = dL_dimage.permute(1, 2, 0).reshape(H * W, -1).index_select(0, pixels.pix)
        grad = pose_gradient_from_pixels(pixels, image, dl, T, K, num_objects=N)
        g = grad.detach().double().cpu().numpy()
        t2 = time.perf_counter()

        losses.append(loss)
        if loss < best_loss:
            best_loss, best_it, best_T = loss, it, T.copy()
        cache += g * g
        lr_t = config.lr * config.lr_decay**it
        step = lr_t * g / (np.sqrt(cache) + config.eps)
        T = apply_delta(T, -step)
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
