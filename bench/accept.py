"""The acceptance check ("do no harm"): after refinement, each object keeps its refined pose only where the
observation supports it better than its initial pose; otherwise it goes back to the init.

The evidence is independent of the abstraction the optimiser fitted wherever it can be: the loss the optimiser
lowered (the abstract residual) says nothing when the abstraction itself is wrong, so it is not used.

- ``depth`` (the frame has a depth image, whether or not the run uses a depth term): the scene rendered at the
  poses, each object's visible pixels with a depth reading; the score is the mean truncated depth residual
  ``mean(min(|z_R - z_O|, tau)) / tau`` in [0, 1] (:data:`DEPTH_TAU_M`), lower is better. A pose that slides off
  the object onto the table or the background, or floats in front of it, pays up to 1 per pixel; sensor noise
  and the odd occluder (a hand, an unmodelled object) cost little.
- ``mask`` (no depth image, an observed label map): 1 - IoU of the object's rendered visible mask with the
  observed mask of its class (the segmentation network's, or the oracle's), lower is better.
- no evidence (no depth and no label map, or too few pixels): the refined pose is kept (nothing says no).

An object keeps its refined pose when ``score_refined <= score_init`` (ties keep the refinement: the optimiser
moved it for a reason the check cannot see). The rule was chosen on real validation frames
(``docs/real_images.md``, "The acceptance check").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEPTH_TAU_M = 0.02
"""Depth residual (metres) at which a pixel counts as fully disagreeing (the truncation of the depth score)."""
MIN_PIXELS = 20
"""Fewer scored pixels than this (visible and with a depth reading, or in the union of the masks) and the
object has no evidence of that kind."""
BASES = ("depth", "mask", "none")


@dataclass
class Acceptance:
    """The check's outcome for the N objects refined jointly (arrays of length N, in the refined order).

    ``accepted``: keeps the refined pose; ``basis``: ``depth`` | ``mask`` | ``none`` (the evidence used);
    ``score_init`` / ``score_refined``: that evidence's score of each pose (lower is better; NaN for ``none``).
    """

    accepted: np.ndarray
    basis: list[str]
    score_init: np.ndarray
    score_refined: np.ndarray


def depth_scores(inst: np.ndarray, depth_R: np.ndarray, depth_O: np.ndarray, n: int,
                 tau: float = DEPTH_TAU_M, min_pixels: int = MIN_PIXELS) -> np.ndarray:
    """(N,) mean truncated depth residual / ``tau`` over each object's rendered pixels with a depth reading.

    inst (H, W) int, ``i + 1`` = object i (the scene render); depth_R (H, W) rendered depth, depth_O (H, W)
    observed depth, metres (0 = no reading). NaN for an object with fewer than ``min_pixels`` such pixels."""
    valid = np.asarray(depth_O) > 0
    r = np.minimum(np.abs(np.asarray(depth_R, np.float64) - np.asarray(depth_O, np.float64)), tau) / tau
    out = np.full(n, np.nan)
    for i in range(n):
        m = (inst == i + 1) & valid
        if int(m.sum()) >= min_pixels:
            out[i] = float(r[m].mean())
    return out


def mask_scores(inst: np.ndarray, obs_inst: np.ndarray, n: int, min_pixels: int = MIN_PIXELS) -> np.ndarray:
    """(N,) 1 - IoU of each object's rendered visible mask (``inst == i + 1``) with the observed one
    (``obs_inst == i + 1``); NaN where their union has fewer than ``min_pixels`` pixels."""
    out = np.full(n, np.nan)
    for i in range(n):
        a, b = inst == i + 1, np.asarray(obs_inst) == i + 1
        union = int((a | b).sum())
        if union >= min_pixels:
            out[i] = 1.0 - int((a & b).sum()) / union
    return out


def scene_scores(render, T: np.ndarray, depth_obs, obs_inst) -> tuple[np.ndarray, np.ndarray]:
    """(depth scores, mask scores), each (N,), of the poses T (N, 4, 4); ``render(T) -> GBuffer`` renders the
    scene; ``depth_obs`` (H, W) metres or None, ``obs_inst`` (H, W) int or None (all-NaN where absent)."""
    n = len(T)
    gbuf = render(T)
    inst = np.asarray(gbuf.inst)
    d = np.full(n, np.nan) if depth_obs is None else depth_scores(inst, np.asarray(gbuf.depth), depth_obs, n)
    m = np.full(n, np.nan) if obs_inst is None else mask_scores(inst, obs_inst, n)
    return d, m


def decide(depth_init, depth_ref, mask_init, mask_ref) -> Acceptance:
    """Per object: depth evidence where both poses have it, else mask evidence, else keep the refinement."""
    n = len(depth_init)
    accepted = np.ones(n, dtype=bool)
    basis, s0, s1 = [], np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):
        if np.isfinite(depth_init[i]) and np.isfinite(depth_ref[i]):
            basis.append("depth")
            s0[i], s1[i] = depth_init[i], depth_ref[i]
        elif np.isfinite(mask_init[i]) and np.isfinite(mask_ref[i]):
            basis.append("mask")
            s0[i], s1[i] = mask_init[i], mask_ref[i]
        else:
            basis.append("none")
            continue
        accepted[i] = bool(s1[i] <= s0[i])
    return Acceptance(accepted, basis, s0, s1)


def check(render, T_init: np.ndarray, T_refined: np.ndarray, depth_obs=None, obs_inst=None) -> Acceptance:
    """The acceptance check of one frame's jointly refined objects (see the module docstring).

    render: ``T (N, 4, 4) -> GBuffer`` of the N objects' scene at the frame's camera; T_init, T_refined (N, 4, 4)
    object-to-camera, metres; depth_obs: (H, W) observed depth in metres (0 = no reading) or None; obs_inst:
    (H, W) int observed instance map (``i + 1`` = object i, as :func:`refiner.refine.refine_scene` takes it) or
    None."""
    d0, m0 = scene_scores(render, np.asarray(T_init), depth_obs, obs_inst)
    d1, m1 = scene_scores(render, np.asarray(T_refined), depth_obs, obs_inst)
    return decide(d0, d1, m0, m1)
