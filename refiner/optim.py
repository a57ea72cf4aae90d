"""The optimiser step of :func:`refiner.refine.refine_scene`: AdaGrad on per-object parameters θ.

AdaGrad as in the authors' code with the paper's exponential decay: per parameter θ, with δ = B θ
(:func:`optimiser_basis`; B depends on ``RefineConfig.translation_frame`` / ``rotation_unit``),
``g = Bᵀ dL/dδ; cache += g²; step = lr·decay^t · g / (√cache + eps); T ← apply_delta(T, −B·step)``. The state
persists across iterations; δ is re-zeroed after each update (each step linearises around the current pose).
With ``RefineConfig.adagrad_state="block"`` the cache is shared by each object's three translation parameters and
by its three rotation parameters (``cache_t += |g_t|²``), so a step keeps the gradient's direction within a block.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from refiner.lightdr import apply_delta


class AdaGrad:
    """AdaGrad's state for N objects (the per-parameter sum of squared gradients) and its step.

    Args:
        config: a :class:`refiner.refine.RefineConfig` (``lr``, ``lr_decay``, ``eps``, ``translation_frame``,
            ``rotation_unit``).
        radius_m: (N,) object radii in metres (:func:`object_radius`; used with ``rotation_unit="radius"``).
    """

    def __init__(self, config, radius_m: np.ndarray):
        self.config = config
        self.radius_m = np.asarray(radius_m, dtype=np.float64)
        self.cache = np.zeros((len(self.radius_m), 6))
        self.block = config.adagrad_state == "block"

    def step(self, T_cam_obj: np.ndarray, grad: np.ndarray, iteration: int) -> np.ndarray:
        """One update.

        Args:
            T_cam_obj: (N, 4, 4) current poses, object-to-camera, metres.
            grad: (N, 6) LightDR's object-frame dL/dδ (a, b, c, α, β, γ).
            iteration: 0-based iteration (the learning-rate decay's exponent).
        Returns:
            (N, 4, 4) float64 updated poses (rotations re-orthonormalised).
        """
        basis = optimiser_basis(T_cam_obj, self.config, self.radius_m)  # (N, 6, 6): θ -> object-frame δ
        g_opt = np.einsum("nij,ni->nj", basis, grad)  # dL/dθ = Bᵀ dL/dδ
        sq = g_opt * g_opt
        if self.block:  # one accumulator per object for its translation and one for its rotation
            sq = np.repeat(np.stack([sq[:, :3].sum(1), sq[:, 3:].sum(1)], axis=1), 3, axis=1)
        self.cache += sq
        lr_t = self.config.lr * self.config.lr_decay**iteration
        step = lr_t * g_opt / (np.sqrt(self.cache) + self.config.eps)
        return apply_delta(T_cam_obj, -np.einsum("nij,nj->ni", basis, step))


def optimiser_basis(T_cam_obj: np.ndarray, config, radius_m: np.ndarray) -> np.ndarray:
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


@runtime_checkable
class HasRadius(Protocol):
    """A shape that states its radius (metres) instead of carrying vertices (the tests' analytic shapes)."""

    radius: float


def object_radius(mesh) -> float:
    """Largest distance of the mesh's vertices from its origin (metres); objects without ``vertices`` (test
    shapes) give their ``radius`` attribute."""
    if getattr(mesh, "vertices", None) is not None:
        return float(np.linalg.norm(np.asarray(mesh.vertices, dtype=np.float64), axis=1).max())
    if isinstance(mesh, HasRadius):
        return float(mesh.radius)
    raise ValueError(f"cannot tell the radius of {type(mesh).__name__} (no vertices, no radius)")
