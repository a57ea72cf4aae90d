"""ORACLE abstraction: a diagnostic / test fixture that uses the GROUND-TRUTH poses. Never the method.

It stands in for the learned abstraction module (``refiner.abstraction``) so that LightDR and the
refinement loop can be tested and their basin measured in isolation: the "observed" abstract image is
the feature-annotated meshes rendered at the ground-truth poses, so it is perfect by construction.
Any result obtained with it is an upper bound for the method, and must be labelled "oracle".
"""

from __future__ import annotations

import numpy as np
import torch

from refiner.abstraction.coords import COORD_LOW, coordinate_features

ORACLE_LOW = COORD_LOW
"""Smallest oracle descriptor value per channel (background renders as 0)."""


def oracle_features(mesh) -> np.ndarray:
    """(V, 3) float32 per-vertex descriptors: the normalised object coordinates of
    :func:`refiner.abstraction.coords.coordinate_features` (object coordinates normalised by the mesh's
    bounding box, mapped to [ORACLE_LOW, 1]) — a fixed, smooth, unique field (here a diagnostic rendered at the
    GT poses). The offset keeps every descriptor away from the background value 0."""
    return coordinate_features(mesh)


def with_oracle_features(meshes) -> list:
    """The meshes annotated with :func:`oracle_features` (new Mesh objects; diagnostic only)."""
    return [m.with_features(oracle_features(m)) for m in meshes]


class OracleAbstraction:
    """GROUND-TRUTH oracle observation (diagnostic / test fixture, never the method).

    ``renderer``: a :class:`refiner.gbuffer.GBufferRenderer`; ``meshes_with_features``: the feature-annotated
    meshes (e.g. :func:`with_oracle_features`), the same ones the refinement renders.
    """

    def __init__(self, renderer, meshes_with_features, device: str | torch.device = "cpu"):
        if any(m.features is None for m in meshes_with_features):
            raise ValueError("OracleAbstraction needs feature-annotated meshes (Mesh.with_features)")
        self.renderer = renderer
        self.meshes = list(meshes_with_features)
        self.device = torch.device(device)

    def observe(self, T_gt, K, *, return_mask: bool = False, return_inst: bool = False):
        """A_obs (D, H, W) float32 torch: the features rendered at the GROUND-TRUTH poses ``T_gt`` (N, 4, 4).

        With ``return_mask`` also the (H, W) bool object mask of that render (what an abstraction's
        segmentation would report), for ``refine_scene(..., obs_mask=...)``; with ``return_inst`` instead the
        (H, W) int64 instance map (``i + 1`` = meshes[i], 0 = background).
        """
        gbuf = self.renderer.render(self.meshes, np.asarray(T_gt, dtype=np.float64), K)
        A = torch.as_tensor(gbuf.feat, device=self.device).permute(2, 0, 1).contiguous()
        if return_inst:
            return A, torch.as_tensor(gbuf.inst.astype(np.int64), device=self.device)
        if return_mask:
            return A, torch.as_tensor(gbuf.inst > 0, device=self.device)
        return A
