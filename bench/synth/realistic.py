"""The ``realistic`` appearance of the synthetic generator: frames that look like YCB-Video's.

What differs from the ``procedural`` appearance (the embedded synth-mini's):

- **Real object textures** on all 21 objects: the models folder's own ``texture_map.png`` where it has one, else
  the YCB google_16k map of the same object from the textures folder (same UV layout;
  :func:`bench.datasets.ycbv.texture_map_path`).
- **YCB-Video-like context**: the objects stand on a desk (dark laminate, a keyboard, papers, cables, a mug-sized
  clutter of untextured boxes and cylinders), or on a white board lying on a carpet, or on a procedural table;
  a carpet floor lies below and around; untextured *distractors* (boxes, cylinders, flat sheets and cables with
  random prints) stand among and behind the objects, so printed surfaces that are not one of the 21 objects are
  background (label 0), as the real label maps say.
- **The camera model** of :func:`camera_response`, whose ranges are set so that the statistics of
  :mod:`bench.synth.image_stats` over generated frames fall inside those of real YCB-Video training frames
  (contrast, clipped highlights, warm white balance, sensor noise, edge sharpness): the figures are in
  ``docs/data.md``.
- **Depth like a structured-light sensor** (:func:`sensor_depth`): holes along depth edges and in random blobs,
  noise growing with the squared distance.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from bench.datasets.ycbv import texture_map_path
from bench.errors import InputError
from data_manifests import class_names

from . import layout, noise, textures

APPEARANCES = ("procedural", "realistic")
"""The generator's appearances: ``procedural`` (random prints on the 16 objects without a texture map; the
embedded synth-mini) and ``realistic`` (this module)."""

CAMERA_DISTANCE_M = (0.5, 1.2)
"""Camera distance to the scene centre (metres): YCB-Video's objects are 0.53-1.14 m from the camera."""
CAMERA_ELEVATION_DEG = (30.0, 75.0)
OBJECTS = (3, 7)
"""Objects per scene (YCB-Video frames show 3-9)."""
DISTRACTORS = (3, 9)
LAYOUT_RADIUS_M = (0.14, 0.24)
"""Radius of the disc the objects stand in: smaller than the procedural scenes' 0.22 m at times, so objects
occlude each other."""


def default_textures_root() -> Path:
    """The YCB texture maps, :func:`bench.paths.textures_dir` (``$ARC6D_TEXTURES``, else
    ``<shared>/ycbv_public/elpis-lab_YCB_Dataset/ycb``)."""
    from bench.paths import textures_dir

    return textures_dir()


_REAL_MESHES: dict[tuple[Path, str], object] = {}


def real_textured_mesh(models_root: Path, textures_root: Path, class_name: str):
    """The render mesh of ``class_name`` with its real texture (cached per process)."""
    from refiner.mesh import load_mesh

    key = (Path(models_root), class_name)
    if key not in _REAL_MESHES:
        path = texture_map_path(models_root, textures_root, class_name)
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError(path, "texture map is not a readable image", "textures_root")
        mesh = load_mesh(Path(models_root) / class_name / "textured.obj")
        _REAL_MESHES[key] = (
            mesh
            if mesh.texture is not None and path.parent.parent == Path(models_root)
            else mesh.with_texture(np.ascontiguousarray(image[..., ::-1]))
        )
    return _REAL_MESHES[key]


# --- context meshes -------------------------------------------------------------------------------------------


def _quad(name: str, half_x: float, half_y: float, texture: np.ndarray, z: float = 0.0, repeat: float = 1.0):
    from refiner.mesh import Mesh

    v = np.array([[-half_x, -half_y, z], [half_x, -half_y, z], [half_x, half_y, z], [-half_x, half_y, z]], np.float32)
    uv = np.array([[0, 0], [repeat, 0], [repeat, repeat], [0, repeat]], np.float32)
    return Mesh(name, v, np.array([[0, 1, 2], [0, 2, 3]], np.int32), uv=np.mod(uv, 1.0001), texture=texture)


def box_mesh(name: str, size_m, texture: np.ndarray):
    """An axis-aligned box of ``size_m`` (x, y, z) metres standing on z = 0, every face showing the whole texture."""
    from refiner.mesh import Mesh

    sx, sy, sz = (float(s) / 2 for s in size_m)
    corners = {  # face: four corners counter-clockwise seen from outside
        "+z": [(-sx, -sy, 1), (sx, -sy, 1), (sx, sy, 1), (-sx, sy, 1)],
        "-z": [(-sx, sy, 0), (sx, sy, 0), (sx, -sy, 0), (-sx, -sy, 0)],
        "+x": [(sx, -sy, 0), (sx, sy, 0), (sx, sy, 1), (sx, -sy, 1)],
        "-x": [(-sx, sy, 0), (-sx, -sy, 0), (-sx, -sy, 1), (-sx, sy, 1)],
        "+y": [(sx, sy, 0), (-sx, sy, 0), (-sx, sy, 1), (sx, sy, 1)],
        "-y": [(-sx, -sy, 0), (sx, -sy, 0), (sx, -sy, 1), (-sx, -sy, 1)],
    }
    vertices, faces, uv = [], [], []
    for quad in corners.values():
        base = len(vertices)
        vertices += [(x, y, z * 2 * sz) for x, y, z in quad]
        uv += [(0, 0), (1, 0), (1, 1), (0, 1)]
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return Mesh(
        name, np.array(vertices, np.float32), np.array(faces, np.int32), uv=np.array(uv, np.float32), texture=texture
    )


def cylinder_mesh(name: str, radius_m: float, height_m: float, texture: np.ndarray, segments: int = 24):
    """A cylinder of ``radius_m`` and ``height_m`` standing on z = 0 (side wrapped by the texture, flat caps)."""
    from refiner.mesh import Mesh

    angles = np.linspace(0, 2 * np.pi, segments + 1)
    vertices, uv, faces = [], [], []
    for k, a in enumerate(angles):  # side: two rings with a seam column
        for z in (0.0, height_m):
            vertices.append((radius_m * np.cos(a), radius_m * np.sin(a), z))
            uv.append((k / segments, z / height_m))
    for k in range(segments):
        a0, a1 = 2 * k, 2 * k + 2
        faces += [(a0, a1, a1 + 1), (a0, a1 + 1, a0 + 1)]
    for z, flip in ((height_m, False), (0.0, True)):  # caps: a centre and a ring each
        centre = len(vertices)
        vertices.append((0.0, 0.0, z))
        uv.append((0.5, 0.5))
        for a in angles[:-1]:
            vertices.append((radius_m * np.cos(a), radius_m * np.sin(a), z))
            uv.append((0.5 + 0.5 * np.cos(a), 0.5 + 0.5 * np.sin(a)))
        for k in range(segments):
            i, j = centre + 1 + k, centre + 1 + (k + 1) % segments
            faces.append((centre, j, i) if flip else (centre, i, j))
    return Mesh(
        name, np.array(vertices, np.float32), np.array(faces, np.int32), uv=np.array(uv, np.float32), texture=texture
    )


def carpet_texture(rng: np.random.Generator, size: int = 1024) -> np.ndarray:
    """Office carpet: a muted base colour with dense multi-coloured speckles (``(size, size, 3)`` uint8)."""
    base = textures._random_colour(rng, sat=(0.05, 0.3), val=(0.2, 0.5))
    speck = textures._random_colour(rng, sat=(0.05, 0.4), val=(0.15, 0.6))
    fine = rng.random((size, size)).astype(np.float32)
    coarse = textures.fractal_noise(rng, size, size, base_cells=8, octaves=3)
    t = np.clip(0.55 * fine + 0.45 * coarse, 0, 1)[..., None]
    img = base * (1 - t) + speck * t
    img *= (0.75 + 0.5 * rng.random((size, size, 1))).astype(np.float32)
    return np.clip(255 * img, 0, 255).astype(np.uint8)


def board_texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """A white board or paper: near-white with a faint gradient and grain."""
    level = rng.uniform(0.82, 1.0)
    tint = 1.0 + rng.uniform(-0.04, 0.04, 3)
    shade = 0.92 + 0.08 * textures.fractal_noise(rng, size, size, base_cells=2, octaves=2)[..., None]
    img = level * tint * shade + rng.normal(0, 0.01, (size, size, 3))
    return np.clip(255 * img, 0, 255).astype(np.uint8)


def desk_texture(rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """A dark desk top (grey to black laminate, faint speckle)."""
    level = rng.uniform(0.12, 0.4)
    img = level * (0.9 + 0.2 * textures.fractal_noise(rng, size, size, base_cells=6, octaves=4))[..., None]
    img = img * (1.0 + rng.uniform(-0.06, 0.06, 3)) + rng.normal(0, 0.015, (size, size, 3))
    return np.clip(255 * img, 0, 255).astype(np.uint8)


def keyboard_texture(rng: np.random.Generator, width: int = 512, height: int = 192) -> np.ndarray:
    """A keyboard seen from above: dark or light keys on a frame, with letters."""
    dark = rng.random() < 0.7
    frame = np.full((height, width, 3), 30 if dark else 200, np.uint8)
    key = (55, 55, 55) if dark else (235, 235, 235)
    ink = (200, 200, 200) if dark else (40, 40, 40)
    rows, cols = 5, 15
    kw, kh = width // cols, height // rows
    for r in range(rows):
        for c in range(cols):
            x0, y0 = c * kw + 3, r * kh + 3
            cv2.rectangle(frame, (x0, y0), (x0 + kw - 6, y0 + kh - 6), key, -1)
            letter = chr(int(rng.integers(65, 91)))
            cv2.putText(
                frame, letter, (x0 + kw // 4, y0 + 2 * kh // 3), cv2.FONT_HERSHEY_SIMPLEX, 0.5, ink, 1, cv2.LINE_AA
            )
    return frame


# --- the scene ------------------------------------------------------------------------------------------------


@dataclass
class ContextItem:
    """A static, unannotated mesh of the scene (label 0) and its pose ``T_table_mesh`` (4, 4)."""

    mesh: object
    T_table_mesh: np.ndarray


@dataclass
class RealisticScene:
    """One YCB-Video-like arrangement (same role as :class:`bench.synth.dataset.Scene`): the objects' layout,
    ``context`` (support, floor, distractors), a backdrop image, the camera path ``cams`` (M, 4, 4)
    ``T_cam_table``, the objects' render meshes, ``K`` (3, 3) for ``width`` x ``height`` px."""

    layout: layout.Layout
    context: list[ContextItem]
    background: np.ndarray
    cams: np.ndarray
    meshes: list
    K: np.ndarray
    width: int
    height: int
    kind: str = "desk"

    def render(self, f: int, frame_rng: np.random.Generator, noise_rng: np.random.Generator, antialias: bool = True):
        """Frame ``f``: ``(T_cam_obj (N, 4, 4), colour (H, W, 3) uint8 after the camera model, depth_m (H, W)
        float32 as a depth sensor sees it (0 = no reading), inst (H, W) int32: i + 1 = object i, 0 = rest)``."""
        from refiner.render import render_rgb

        T_cam_obj = self.cams[f] @ self.layout.T_table_obj
        light = sample_light(frame_rng, self.cams[f])
        extra = [item.mesh for item in self.context]
        poses = np.concatenate([T_cam_obj, np.stack([self.cams[f] @ item.T_table_mesh for item in self.context])])
        out = render_rgb(
            list(self.meshes) + extra,
            poses,
            self.K,
            self.width,
            self.height,
            light=noise.light_spec(light),
            background=self.background,
            ambient=(light.ambient,) * 3,
            antialias=antialias,
        )
        inst = np.where(out.inst > len(self.meshes), 0, out.inst).astype(np.int32)
        colour = camera_response(out.color, noise_rng)
        depth = sensor_depth(out.depth, noise_rng)
        return T_cam_obj, colour, depth, inst


def sample_light(rng: np.random.Generator, T_cam_table: np.ndarray) -> noise.LightSample:
    """Indoor ceiling light: brighter and more ambient than :func:`bench.synth.noise.sample_light`'s, so
    white surfaces reach the clipping the real frames show."""
    base = noise.sample_light(rng, T_cam_table)
    return noise.LightSample(
        base.direction_cam,
        base.colour,
        float(rng.uniform(1.8, 4.5)),
        float(rng.uniform(0.2, 0.5)),
        base.point_position_cam,
        base.point_intensity,
    )


def camera_response(rgb: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The YCB-Video camera's look on a rendered colour image (H, W, 3) uint8, in this order: exposure gain with
    clipping, a contrast curve, a warm white balance, saturation, a slight blur, then sensor noise that grows
    with the signal (Poisson-Gaussian) and per-channel chroma noise. Ranges: ``docs/data.md``."""
    img = rgb.astype(np.float32) / 255.0
    img = img * rng.uniform(0.75, 1.35)  # exposure: whites clip
    contrast = rng.uniform(1.0, 1.5)
    img = np.clip((img - 0.45) * contrast + 0.45, 0, 1)
    img = img * np.array([rng.uniform(1.05, 1.35), 1.0, rng.uniform(0.85, 1.05)], np.float32)  # warm balance
    grey = img.mean(axis=2, keepdims=True)
    img = np.clip(grey + (img - grey) * rng.uniform(1.1, 1.8), 0, 1)
    sigma = rng.uniform(0.0, 0.6)
    if sigma > 0.3:
        img = cv2.GaussianBlur(img, (0, 0), float(sigma))
    shot, read = rng.uniform(0.0, 0.0008), rng.uniform(0.004, 0.014)
    std = np.sqrt(shot * img + read**2)
    img = img + rng.normal(0, 1, img.shape).astype(np.float32) * std
    img = img + rng.normal(0, rng.uniform(0.0, 0.01), img.shape[:2] + (1,)).astype(np.float32)
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def sensor_depth(depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A rendered depth map (H, W) metres as a structured-light sensor returns it: no reading along depth edges
    (a band of 1-3 px), in a few random blobs and in a small fraction of scattered pixels, and noise of
    1.5 mm x (z / 1 m)^2 elsewhere; 0 = no reading."""
    d = depth_m.astype(np.float32).copy()
    valid = d > 0
    gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=3)
    edges = (np.hypot(gx, gy) > 0.08).astype(np.uint8)
    width = int(rng.integers(1, 4))
    edges = cv2.dilate(edges, np.ones((width, width), np.uint8)).astype(bool)
    holes = np.zeros(d.shape, np.uint8)
    h, w = d.shape
    for _ in range(int(rng.integers(0, 6))):
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        axes = (int(rng.integers(3, max(4, w // 20))), int(rng.integers(3, max(4, h // 20))))
        cv2.ellipse(holes, centre, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
    scattered = rng.random(d.shape) < rng.uniform(0.0, 0.02)
    d = d + rng.normal(0, 1, d.shape).astype(np.float32) * 0.0015 * d * d
    d[edges | holes.astype(bool) | scattered | ~valid] = 0.0
    return d


def _distractor(rng: np.random.Generator, k: int):
    """An unannotated clutter mesh: a printed box, a can-like cylinder, a sheet of paper or a cable."""
    kind = rng.choice(["box", "cylinder", "sheet", "cable"], p=[0.35, 0.25, 0.2, 0.2])
    tex = textures.object_texture(f"arc6d-distractor:{int(rng.integers(1 << 30))}", size=256)
    if kind == "box":
        return box_mesh(f"distractor{k}", rng.uniform([0.04, 0.04, 0.03], [0.2, 0.16, 0.22]), tex), 0.0
    if kind == "cylinder":
        return cylinder_mesh(f"distractor{k}", float(rng.uniform(0.02, 0.06)), float(rng.uniform(0.04, 0.2)), tex), 0.0
    if kind == "sheet":
        paper = board_texture(rng, 128) if rng.random() < 0.6 else tex
        return box_mesh(f"distractor{k}", (rng.uniform(0.1, 0.3), rng.uniform(0.08, 0.22), 0.001), paper), 0.0
    dark = np.full((8, 8, 3), int(rng.integers(10, 60)), np.uint8)
    return box_mesh(f"distractor{k}", (rng.uniform(0.3, 0.9), 0.006, 0.006), dark), 0.0


def _context(rng: np.random.Generator, kind: str, objects_xy: np.ndarray) -> list[ContextItem]:
    """Support, floor and distractors of a scene of ``kind`` (desk, board or table) around the objects."""
    eye = np.eye(4)
    items = []
    if kind == "desk":
        items.append(ContextItem(_quad("desk", 0.8, 0.45, desk_texture(rng)), eye.copy()))
        floor_z = -0.72
        keyboard = box_mesh("keyboard", (0.44, 0.15, 0.025), keyboard_texture(rng))
        items.append(
            ContextItem(
                keyboard,
                layout.yaw_T(
                    rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(0.28, 0.38) * rng.choice([-1, 1])
                ),
            )
        )
    elif kind == "board":
        items.append(
            ContextItem(_quad("board", rng.uniform(0.35, 0.6), rng.uniform(0.3, 0.5), board_texture(rng)), eye.copy())
        )
        floor_z = -0.004
    else:
        items.append(ContextItem(_quad("table", 0.8, 0.6, textures.table_texture(rng)), eye.copy()))
        floor_z = -0.75
    floor = _quad("floor", 2.5, 2.5, carpet_texture(rng), z=floor_z, repeat=1.0)
    items.append(ContextItem(floor, eye.copy()))
    centre = objects_xy.mean(axis=0) if len(objects_xy) else np.zeros(2)
    for k in range(int(rng.integers(DISTRACTORS[0], DISTRACTORS[1] + 1))):
        mesh, _ = _distractor(rng, k)
        for _ in range(30):  # keep clear of the objects' footprints (centres at least 9 cm away)
            r, phi = rng.uniform(0.16, 0.45), rng.uniform(0, 2 * np.pi)
            xy = centre + r * np.array([np.cos(phi), np.sin(phi)])
            if len(objects_xy) == 0 or np.min(np.linalg.norm(objects_xy - xy, axis=1)) > 0.09 + 0.5 * _extent(mesh):
                break
        items.append(ContextItem(mesh, layout.yaw_T(rng.uniform(0, 2 * np.pi), *xy)))
    return items


def _extent(mesh) -> float:
    v = np.asarray(mesh.vertices)
    return float(np.linalg.norm(v[:, :2].max(axis=0) - v[:, :2].min(axis=0)))


SCENE_KINDS = ("desk", "board", "table")
SCENE_KIND_PROBS = (0.4, 0.4, 0.2)


def sample_scene(
    rng: np.random.Generator,
    models,
    K: np.ndarray,
    width: int,
    height: int,
    n_frames: int,
    include_class: int | None = None,
) -> RealisticScene:
    """Draw a :class:`RealisticScene` of 3-7 distinct classes (``models``: render meshes and stable poses per
    class id, :class:`bench.synth.dataset._Models`); ``include_class`` (1-based) is always among them."""

    candidates = layout.draw_classes(rng, OBJECTS, len(class_names()), include_class)
    lay = layout.sample_layout(
        rng,
        {int(c): models.stable(int(c)) for c in candidates},
        len(candidates),
        radius_m=float(rng.uniform(*LAYOUT_RADIUS_M)),
    )
    kind = str(rng.choice(SCENE_KINDS, p=SCENE_KIND_PROBS))
    context = _context(rng, kind, lay.T_table_obj[:, :2, 3])
    background = cv2.resize(carpet_texture(rng, 256), (width, height))
    target = np.append(lay.T_table_obj[:, :2, 3].mean(axis=0), 0.05)
    cams = layout.visible_camera_path(
        rng,
        n_frames,
        target,
        lay.T_table_obj,
        K,
        width,
        height,
        distance_m=CAMERA_DISTANCE_M,
        elevation_deg=CAMERA_ELEVATION_DEG,
    )
    return RealisticScene(
        lay, context, background, cams, [models.mesh(int(c)) for c in lay.class_ids], K, width, height, kind
    )
