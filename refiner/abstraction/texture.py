"""The texture abstraction: the camera image's colours against the models' texture colours, no network.

A_O is the observed colour image (lightly blurred) and A_R the object meshes rendered with their texture maps'
colours, both mapped into ``[FEATURE_LOW, 1]`` per channel (so a descriptor is never the background's 0). The
object masks come from the poses, not from a network: each object's silhouette rendered at the current pose
seeds a GrabCut segmentation of the image (:func:`segment_at_poses`), and the refinement alternates between
segmenting at the current poses and optimising (:class:`PoseSegmentation`). It transfers to real frames where the
learned abstraction, trained on synthetic frames, does not (``docs/abstraction.md``): it needs only the texture
maps, which YCB-Video's models have.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import torch

from refiner.abstraction.segmentation import MaskRefinement, refine_object_mask

FEATURE_LOW = 0.2
"""Colour 0 maps to this value, colour 1 to 1: background pixels (0) stay apart from black surfaces."""
TEXTURE_BLUR_FRACTION = 6.0 / 1024.0
"""Gaussian sigma of the texture map's blur before sampling, as a fraction of its width (6 px on YCB's 1024² maps):
a vertex samples the colour of its surroundings, not one texel (the meshes have about 8k vertices)."""


def colour_features(rgb01: np.ndarray) -> np.ndarray:
    """(..., 3) RGB in [0, 1] -> (..., 3) float32 descriptors in [FEATURE_LOW, 1]."""
    return (FEATURE_LOW + (1.0 - FEATURE_LOW) * np.clip(rgb01, 0.0, 1.0)).astype(np.float32)


def texture_vertex_features(uv: np.ndarray, texture: np.ndarray) -> np.ndarray:
    """(V, 3) float32 per-vertex descriptors: the blurred texture's colour at each vertex's UV (OBJ convention, v up).

    ``uv``: (V, 2) in [0, 1]; ``texture``: (Ht, Wt, 3) uint8 RGB."""
    tex = np.asarray(texture)
    if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8:
        raise ValueError(f"texture must be (H, W, 3) uint8 RGB, got {tex.shape} {tex.dtype}")
    uv = np.asarray(uv, dtype=np.float64)
    if uv.ndim != 2 or uv.shape[1] != 2:
        raise ValueError(f"uv must be (V, 2), got {uv.shape}")
    h, w = tex.shape[:2]
    blurred = cv2.GaussianBlur(tex, (0, 0), max(0.5, TEXTURE_BLUR_FRACTION * w)).astype(np.float32) / 255.0
    col = np.clip(np.round(np.clip(uv[:, 0], 0.0, 1.0) * (w - 1)), 0, w - 1).astype(np.int64)
    row = np.clip(np.round((1.0 - np.clip(uv[:, 1], 0.0, 1.0)) * (h - 1)), 0, h - 1).astype(np.int64)
    return colour_features(blurred[row, col])


def colour_observation(rgb: np.ndarray, blur_px: float) -> torch.Tensor:
    """(3, H, W) float32 A_O of the colour image ``rgb`` (H, W, 3) uint8: blurred by a Gaussian of sigma ``blur_px``
    (0: none) and mapped as :func:`colour_features`. Not masked: the caller multiplies by the object mask."""
    img = np.asarray(rgb)
    if img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"colour image must be (H, W, 3), got {img.shape}")
    x = img.astype(np.float32) / 255.0
    blurred = cv2.GaussianBlur(x, (0, 0), blur_px) if blur_px > 0 else x
    return torch.from_numpy(colour_features(blurred)).permute(2, 0, 1).contiguous()


GAIN_LIMITS = (0.25, 4.0)
"""The per-channel colour gain of :func:`match_colour_gain` is clipped to this range."""
MIN_GAIN_PIXELS = 50
"""An object whose observed and rendered masks share fewer pixels keeps its observed colours as they are."""


def match_colour_gain(
    A_full: torch.Tensor, obs_inst: np.ndarray, rendered_feat: np.ndarray, rendered_inst: np.ndarray
) -> torch.Tensor:
    """(3, H, W) A_O: the observed colours ``A_full`` (3, H, W; :func:`colour_observation`) inside each object's
    observed mask (``obs_inst == i + 1``), divided per channel by the ratio of their mean to the rendered texture
    colours' mean (``rendered_feat`` (H, W, 3) at ``rendered_inst == i + 1``) over the pixels both masks cover,
    clipped to :data:`GAIN_LIMITS`; 0 outside the masks. The camera's exposure and white balance then do not count
    as a colour difference, only the pattern does."""
    scale = 1.0 - FEATURE_LOW
    x = (A_full.permute(1, 2, 0).cpu().numpy() - FEATURE_LOW) / scale
    rendered = (np.asarray(rendered_feat, np.float32) - FEATURE_LOW) / scale
    obs_inst = np.asarray(obs_inst)
    out = np.zeros_like(x)
    for i in np.unique(obs_inst[obs_inst > 0]):
        own = obs_inst == i
        both = own & (np.asarray(rendered_inst) == i)
        gain = np.ones(3, np.float32)
        if both.sum() >= MIN_GAIN_PIXELS:
            gain = np.clip(x[both].mean(0) / np.maximum(rendered[both].mean(0), 1e-3), *GAIN_LIMITS)
        out[own] = x[own] / gain
    features = colour_features(out) * (obs_inst > 0)[..., None]
    return torch.from_numpy(features.astype(np.float32)).permute(2, 0, 1).to(A_full.device)


@dataclass(frozen=True)
class PoseSegmentation:
    """How the texture abstraction finds the objects in the image.

    ``grabcut``: each object's rendered visible silhouette at the current pose, eroded by ``sure_object_px``, is
    certain object; the silhouette dilated by ``band_px`` bounds it (beyond: certain background), and the other
    objects' silhouettes are background (:func:`refiner.abstraction.segmentation.refine_object_mask`).
    ``rounds``: the refinement runs in this many rounds of equal iteration counts, each segmenting at the poses the
    round before reached (the first at the initialization), so the masks follow the poses as they improve.
    ``blur_px``: sigma of the Gaussian blur of the observed colour image (pixels at the frame's resolution).
    ``colour_gain``: each object's observed colours are matched to its texture's by a per-channel gain
    (:func:`match_colour_gain`) each time it is segmented.
    Chosen on the real validation video 0000 (``results/real_frames/``), checked on videos 0001-0002.
    """

    grabcut: MaskRefinement = MaskRefinement(iterations=3, sure_object_px=21, band_px=61, context_px=32)
    rounds: int = 3
    blur_px: float = 2.0
    colour_gain: bool = True

    def __post_init__(self):
        if self.rounds < 1 or not self.blur_px >= 0:
            raise ValueError(f"PoseSegmentation needs rounds >= 1 and blur_px >= 0; got {self}")

    def describe(self) -> dict:
        """The settings as they enter the run hash."""
        return {
            "grabcut": self.grabcut.describe(),
            "rounds": self.rounds,
            "blur_px": self.blur_px,
            "colour_gain": self.colour_gain,
        }

    def round_iterations(self, iterations: int) -> list[int]:
        """``iterations`` split into :attr:`rounds` near-equal parts (earlier rounds take the remainder); rounds of
        zero iterations are dropped (at least one round remains)."""
        base, extra = divmod(int(iterations), self.rounds)
        parts = [base + (1 if r < extra else 0) for r in range(self.rounds)]
        return [p for p in parts if p > 0] or [0]


def segment_at_poses(
    rgb: np.ndarray, instance_map: np.ndarray, depth_order: np.ndarray, settings: MaskRefinement
) -> np.ndarray:
    """(H, W) int32 instance map (i + 1 = object i, 0 = background) of the objects found in ``rgb`` (H, W, 3) uint8.

    ``instance_map``: the objects rendered at their current poses (i + 1 where object i is visible);
    ``depth_order``: object indices, nearest first; a pixel two refined masks claim goes to the nearer object.
    An object the render does not show gets no pixels."""
    inst = np.asarray(instance_map)
    out = np.zeros(inst.shape, np.int32)
    rendered = inst > 0
    for i in depth_order:
        own = inst == int(i) + 1
        if not own.any():
            continue
        mask = refine_object_mask(rgb, own, settings, background=rendered & ~own)
        out[mask & (out == 0)] = int(i) + 1
    return out
