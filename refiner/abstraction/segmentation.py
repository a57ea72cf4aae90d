"""From the network's segmentation logits to the observed label map that the refiner compares against.

The refiner breaks on a silhouette a few pixels off (``results/mask_error_curve/``), while the network's head has
output stride 4 at its input scale (320 px wide for the shipped checkpoint: 8 px at 640x480). Two steps close
most of that gap without retraining:

1. :func:`restrict_to_classes` — the argmax over the background and the classes the initialization reports
   present in the frame (a refiner only refines those; other classes cannot be in its loss anyway).
2. :func:`refine_label` — per present class, the network's mask seeds GrabCut (``cv2.grabCut``: colour
   Gaussian mixtures of object and background plus a graph cut along image edges), which snaps the upsampled
   boundary to the image's colour edges: pixels deep inside the mask are certain object, pixels far outside it
   certain background, the band between is decided by the cut. The other objects' pixels count as background.

Settings live in :class:`MaskRefinement` (``iterations=0`` switches step 2 off).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch


@dataclass(frozen=True)
class MaskRefinement:
    """GrabCut settings of :func:`refine_object_mask` (pixels at the image's resolution).

    ``iterations``: GrabCut iterations (0 = no refinement, the network's argmax as it is);
    ``sure_object_px``: side of the square the network mask is eroded by; what remains is certain object;
    ``band_px``: side of the square the mask is dilated by; everything beyond is certain background;
    ``context_px``: GrabCut sees only the mask's bounding box grown by ``band_px // 2 + context_px`` (the band,
    then a ring of this width of certain background that its colour model learns from); None = the whole image.
    The crop is about 4x faster than the whole 640x480 image and its masks are as close to the true ones or
    closer (background colours near the object, not the whole scene's): 1 - IoU against the GT labels of the
    three validation sets (seeds 11 / 17 / 31, 336 objects) 0.108 / 0.108 / 0.150 with 32 px, 0.114 / 0.114 / 0.154
    with the whole image (``results/descriptors/README.md``, third round).
    """

    iterations: int = 3
    sure_object_px: int = 9
    band_px: int = 31
    context_px: int | None = 32

    def __post_init__(self):
        if (
            self.iterations < 0
            or self.sure_object_px < 0
            or self.band_px < 1
            or (self.context_px is not None and self.context_px < 1)
        ):
            raise ValueError(
                "MaskRefinement needs iterations >= 0, sure_object_px >= 0, band_px >= 1 and "
                f"context_px >= 1 or None; got {self}"
            )

    def describe(self) -> dict:
        d = {
            "method": "grabcut" if self.iterations else "none",
            "iterations": self.iterations,
            "sure_object_px": self.sure_object_px,
            "band_px": self.band_px,
        }
        if self.context_px is not None:  # absent: the whole image (the hash of runs before the crop)
            d["context_px"] = self.context_px
        return d


def restrict_to_classes(seg: torch.Tensor, classes=None) -> torch.Tensor:
    """Label map (H, W) long (0 = background) = argmax of the logits ``seg`` (C, H, W) over the background and
    ``classes`` (class ids 1..C-1; None = all classes)."""
    if classes is None:
        return seg.argmax(dim=0)
    allowed = torch.zeros(seg.shape[0], dtype=torch.bool, device=seg.device)
    allowed[0] = True
    ids = [int(c) for c in classes if 0 < int(c) < seg.shape[0]]
    allowed[ids] = True
    return seg.masked_fill(~allowed[:, None, None], float("-inf")).argmax(dim=0)


def refine_object_mask(
    rgb: np.ndarray, mask: np.ndarray, settings: MaskRefinement = MaskRefinement(), background: np.ndarray | None = None
) -> np.ndarray:
    """(H, W) bool object mask ``mask`` snapped to the colour edges of ``rgb`` (H, W, 3) uint8 by GrabCut.

    ``background``: optional (H, W) bool pixels that are certainly not this object (e.g. other objects).
    An empty mask, or one GrabCut cannot model (e.g. no certain background), is returned unchanged.
    """
    mask = np.asarray(mask, bool)
    if settings.iterations == 0 or not mask.any():
        return mask.copy()
    if settings.context_px is None:
        return _grabcut(rgb, mask, settings, background)
    ys, xs = np.nonzero(mask)
    pad = settings.band_px // 2 + settings.context_px
    y0, y1 = max(0, ys.min() - pad), min(mask.shape[0], ys.max() + 1 + pad)
    x0, x1 = max(0, xs.min() - pad), min(mask.shape[1], xs.max() + 1 + pad)
    out = np.zeros_like(mask)
    out[y0:y1, x0:x1] = _grabcut(
        rgb[y0:y1, x0:x1],
        mask[y0:y1, x0:x1],
        settings,
        None if background is None else np.asarray(background, bool)[y0:y1, x0:x1],
    )
    return out


def _grabcut(rgb: np.ndarray, mask: np.ndarray, settings: MaskRefinement, background: np.ndarray | None) -> np.ndarray:
    """:func:`refine_object_mask` on the image it is given (a non-empty ``mask``)."""
    m8 = mask.astype(np.uint8)
    trimap = np.full(mask.shape, cv2.GC_PR_BGD, np.uint8)
    trimap[mask] = cv2.GC_PR_FGD
    if settings.sure_object_px > 1:
        trimap[cv2.erode(m8, np.ones((settings.sure_object_px,) * 2, np.uint8)) > 0] = cv2.GC_FGD
    far = cv2.dilate(m8, np.ones((settings.band_px,) * 2, np.uint8)) == 0
    if background is not None:
        far |= np.asarray(background, bool) & ~mask
    trimap[far] = cv2.GC_BGD
    if not far.any():
        return mask.copy()
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(0)  # GrabCut's k-means draws from OpenCV's per-thread RNG: seed it, so a mask does not
    try:  # depend on what this process segmented before (runs stay identical across shards)
        cv2.grabCut(
            np.ascontiguousarray(rgb[..., ::-1]),
            trimap,
            None,
            bgd,
            fgd,
            settings.iterations,  # type: ignore[call-overload]
            cv2.GC_INIT_WITH_MASK,
        )  # (cv2's stubs do not accept None for the unused rectangle)
    except cv2.error:  # degenerate colour models (e.g. a flat image): keep the network's mask
        return mask.copy()
    return (trimap == cv2.GC_FGD) | (trimap == cv2.GC_PR_FGD)


def refine_label(
    rgb: np.ndarray, label: np.ndarray, classes, settings: MaskRefinement = MaskRefinement()
) -> np.ndarray:
    """Label map (H, W) int64 with each class of ``classes`` refined by :func:`refine_object_mask`.

    A refined mask may take pixels from the background, never from another class's mask; where two refined
    masks overlap, the class listed first keeps the pixel. Classes not in ``classes`` become background.
    """
    label = np.asarray(label)
    out = np.zeros(label.shape, np.int64)
    for c in classes:
        own = label == c
        if not own.any():
            continue
        refined = refine_object_mask(rgb, own, settings)
        out[refined & (own | (label == 0)) & (out == 0)] = c
    return out
