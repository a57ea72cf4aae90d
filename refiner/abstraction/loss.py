"""Training loss of the descriptor network (paper Sec. III-B).

L = L+ + L- (pixel-wise contrastive, hard-negative normalised) + sum over both frames of the segmentation
cross-entropy and the background term lambda * mean ||f||^2 over background pixels.
Pixels are given as integer (x, y) coordinates (OpenCV convention), shape (M, 2).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import cast

import torch
import torch.nn.functional as F

from refiner.training_defaults import BACKGROUND_WEIGHT as DEFAULT_BACKGROUND_WEIGHT
from refiner.training_defaults import BOUNDARY_PX, BOUNDARY_WEIGHT, DEFAULT_NON_MATCH_SCOPE, NON_MATCH_SCOPES
from refiner.training_defaults import MARGIN as DEFAULT_MARGIN
from refiner.training_defaults import NON_MATCHES_PER_MATCH as DEFAULT_NON_MATCHES_PER_MATCH


@dataclass(frozen=True)
class LossConfig:
    margin: float = DEFAULT_MARGIN
    background_weight: float = DEFAULT_BACKGROUND_WEIGHT
    non_matches_per_match: int = DEFAULT_NON_MATCHES_PER_MATCH
    non_match_min_distance_px: float = 3.0  # a non-match closer than this to the true match is dropped
    non_match_scope: str = DEFAULT_NON_MATCH_SCOPE  # "scene": anywhere on B's objects; "object": its own object

    def __post_init__(self):
        if self.non_match_scope not in NON_MATCH_SCOPES:
            raise ValueError(f"non_match_scope must be one of {NON_MATCH_SCOPES}, got {self.non_match_scope!r}")


def gather_descriptors(desc: torch.Tensor, uv: torch.Tensor) -> torch.Tensor:
    """desc (D, H, W), uv (M, 2) long (x, y) -> (M, D)."""
    return desc[:, uv[:, 1], uv[:, 0]].T


def match_loss(desc_a: torch.Tensor, desc_b: torch.Tensor, uv_a: torch.Tensor, uv_b: torch.Tensor) -> torch.Tensor:
    """L+ = mean over matches of ||f_A(u_A) - f_B(u_B)||^2 (0 when there are no matches)."""
    if uv_a.shape[0] == 0:
        return desc_a.sum() * 0.0
    diff = gather_descriptors(desc_a, uv_a) - gather_descriptors(desc_b, uv_b)
    return (diff * diff).sum(dim=1).mean()


def non_match_loss(
    desc_a: torch.Tensor, desc_b: torch.Tensor, uv_a: torch.Tensor, uv_b: torch.Tensor, margin: float = DEFAULT_MARGIN
) -> tuple[torch.Tensor, int]:
    """L- = sum max(0, M - ||f_A - f_B||)^2 / H-, H- = number of hard negatives (hinge > 0).

    Returns (loss, H-); the loss is 0 when no negative violates the margin.
    """
    if uv_a.shape[0] == 0:
        return desc_a.sum() * 0.0, 0
    diff = gather_descriptors(desc_a, uv_a) - gather_descriptors(desc_b, uv_b)
    # sqrt with a floor: the gradient of ||x|| at x = 0 is undefined.
    dist = torch.sqrt((diff * diff).sum(dim=1).clamp_min(1e-12))
    hinge = (margin - dist).clamp_min(0.0)
    n_hard = int((hinge > 0).sum())
    if n_hard == 0:
        return desc_a.sum() * 0.0, 0
    return (hinge * hinge).sum() / n_hard, n_hard


def background_loss(
    desc: torch.Tensor, background: torch.Tensor, weight: float = DEFAULT_BACKGROUND_WEIGHT
) -> torch.Tensor:
    """lambda * mean over background pixels of ||f(u)||^2. desc (D, H, W), background (H, W) bool."""
    if not bool(background.any()):
        return desc.sum() * 0.0
    sq = (desc * desc).sum(dim=0)
    return weight * sq[background].mean()


def sample_non_matches(
    uv_a: torch.Tensor,
    uv_b_true: torch.Tensor,
    mask_b: torch.Tensor,
    per_match: int,
    generator: torch.Generator,
    min_distance_px: float = 3.0,
    label_b: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """For each match, ``per_match`` random pixels of B's object mask (H, W) bool as non-matches.

    With ``label_b`` (H, W) long class ids, a match's candidates are drawn only from the pixels of its own
    object (the label at its ``uv_b_true``) inside ``mask_b`` (scope "object"). Candidates within
    ``min_distance_px`` of the true correspondence are dropped. Returns (uv_a (N, 2), uv_b (N, 2)) long.
    """
    m = uv_a.shape[0]
    empty = torch.zeros((0, 2), dtype=torch.long)
    if m == 0 or per_match <= 0:
        return empty, empty.clone()
    if label_b is None:
        groups = [(torch.arange(m), mask_b)]
    else:
        own = label_b[uv_b_true[:, 1], uv_b_true[:, 0]]
        groups = [(torch.nonzero(own == c).flatten(), mask_b & (label_b == c)) for c in torch.unique(own).tolist()]
    out_a, out_b = [], []
    for rows, mask in groups:
        ys, xs = torch.nonzero(mask, as_tuple=True)
        if ys.numel() == 0 or rows.numel() == 0:
            continue
        pick = torch.randint(0, ys.numel(), (rows.numel() * per_match,), generator=generator)
        cand_b = torch.stack([xs[pick], ys[pick]], dim=1)
        src = rows.repeat_interleave(per_match)
        keep = (cand_b - uv_b_true[src]).float().norm(dim=1) >= min_distance_px
        out_a.append(uv_a[src[keep]])
        out_b.append(cand_b[keep])
    if not out_a:
        return empty, empty.clone()
    return torch.cat(out_a), torch.cat(out_b)


def descriptor_training_loss(
    out_a: tuple[torch.Tensor, torch.Tensor],
    out_b: tuple[torch.Tensor, torch.Tensor],
    label_a: torch.Tensor,
    label_b: torch.Tensor,
    uv_a: torch.Tensor,
    uv_b: torch.Tensor,
    generator: torch.Generator,
    config: LossConfig = LossConfig(),
) -> dict[str, torch.Tensor]:
    """Full loss of one pair. out_* = (desc (1, D, H, W), seg (1, C, H, W)) network outputs;
    label_* (H, W) long class ids (0 = background); uv_a, uv_b (M, 2) long matched pixels.

    Returns a dict with 'total' (differentiable) and float-valued terms 'match', 'non_match', 'hard_negatives',
    'background', 'segmentation'.
    """
    desc_a, seg_a = out_a[0][0].float(), out_a[1].float()
    desc_b, seg_b = out_b[0][0].float(), out_b[1].float()
    l_pos = match_loss(desc_a, desc_b, uv_a, uv_b)
    nm_a, nm_b = sample_non_matches(
        uv_a,
        uv_b,
        label_b > 0,
        config.non_matches_per_match,
        generator,
        config.non_match_min_distance_px,
        label_b=label_b if config.non_match_scope == "object" else None,
    )
    l_neg, n_hard = non_match_loss(desc_a, desc_b, nm_a, nm_b, config.margin)
    l_bg = background_loss(desc_a, label_a == 0, config.background_weight) + background_loss(
        desc_b, label_b == 0, config.background_weight
    )
    l_seg = F.cross_entropy(seg_a, label_a[None]) + F.cross_entropy(seg_b, label_b[None])
    total = l_pos + l_neg + l_bg + l_seg
    return {
        "total": total,
        "match": l_pos.detach(),
        "non_match": l_neg.detach(),
        "hard_negatives": torch.tensor(float(n_hard)),
        "background": l_bg.detach(),
        "segmentation": l_seg.detach(),
    }


DEFAULT_COORD_BETA = 0.02  # smooth-L1 switch point, in coordinate-feature units (features span 0.2-1.0)
DEFAULT_COORD_WEIGHT = 10.0  # weight of the regression term (an L1 of 0.1 then weighs as much as a CE of 1)


def coordinate_training_loss(
    desc: torch.Tensor,
    seg: torch.Tensor,
    target: torch.Tensor,
    valid: torch.Tensor,
    label: torch.Tensor,
    background_weight: float = DEFAULT_BACKGROUND_WEIGHT,
    beta: float = DEFAULT_COORD_BETA,
    weight: float = DEFAULT_COORD_WEIGHT,
) -> dict[str, torch.Tensor]:
    """Loss of the supervised ``coords`` objective on a batch.

    desc (B, 3, H, W), seg (B, C, H, W) logits (network outputs); target (B, 3, H, W) coordinate features,
    valid (B, H, W) bool (object pixels with a target), label (B, H, W) long class ids (0 = background).
    ``weight`` x smooth-L1 regression on valid pixels + background term + segmentation cross-entropy. Returns 'total'
    (differentiable) and the detached terms 'coords', 'background', 'segmentation'.
    """
    desc, seg = desc.float(), seg.float()
    mask = valid[:, None].expand_as(desc)
    if bool(valid.any()):
        l_coord = weight * F.smooth_l1_loss(desc[mask], target[mask], beta=beta, reduction="mean")
    else:
        l_coord = desc.sum() * 0.0
    l_bg = cast(
        torch.Tensor, sum(background_loss(desc[i], label[i] == 0, background_weight) for i in range(desc.shape[0]))
    )
    l_bg = l_bg / desc.shape[0]
    l_seg = F.cross_entropy(seg, label)
    total = l_coord + l_bg + l_seg
    return {"total": total, "coords": l_coord.detach(), "background": l_bg.detach(), "segmentation": l_seg.detach()}


DEFAULT_BOUNDARY_WEIGHT = (
    BOUNDARY_WEIGHT  # defaults of the segmentation objective (one home: refiner.training_defaults)
)
DEFAULT_BOUNDARY_PX = BOUNDARY_PX


def boundary_band(label: torch.Tensor, radius_px: int = DEFAULT_BOUNDARY_PX) -> torch.Tensor:
    """(B, H, W) bool: pixels within ``radius_px`` (square window) of a change of the class label ``label``
    (B, H, W) long, i.e. the band around every object boundary (object-background and object-object)."""
    x = label[:, None].float()
    k = 2 * radius_px + 1
    hi = F.max_pool2d(x, k, 1, radius_px)
    lo = -F.max_pool2d(-x, k, 1, radius_px)
    return (hi != lo)[:, 0]


def segmentation_training_loss(
    seg: torch.Tensor,
    label: torch.Tensor,
    boundary_weight: float = DEFAULT_BOUNDARY_WEIGHT,
    boundary_px: int = DEFAULT_BOUNDARY_PX,
) -> dict[str, torch.Tensor]:
    """Loss of the ``segmentation`` objective: boundary-weighted cross-entropy of the logits ``seg`` (B, C, H, W)
    against ``label`` (B, H, W) long class ids (0 = background). A pixel in the :func:`boundary_band` weighs
    ``1 + boundary_weight``, any other pixel 1 (weighted mean). Returns 'total' (differentiable) and the detached
    'segmentation' (plain mean cross-entropy) and 'boundary' (mean cross-entropy inside the band)."""
    ce = F.cross_entropy(seg.float(), label, reduction="none")
    band = boundary_band(label, boundary_px)
    w = 1.0 + boundary_weight * band.to(ce.dtype)
    total = (w * ce).sum() / w.sum()
    in_band = ce[band].mean() if bool(band.any()) else ce.sum() * 0.0
    return {"total": total, "segmentation": ce.mean().detach(), "boundary": in_band.detach()}
