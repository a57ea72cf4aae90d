"""Real-synthetic training pairs (paper Sec. III-A).

For a pose-annotated frame A (any dataset object with ``frame(i)`` -> ``Frame`` with ``color()``,
``depth_m()``, ``label()``, ``K``, ``objects``), render a synthetic frame B of the same objects with
:func:`refiner.render.render_rgb`: per object, with probability 0.5 A's orientation, else a uniformly random
one; translation always random (object origin projected uniformly inside the image, depth uniform in
``depth_range_m``); random lighting and background. Correspondences from poses + depth (B's depth test).
Each pair is a pure function of (seed, index).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from refiner.abstraction.correspondence import backproject, find_correspondences, labels_to_instances
from refiner.abstraction.training import TrainingPair
from refiner.geometry import random_rotation, scale_intrinsics
from refiner.training_defaults import ANTIALIAS_PROB, NUM_MATCHES


@dataclass(frozen=True)
class PairConfig:
    width: int = 320
    height: int = 240
    same_orientation_prob: float = 0.5
    depth_range_m: tuple[float, float] = (0.5, 1.3)
    border_frac: float = 0.1  # object origins land at least this fraction away from the image edge
    num_matches: int = NUM_MATCHES  # pixels sampled in A's masks (matches are those visible in B)
    depth_tolerance_m: float = 0.01
    antialias_prob: float = ANTIALIAS_PROB  # B is rendered with 4x MSAA with this probability (off: ~3.5x faster)


def random_background(rng: np.random.Generator, width: int, height: int) -> np.ndarray:
    """(H, W, 3) uint8 clutter: a few octaves of upsampled random colour noise."""
    img = np.zeros((height, width, 3), np.float32)
    amplitude = 1.0
    for cells in (2, 5, 13, 31):
        coarse = rng.uniform(0, 1, (cells, max(2, cells * width // height), 3)).astype(np.float32)
        img += amplitude * cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
        amplitude *= 0.5
    img /= 1.875
    saturation = rng.uniform(0.2, 1.0)
    img = saturation * img + (1 - saturation) * img.mean(axis=2, keepdims=True)
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def _vec3(v) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v)
    return x, y, z


def random_light(rng: np.random.Generator):
    """(LightSpec, ambient RGB) for :func:`refiner.render.render_rgb`: a directional light from the camera's
    half space and a point light near the camera, random colours and intensities."""
    from refiner.render import LightSpec

    d = rng.normal(size=3)
    d[2] = abs(d[2]) + 0.3  # light travels away from the camera, into the scene
    spec = LightSpec(
        directional_intensity=float(rng.uniform(1.0, 5.0)),
        directional_direction=_vec3(d / np.linalg.norm(d)),
        directional_color=_vec3(rng.uniform(0.8, 1.0, 3)),
        point_intensity=float(rng.uniform(0.0, 2.0)),
        point_position_m=_vec3(rng.uniform(-0.5, 0.5, 3) * np.array([1, 1, 0.4])),
        point_color=_vec3(rng.uniform(0.8, 1.0, 3)),
    )
    ambient = tuple(float(x) for x in np.full(3, rng.uniform(0.1, 0.5)) * rng.uniform(0.9, 1.0, 3))
    return spec, ambient


def random_translations(rng: np.random.Generator, n: int, K: np.ndarray, config: PairConfig) -> np.ndarray:
    """(n, 3) camera-frame origins: pixel uniform inside the image border, depth uniform in the range."""
    b = config.border_frac
    u = rng.uniform(b * config.width, (1 - b) * config.width, n)
    v = rng.uniform(b * config.height, (1 - b) * config.height, n)
    z = rng.uniform(*config.depth_range_m, n)
    return backproject(np.stack([u, v], 1), z, K)


class PairSampler:
    """``sampler(index) -> TrainingPair`` over the given frame indices of ``dataset``.

    ``mesh_for(class_id) -> Mesh`` gives the textured mesh used to render B (see :func:`dataset_meshes`).
    """

    def __init__(
        self,
        dataset,
        mesh_for: Callable[[int], object],
        frame_indices: list[int],
        seed: int = 0,
        config: PairConfig = PairConfig(),
        render=None,
    ):
        if not frame_indices:
            raise ValueError("PairSampler needs at least one frame")
        self.dataset = dataset
        self.mesh_for = mesh_for
        self.frame_indices = list(frame_indices)
        self.seed = seed
        self.config = config
        if render is None:
            from refiner.render import render_rgb as render
        self.render = render

    def _frame_a(self, frame):
        c = self.config
        rgb, depth, label = frame.color(), frame.depth_m(), frame.label()
        h, w = label.shape
        K = np.asarray(frame.K, np.float64)
        if (w, h) != (c.width, c.height):
            rgb = cv2.resize(rgb, (c.width, c.height), interpolation=cv2.INTER_AREA)
            depth = cv2.resize(depth, (c.width, c.height), interpolation=cv2.INTER_NEAREST)
            label = cv2.resize(label, (c.width, c.height), interpolation=cv2.INTER_NEAREST)
            K = scale_intrinsics(K, c.width / w, c.height / h)
        return rgb, depth, label, K

    def __call__(self, index: int) -> TrainingPair:
        c = self.config
        rng = np.random.default_rng([self.seed, index])
        frame = self.dataset.frame(self.frame_indices[int(rng.integers(len(self.frame_indices)))])
        rgb_a, depth_a, label_a, K = self._frame_a(frame)
        class_ids = [o.class_id for o in frame.objects]
        T_a = np.stack([o.T_cam_obj for o in frame.objects]).astype(np.float64)
        n = len(class_ids)
        T_b = np.tile(np.eye(4), (n, 1, 1))
        same = rng.uniform(size=n) < c.same_orientation_prob
        for i in range(n):
            T_b[i, :3, :3] = T_a[i, :3, :3] if same[i] else random_rotation(rng)
        T_b[:, :3, 3] = random_translations(rng, n, K, c)
        meshes = [self.mesh_for(cid) for cid in class_ids]
        light, ambient = random_light(rng)
        background = random_background(rng, c.width, c.height)
        antialias = bool(rng.uniform() < c.antialias_prob)
        out = self.render(
            meshes, T_b, K, c.width, c.height, light=light, ambient=ambient, background=background, antialias=antialias
        )
        inst_a = labels_to_instances(label_a, class_ids)
        corr = find_correspondences(
            inst_a,
            T_a,
            K,
            out.inst,
            T_b,
            K,
            rng,
            c.num_matches,
            depth_a=depth_a,
            depth_b=out.depth,
            depth_tolerance=c.depth_tolerance_m,
        )
        lut = np.array([0] + class_ids, np.int64)
        label_b = lut[out.inst]
        return TrainingPair(rgb_a, label_a.astype(np.int64), out.color, label_b, corr.uv_a, corr.uv_b)


def dataset_meshes(dataset) -> Callable[[int], object]:
    """``mesh_for(class_id)`` for a YCB-Video-layout dataset: ``textured.obj`` with its own texture, else the
    texture a synthetic dataset generated in ``<root>/models/<name>/texture_map.png``; cached."""
    from refiner.mesh import load_mesh

    cache: dict[int, object] = {}

    def mesh_for(class_id: int):
        if class_id not in cache:
            name = dataset.class_names[class_id - 1]
            generated = Path(dataset.root) / "models" / name / "texture_map.png"
            mesh = load_mesh(dataset.mesh_path(class_id))
            if mesh.texture is None and generated.is_file() and mesh.uv is not None:
                mesh = mesh.with_texture(generated)
            cache[class_id] = mesh
        return cache[class_id]

    return mesh_for
