"""Hand-built G-buffers for the LightDR / refinement tests: exact ray casting of spheres and rectangles.

Not a renderer of the project (that is ``refiner.gbuffer``): a numpy reference with analytic geometry so
the gradient maths can be checked without OpenGL.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from refiner.gbuffer import GBuffer


@dataclass(frozen=True)
class Shape:
    """``kind`` 'sphere' (``size`` = radius, centred at the object origin) or 'rect' (``size`` = (hx, hy)
    half extents in the object plane z = 0); ``features(X_obj (..., 3)) -> (..., D)``."""

    kind: str
    size: float | tuple[float, float]
    features: Callable[[np.ndarray], np.ndarray]

    @property
    def radius(self) -> float:
        """Largest distance of the shape's surface from its origin, metres (``refine.object_radius``)."""
        return float(self.size) if self.kind == "sphere" else float(np.hypot(*self.size))


def raycast(shapes: list[Shape], T_cam_obj: np.ndarray, K: np.ndarray, width: int, height: int) -> GBuffer:
    """Exact G-buffer of ``shapes`` at poses ``T_cam_obj`` (N, 4, 4): one ray through each pixel centre."""
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # ray, z = 1
    best = np.full((height, width), np.inf)
    inst = np.zeros((height, width), np.int32)
    xyz = np.zeros((height, width, 3))
    feat = None
    for i, shape in enumerate(shapes):
        R, t = T_cam_obj[i][:3, :3], T_cam_obj[i][:3, 3]
        if shape.kind == "sphere":
            dc, dd = d @ t, (d * d).sum(-1)
            disc = dc**2 - dd * (t @ t - shape.size**2)
            hit = disc >= 0
            s = np.where(hit, (dc - np.sqrt(np.maximum(disc, 0.0))) / dd, np.inf)
        else:
            n = R[:, 2]
            s = (n @ t) / (d @ n)
            X = (s[..., None] * d - t) @ R
            hit = (np.abs(X[..., 0]) < shape.size[0]) & (np.abs(X[..., 1]) < shape.size[1]) & (s > 0)
            s = np.where(hit, s, np.inf)
        X = (np.where(hit, s, 0.0)[..., None] * d - t) @ R
        closer = hit & (s < best)
        best[closer] = s[closer]
        inst[closer] = i + 1
        xyz[closer] = X[closer]
        f = shape.features(X)
        if feat is None:
            feat = np.zeros((height, width, f.shape[-1]))
        feat[closer] = f[closer]
    depth = np.where(inst > 0, best, 0.0)
    return GBuffer(
        inst=inst, depth=depth.astype(np.float32), xyz_obj=xyz.astype(np.float32), feat=feat.astype(np.float32)
    )


class RaycastRenderer:
    """``render(meshes, T, K)`` interface of ``GBufferRenderer`` over :func:`raycast` (``meshes`` = shapes)."""

    def __init__(self, width: int, height: int):
        self.width, self.height = width, height

    def render(self, meshes, T_cam_obj, K) -> GBuffer:
        return raycast(meshes, np.asarray(T_cam_obj), np.asarray(K), self.width, self.height)


def two_spheres(K: np.ndarray):
    """Two feature-textured spheres (4 and 5 cm) at 0.6-0.7 m, raycast at 160x120 with intrinsics ``K``, and an
    init 3-4 mm / 3-4° off: ``(renderer, shapes, T_gt (2,4,4), T0 (2,4,4), A_obs (3,120,160) torch)``."""
    import torch

    from refiner.geometry import axis_angle_to_rot, make_T
    from refiner.lightdr import apply_delta

    r1, r2 = 0.04, 0.05
    shapes = [
        Shape("sphere", r1, lambda X: 0.6 + 0.4 * X / r1),
        Shape("sphere", r2, lambda X: 0.6 + 0.4 * np.stack([X[..., 1], X[..., 0], X[..., 2]], -1) / r2),
    ]
    T_gt = np.stack(
        [
            make_T(axis_angle_to_rot([0, 1, 0], 0.3), [-0.01, 0, 0.6]),
            make_T(axis_angle_to_rot([1, 0, 0], 0.5), [0.05, 0.01, 0.7]),
        ]
    )
    T0 = apply_delta(
        T_gt, np.array([[0.004, -0.003, 0.003, 0.05, -0.04, 0.06], [-0.003, 0.004, -0.004, -0.05, 0.05, 0.04]])
    )
    renderer = RaycastRenderer(160, 120)
    A_obs = torch.from_numpy(renderer.render(shapes, T_gt, K).feat).permute(2, 0, 1).contiguous()
    return renderer, shapes, T_gt, T0, A_obs


def ycb_oracle_scene(models_root, seed: int, positions):
    """Mustard bottle, tomato soup can and cracker box (the real YCB meshes with oracle features) at the camera-frame
    ``positions`` (3 x 3, metres) with rotations drawn from ``seed``, for a 320x240 G-buffer renderer (the test is
    skipped where headless GL is missing): ``(renderer, meshes, Kc (3,3), T_gt (3,4,4), OracleAbstraction)``."""
    import pytest

    from refiner.geometry import make_T, random_rotation
    from refiner.gl import GLUnavailableError
    from refiner.mesh import load_mesh
    from refiner.oracle import OracleAbstraction, with_oracle_features

    try:
        from refiner.gbuffer import GBufferRenderer

        renderer = GBufferRenderer(320, 240)
    except GLUnavailableError as err:  # pragma: no cover - depends on the machine
        pytest.skip(f"no headless GL: {err}")
    names = ["006_mustard_bottle", "005_tomato_soup_can", "003_cracker_box"]
    meshes = with_oracle_features([load_mesh(models_root / n / "textured.obj") for n in names])
    Kc = np.array([[533.0, 0, 159.5], [0, 533.0, 119.5], [0, 0, 1]])
    rng = np.random.default_rng(seed)
    T_gt = np.stack([make_T(random_rotation(rng), p) for p in positions])
    return renderer, meshes, Kc, T_gt, OracleAbstraction(renderer, meshes)
