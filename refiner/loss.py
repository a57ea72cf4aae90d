"""The image loss of :func:`refiner.refine.refine_scene` and its gradient with respect to the rendered image.

The paper's loss (no normalisation) ``L = Σ_{p ∈ M} Σ_d (A_R[d, p] − A_O[d, p])²`` over the union ``M`` of the
objects' dilated masks (plus ``obs_mask``, the pixels the observed abstraction labels as object, when given);
with ``RefineConfig.loss_pyramid`` > 1 also summed over coarser box-pyramid levels of the same masked
residual (:func:`pyramid_loss`). With the plain loss (one level) pixels outside the dilated masks cannot move
any pose, so ``obs_mask`` changes only the reported loss; with the pyramid their residual reaches the pose
gradient through the coarse levels. ``feature_region="agree"`` compares features only where the rendered and
observed masks agree; ``silhouette_weight`` > 0 adds the dead-zone silhouette term (:mod:`refiner.silhouette`).
AdaGrad's step is invariant to scaling the loss (up to ``eps``), so the loss stays the plain sum.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from refiner.silhouette import fill_ring, instance_indicators, silhouette_potential


@dataclass
class Targets:
    """The observation at one resolution (1/``scale``), flattened as the loss reads it (H*W pixels)."""

    scale: int
    height: int
    width: int
    A_obs_flat: torch.Tensor  # (H*W, D) observed abstract image, channels last
    obs_flat: torch.Tensor | None  # (H*W,) bool observed object pixels, or None
    union_mark: torch.Tensor  # (H*W,) bool scratch: the pixels the loss compares this iteration
    psi: torch.Tensor | None = None  # (N, H*W) silhouette potential (refiner.silhouette), or None
    agree_flat: torch.Tensor | None = None  # (H*W,) bool observed mask eroded by feature_margin_px (agree)

    def crop(self, x0: int, y0: int, w: int, h: int) -> "Targets":
        """The same observation restricted to the pixel rectangle ``[y0:y0+h, x0:x0+w]`` (copies, h*w pixels).

        :func:`value_and_grad` on the crop equals the full-image result when every pixel that enters the loss
        or LightDR's central differences lies in it (:func:`refiner.refine.crop_box`); the loss pyramid also
        needs ``x0`` and ``y0`` to be multiples of its coarsest block.
        """
        H, W = self.height, self.width

        def cut(flat):  # (H*W, ...) -> (h*w, ...)
            if flat is None:
                return None
            rest = flat.shape[1:]
            return flat.reshape(H, W, *rest)[y0 : y0 + h, x0 : x0 + w].reshape(h * w, *rest)

        psi = (
            None
            if self.psi is None
            else self.psi.reshape(-1, H, W)[:, y0 : y0 + h, x0 : x0 + w].reshape(self.psi.shape[0], h * w)
        )
        return Targets(
            self.scale,
            h,
            w,
            cut(self.A_obs_flat),
            cut(self.obs_flat),
            torch.zeros(h * w, dtype=torch.bool, device=self.union_mark.device),
            psi,
            cut(self.agree_flat),
        )


def observation_targets(
    scale: int, A_obs: torch.Tensor, obs_mask, obs_inst=None, config=None, num_objects: int = 0
) -> Targets:
    """The :class:`Targets` of an observation at 1/``scale`` resolution.

    Args:
        scale: integer downsampling factor (must divide H and W); s×s blocks of ``A_obs`` are averaged.
        A_obs: (D, H, W) observed abstract image (torch; its device is used).
        obs_mask: optional (H, W) bool observed object pixels (max-pooled to the level).
        obs_inst: optional (H, W) int observed instance map (``i + 1`` = object i), for the silhouette term.
        config: the :class:`refiner.refine.RefineConfig` (silhouette and margin settings), or None.
        num_objects: N, the objects refined.
    Returns:
        the level's :class:`Targets`.
    """
    D, H, W = A_obs.shape
    if scale == 1:
        A, m = A_obs, obs_mask
    else:
        if H % scale or W % scale:
            raise ValueError(f"coarse_to_fine scale {scale} does not divide the image size {W} x {H}")
        A = F.avg_pool2d(A_obs[None].float(), scale)[0] if D else A_obs.new_zeros((0, H // scale, W // scale))
        m = None if obs_mask is None else F.max_pool2d(obs_mask.to(A_obs.device).float()[None, None], scale)[0, 0] > 0
    h, w = A.shape[1:]
    obs_flat = None if m is None else m.to(A_obs.device).reshape(-1).bool()
    psi = None
    if obs_inst is not None and config is not None and config.silhouette_weight > 0:
        inst_l = np.asarray(obs_inst)[scale // 2 :: scale, scale // 2 :: scale]
        psi = torch.as_tensor(
            silhouette_potential(
                inst_l, num_objects, config.silhouette_band_px / scale, config.silhouette_ramp_px / scale
            ),
            device=A_obs.device,
        ).reshape(num_objects, h * w)
    agree = obs_flat
    margin = 0 if config is None else -(-config.feature_margin_px // scale)
    if obs_flat is not None and margin > 0:  # erode: a pixel stays if its (2m+1)² window is all observed object
        win = 2 * margin + 1
        agree = (-F.max_pool2d(-obs_flat.reshape(1, 1, h, w).float(), win, 1, margin) > 0).reshape(-1)
    return Targets(
        scale,
        h,
        w,
        A.permute(1, 2, 0).reshape(h * w, D).contiguous(),
        obs_flat,
        torch.zeros(h * w, dtype=torch.bool, device=A_obs.device),
        psi,
        agree,
    )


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


def value_and_grad(
    targets: Targets, inst, pixels, image: torch.Tensor, A_R: torch.Tensor, backward, config, num_objects: int
) -> tuple[float, torch.Tensor, torch.Tensor]:
    """The image loss at the rendered poses and its gradient at LightDR's dilated pixels.

    Args:
        targets: the observation at this level (:func:`observation_targets`).
        inst: (H, W) rendered instance map of the G-buffer (``i + 1`` = object i, 0 = none).
        pixels: the G-buffer's :class:`refiner.lightdr.DilatedPixels` (P pixels).
        image: (C, H, W) what was rendered (A_R, or RGB for a render-abstraction variant).
        A_R: (D, H, W) rendered abstract image.
        backward: None when ``image`` is ``A_R``, else ``dL/dA_R (D, H, W) -> dL/dimage (C, H, W)``.
        config: the :class:`refiner.refine.RefineConfig` (loss settings).
        num_objects: N.
    Returns:
        ``(loss, grad_image, dl)``: the loss (float, weighted by the level's s²), the image LightDR
        differentiates (C', H, W) (``image``, ring-filled with ``agree``, plus N silhouette indicators with
        the silhouette term) and dL/d(grad_image) at the P dilated pixels, (P, C').
    """
    H, W, A_obs_flat, obs_flat, union_mark = (
        targets.height,
        targets.width,
        targets.A_obs_flat,
        targets.obs_flat,
        targets.union_mark,
    )
    device, D, N = A_obs_flat.device, A_obs_flat.shape[1], num_objects
    agree = config.feature_region == "agree"
    inst_t = torch.as_tensor(np.ascontiguousarray(inst), device=device) if (agree or targets.psi is not None) else None
    union_mark.zero_()
    if agree:  # features compared only where the rendered and the observed masks agree
        assert inst_t is not None and targets.agree_flat is not None  # set for 'agree' (observation_targets)
        union_mark |= (inst_t.reshape(-1) > 0) & targets.agree_flat
    else:
        union_mark[pixels.pix] = True
        if obs_flat is not None:
            union_mark |= obs_flat
    union = torch.nonzero(union_mark).squeeze(1)
    A_R_flat = A_R.permute(1, 2, 0).reshape(H * W, D)  # channels last, (H*W, D)
    diff = A_R_flat.index_select(0, union) - A_obs_flat.index_select(0, union)
    w_level = float(targets.scale**2)  # a pixel of level s stands for s² full-resolution pixels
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
    grad_image = image
    if agree and backward is None:
        assert inst_t is not None
        grad_image = fill_ring(image, inst_t)
    if targets.psi is not None:  # the dead-zone silhouette region term (refiner.silhouette)
        ws = config.silhouette_weight * w_level
        assert inst_t is not None
        S = instance_indicators(inst_t, N, grad_image.dtype)
        loss += ws * float((S.reshape(N, -1) * targets.psi).sum())
        dl_s = torch.zeros((len(pixels.pix), N), dtype=dl.dtype, device=device)
        dl_s[torch.arange(len(pixels.pix), device=device), pixels.obj] = ws * targets.psi[pixels.obj, pixels.pix].to(
            dl.dtype
        )
        grad_image = torch.cat([grad_image, S], 0)
        dl = torch.cat([dl, dl_s], 1)
    return loss, grad_image, dl
