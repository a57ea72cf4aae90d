"""The acceptance check ("do no harm"): after refinement, each object keeps its refined pose only where the
observation supports it better than its initial pose; otherwise it goes back to the init.

The evidence is the camera's, independent of the abstraction the optimiser fitted wherever it can be: the loss
the optimiser lowered (the abstract residual) says nothing when the abstraction itself is wrong, so it is not used.
Each pose gets a score (lower is better), the sum of:

- ``depth`` (the frame has a depth image, whether or not the run uses a depth term): the scene rendered at the
  poses; over each object's visible pixels with a depth reading, the mean truncated depth residual
  ``mean(min(|z_R - z_O|, tau)) / tau`` in [0, 1] (:data:`DEPTH_TAU_M`). A pose that slides off the object onto
  the table or the background, or floats in front of it, pays up to 1 per pixel; sensor noise and the odd
  occluder cost little. Without a depth image, ``mask``: 1 - IoU of the object's rendered visible mask with the
  observed mask of its class (the segmentation network's, or the oracle's), where there is a label map.
- ``edge`` (always, from the colour image): minus the mean image gradient magnitude along the object's outline
  rendered alone (grey image, Gaussian blur sigma 1.5 px, Sobel; divided by the frame's 99th percentile): an
  outline on the object's real contour sits on strong edges, one slid or turned off it on weaker ones. It is
  what a depth residual cannot see: a box slid along its own face stays on the observed surface.

An object keeps its refined pose when ``score_refined <= score_init`` (ties keep the refinement); the basis
(``depth+edge``, ``mask+edge``, ``edge`` or ``none`` where no term has enough pixels) is recorded. A refined pose
with no scored pixels of any term the init has (it left the image, or went behind another object) is ``lost``:
the init stays. The rule and
its constants were chosen on real validation frames (``docs/real_images.md``, "The acceptance check").
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DEPTH_TAU_M = 0.02
"""Depth residual (metres) at which a pixel counts as fully disagreeing (the truncation of the depth score)."""
MIN_PIXELS = 20
"""Fewer scored pixels than this (visible and with a depth reading, or in the union of the masks) and the
object has no evidence of that kind."""
EDGE_BLUR_SIGMA_PX = 1.5
EDGE_PERCENTILE = 99.0
BASES = ("depth+edge", "mask+edge", "edge", "lost", "none")


@dataclass
class Acceptance:
    """The check's outcome for the N objects refined jointly (arrays of length N, in the refined order).

    ``accepted``: keeps the refined pose; ``basis``: one of :data:`BASES` (the evidence used);
    ``score_init`` / ``score_refined``: that evidence's score of each pose (lower is better; NaN for ``none``).
    """

    accepted: np.ndarray
    basis: list[str]
    score_init: np.ndarray
    score_refined: np.ndarray


def depth_scores(
    inst: np.ndarray,
    depth_R: np.ndarray,
    depth_O: np.ndarray,
    n: int,
    tau: float = DEPTH_TAU_M,
    min_pixels: int = MIN_PIXELS,
) -> np.ndarray:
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


def edge_strength(rgb: np.ndarray) -> np.ndarray:
    """(H, W) float32 image gradient magnitude of an (H, W, 3) uint8 RGB image: grey, Gaussian blur
    (:data:`EDGE_BLUR_SIGMA_PX`), Sobel, divided by its :data:`EDGE_PERCENTILE` th percentile."""
    import cv2

    grey = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY).astype(np.float32)
    grey = cv2.GaussianBlur(grey, (5, 5), EDGE_BLUR_SIGMA_PX)
    mag = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    return mag / (np.float32(np.percentile(mag, EDGE_PERCENTILE)) + np.float32(1e-6))


def edge_score(alone_inst: np.ndarray, edges: np.ndarray, min_pixels: int = MIN_PIXELS) -> float:
    """Minus the mean of ``edges`` (:func:`edge_strength`) on the outline (mask minus its 3x3 erosion) of the
    object rendered alone (``alone_inst > 0``); NaN for an outline of fewer than ``min_pixels`` pixels."""
    import cv2

    m = (np.asarray(alone_inst) > 0).astype(np.uint8)
    outline = (m - cv2.erode(m, np.ones((3, 3), np.uint8))) > 0
    return float(-edges[outline].mean()) if int(outline.sum()) >= min_pixels else float("nan")


@dataclass
class Scores:
    """The evidence terms of N poses, each (N,) (NaN where absent): ``depth``, ``mask``, ``edge``."""

    depth: np.ndarray
    mask: np.ndarray
    edge: np.ndarray


def pose_scores(render, T: np.ndarray, depth_obs=None, obs_inst=None, edges=None) -> Scores:
    """The :class:`Scores` of the poses T (N, 4, 4). ``render(T (K, 4, 4), which (K,) indices) -> GBuffer`` renders
    objects ``which`` at ``T``; ``depth_obs`` (H, W) metres, ``obs_inst`` (H, W) int, ``edges``
    (:func:`edge_strength`) (H, W): each None where absent."""
    T = np.asarray(T, dtype=np.float64)
    n = len(T)
    nan = np.full(n, np.nan)
    d, m = nan.copy(), nan.copy()
    if depth_obs is not None or obs_inst is not None:
        gbuf = render(T, list(range(n)))
        inst = np.asarray(gbuf.inst)
        if depth_obs is not None:
            d = depth_scores(inst, np.asarray(gbuf.depth), depth_obs, n)
        if obs_inst is not None:
            m = mask_scores(inst, obs_inst, n)
    e = nan.copy() if edges is None else np.array([edge_score(render(T[i : i + 1], [i]).inst, edges) for i in range(n)])
    return Scores(d, m, e)


def decide(init: Scores, refined: Scores) -> Acceptance:
    """Per object: score = depth (else mask) + edge, each term counted where both poses have it; the refined
    pose is kept when its score is not higher; ``lost`` (the init has some term, the refined pose none): the
    init stays; ``none`` (neither pose has any term): kept."""
    n = len(init.depth)
    accepted = np.ones(n, dtype=bool)
    basis, s0, s1 = [], np.full(n, np.nan), np.full(n, np.nan)
    for i in range(n):

        def both(a, b):
            return np.isfinite(a[i]) and np.isfinite(b[i])

        terms = []
        if both(init.depth, refined.depth):
            terms.append(("depth", init.depth[i], refined.depth[i]))
        elif both(init.mask, refined.mask):
            terms.append(("mask", init.mask[i], refined.mask[i]))
        if both(init.edge, refined.edge):
            terms.append(("edge", init.edge[i], refined.edge[i]))
        if not terms:
            lost = any(np.isfinite(a[i]) for a in (init.depth, init.mask, init.edge))
            basis.append("lost" if lost else "none")
            accepted[i] = not lost
            continue
        basis.append("+".join(t[0] for t in terms))
        s0[i], s1[i] = sum(t[1] for t in terms), sum(t[2] for t in terms)
        accepted[i] = bool(s1[i] <= s0[i])
    return Acceptance(accepted, basis, s0, s1)


def check(
    render, T_init: np.ndarray, T_refined: np.ndarray, depth_obs=None, obs_inst=None, rgb=None
) -> tuple[Acceptance, Scores, Scores]:
    """The acceptance check of one frame's jointly refined objects (see the module docstring).

    render: ``(T (K, 4, 4), which (K,) object indices) -> GBuffer`` at the frame's camera; T_init, T_refined
    (N, 4, 4) object-to-camera, metres; depth_obs: (H, W) observed depth in metres (0 = no reading) or None;
    obs_inst: (H, W) int observed instance map (``i + 1`` = object i, as :func:`refiner.refine.refine_scene` takes
    it) or None; rgb: (H, W, 3) uint8 colour image or None. Returns (decision, init scores, refined scores)."""
    edges = None if rgb is None else edge_strength(rgb)
    s0 = pose_scores(render, T_init, depth_obs, obs_inst, edges)
    s1 = pose_scores(render, T_refined, depth_obs, obs_inst, edges)
    return decide(s0, s1), s0, s1
