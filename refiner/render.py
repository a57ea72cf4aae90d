"""RGB rendering of textured meshes (pyrender on EGL) with an OpenCV pinhole camera, lights and a background.

Camera: OpenCV convention (x right, y down, z forward; pixel centres at integer coordinates), image not
flipped — a point right of / below the principal point renders right of / below it. pyrender's GL camera
looks down -z with y up, so each object is placed at ``diag(1, -1, -1, 1) @ T_cam_obj`` in front of a camera
at the origin, and the principal point is passed as ``(cx + 0.5, cy + 0.5)`` because GL pixel centres sit at
+0.5 (the same convention as :mod:`refiner.gbuffer`).

Colour is rendered by pyrender (4x MSAA, lit, textured, sRGB). ``depth`` and ``inst`` come from the float
G-buffer pass (:class:`refiner.gbuffer.GBufferRenderer`: true camera z at pixel centres, no antialiasing) so the
label and depth images describe exactly the same pixels, and they are the maps the refiner sees. pyrender's
own depth is sampled from one MSAA sample (off the pixel centre: ~0.1 mm off on slanted surfaces, centimetres
at depth edges). ``benchmarks/bm_render.py`` measured the choice: a pyrender SEG pass (instance ids only) takes
~0.8x the G-buffer pass, a difference of ~2% of ``render_rgb``, whose cost is dominated by pyrender's colour
pass with its fixed 4x MSAA (``antialias=False`` drops it: ~3.5x faster on llvmpipe).

pyrender meshes are built once per :class:`~refiner.mesh.Mesh` object and kept in one persistent scene per
image size (meshes not drawn in a call are hidden, not removed, so their textures stay on the GPU).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from .gbuffer import FAR_M, NEAR_M, GBufferRenderer
from .geometry import basis_with_z
from .gl import PYRENDER_MSAA_SAMPLES, import_pyrender, offscreen_renderer
from .mesh import Mesh

OPENCV_TO_OPENGL = np.diag([1.0, -1.0, -1.0, 1.0])
"""Camera-frame change OpenCV (y down, z forward) -> OpenGL (y up, z backward); its own inverse."""


@dataclass(frozen=True)
class LightSpec:
    """Scene lights, all in the OpenCV camera frame (x right, y down, z forward).

    directional_*: a sun-like light travelling along ``directional_direction`` (need not be unit), intensity
    in pyrender units (lux-like; ~2-5 is a normal range); point_*: a point light at ``point_position_m``
    (metres), intensity in pyrender units (candela-like, falls off with distance squared). Colours are RGB in
    [0, 1]. An intensity of 0 removes that light.
    """

    directional_intensity: float = 2.0
    directional_direction: tuple[float, float, float] = (0.2, 0.4, 1.0)
    directional_color: tuple[float, float, float] = (1.0, 1.0, 1.0)
    point_intensity: float = 1.0
    point_position_m: tuple[float, float, float] = (0.0, -0.4, 0.0)
    point_color: tuple[float, float, float] = (1.0, 1.0, 1.0)


DEFAULT_AMBIENT = (0.3, 0.3, 0.3)
"""Scene ambient light RGB in [0, 1]."""
DEFAULT_UNTEXTURED_RGB = (170, 170, 170)
"""Flat base colour (uint8 RGB) of meshes without a texture."""
MAX_TEXTURE_PX = 2048
"""Textures larger than this (either side) are area-downsampled once before upload. At 640x480 objects cover a
few hundred pixels, so mipmapping samples far coarser levels anyway; YCB's 4096^2 maps upload 4x slower."""


def gpu_texture(texture: np.ndarray, max_px: int = MAX_TEXTURE_PX) -> np.ndarray:
    """(Ht, Wt, 3) uint8 texture, area-downsampled so neither side exceeds ``max_px`` (aspect kept)."""
    th, tw = texture.shape[:2]
    scale = max_px / max(th, tw)
    if scale >= 1.0:
        return texture
    import cv2

    return cv2.resize(texture, (max(1, round(tw * scale)), max(1, round(th * scale))), interpolation=cv2.INTER_AREA)


@dataclass
class RGBRender:
    """color: (H, W, 3) uint8 RGB; depth: (H, W) float32 camera z in metres, 0 = background;
    inst: (H, W) int32, 0 = background, i + 1 = meshes[i]."""

    color: np.ndarray
    depth: np.ndarray
    inst: np.ndarray


def smooth_vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals (V, 3) float32, shared across vertices at the same position.

    OBJ loading splits vertices at UV seams; averaging over coincident positions keeps shading seamless.
    """
    v = vertices.astype(np.float64)
    face_n = np.cross(v[faces[:, 1]] - v[faces[:, 0]], v[faces[:, 2]] - v[faces[:, 0]])  # |n| = 2 * area
    _, group = np.unique(np.round(v, 7), axis=0, return_inverse=True)
    group = group.reshape(-1)
    acc = np.zeros((group.max() + 1, 3))
    for k in range(3):
        np.add.at(acc, group[faces[:, k]], face_n)
    n = acc[group]
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return n.astype(np.float32)


def _direction_pose(direction_cv) -> np.ndarray:
    """World pose (GL frame) of a pyrender directional light travelling along ``direction_cv`` (OpenCV frame)."""
    d = OPENCV_TO_OPENGL[:3, :3] @ np.asarray(direction_cv, dtype=np.float64)
    d /= np.linalg.norm(d)
    pose = np.eye(4)
    pose[:3, :3] = basis_with_z(-d, preferred_axis=1)  # pyrender lights shine along their local -z
    return pose


class _PyrenderScene:
    """One persistent pyrender scene (camera, lights, cached mesh nodes) for one image size."""

    def __init__(self, width: int, height: int, antialias: bool = True):
        pyrender = import_pyrender()
        self.pyrender = pyrender
        self.width, self.height = width, height
        self.renderer = offscreen_renderer(width, height, PYRENDER_MSAA_SAMPLES if antialias else 0)
        self.scene = pyrender.Scene(bg_color=np.zeros(4), ambient_light=np.asarray(DEFAULT_AMBIENT))
        self.camera = pyrender.IntrinsicsCamera(fx=1.0, fy=1.0, cx=0.0, cy=0.0, znear=NEAR_M, zfar=FAR_M)
        self.scene.add(self.camera, pose=np.eye(4))
        self.sun = pyrender.DirectionalLight()
        self.sun_node = self.scene.add(self.sun)
        self.bulb = pyrender.PointLight()
        self.bulb_node = self.scene.add(self.bulb)
        self._meshes: dict[int, tuple[weakref.ref, Any, Any]] = {}  # id(Mesh) -> (ref, pyrender mesh, node)
        self._extra_nodes: list = []

    def _pyrender_mesh(self, mesh: Mesh) -> tuple[Any, Any]:
        key = id(mesh)
        entry = self._meshes.get(key)
        if entry is not None and entry[0]() is mesh:
            return entry[1], entry[2]
        pyrender = self.pyrender
        if mesh.texture is not None and mesh.uv is not None:
            material = pyrender.MetallicRoughnessMaterial(
                baseColorTexture=pyrender.Texture(source=gpu_texture(mesh.texture), source_channels="RGB"),
                metallicFactor=0.0,
                roughnessFactor=0.8,
                doubleSided=True,
            )
            uv = mesh.uv
        else:  # base colour set per call in render()
            material = pyrender.MetallicRoughnessMaterial(metallicFactor=0.0, roughnessFactor=0.8, doubleSided=True)
            uv = None
        prim = pyrender.Primitive(
            positions=mesh.vertices,
            normals=smooth_vertex_normals(mesh.vertices, mesh.faces),
            texcoord_0=uv,
            indices=mesh.faces,
            material=material,
        )
        pm = pyrender.Mesh(primitives=[prim], name=mesh.name)
        node = self.scene.add(pm)
        self._meshes[key] = (weakref.ref(mesh), pm, node)
        return pm, node

    def _drop_dead_meshes(self) -> None:
        for key in [k for k, (ref, _, _) in self._meshes.items() if ref() is None]:
            self.scene.remove_node(self._meshes.pop(key)[2])

    def render(self, meshes, T, K, light: LightSpec, ambient, untextured_rgb):
        pyrender = self.pyrender
        self._drop_dead_meshes()
        for node in self._extra_nodes:
            self.scene.remove_node(node)
        self._extra_nodes = []
        for _, pm, _ in self._meshes.values():
            pm.is_visible = False
        # pyrender treats the base colour factor as linear and gamma-encodes (1/2.2) its output:
        # linearise so that untextured meshes show ``untextured_rgb`` under unit ambient light.
        flat_rgba = np.r_[(np.asarray(untextured_rgb, dtype=np.float64) / 255.0) ** 2.2, 1.0]
        placed = set()
        for mesh, T_i in zip(meshes, T):
            pm, node = self._pyrender_mesh(mesh)
            pm.is_visible = True
            if mesh.texture is None:
                pm.primitives[0].material.baseColorFactor = flat_rgba
            pose = OPENCV_TO_OPENGL @ T_i
            if id(mesh) in placed:  # the same Mesh drawn twice: a temporary extra node
                self._extra_nodes.append(self.scene.add(pm, pose=pose))
            else:
                self.scene.set_pose(node, pose)
                placed.add(id(mesh))
        cam = self.camera
        cam.fx, cam.fy = float(K[0, 0]), float(K[1, 1])
        cam.cx, cam.cy = float(K[0, 2]) + 0.5, float(K[1, 2]) + 0.5
        self.scene.ambient_light = np.asarray(ambient, dtype=np.float64)
        self.sun.intensity, self.sun.color = float(light.directional_intensity), np.asarray(light.directional_color)
        self.scene.set_pose(self.sun_node, _direction_pose(light.directional_direction))
        self.bulb.intensity, self.bulb.color = float(light.point_intensity), np.asarray(light.point_color)
        bulb_pose = np.eye(4)
        bulb_pose[:3, 3] = OPENCV_TO_OPENGL[:3, :3] @ np.asarray(light.point_position_m, dtype=np.float64)
        self.scene.set_pose(self.bulb_node, bulb_pose)
        rgba, depth = self.renderer.render(self.scene, flags=pyrender.RenderFlags.RGBA)
        return rgba, depth


_SCENES: dict[tuple[int, int, bool], _PyrenderScene] = {}
_GBUFFERS: dict[tuple[int, int], GBufferRenderer] = {}


def _scene(size: tuple[int, int], antialias: bool = True) -> _PyrenderScene:
    """The persistent pyrender scene for images of ``size`` = (width, height), with or without 4x MSAA."""
    key = (size[0], size[1], bool(antialias))
    scene = _SCENES.get(key)
    if scene is None:
        scene = _SCENES[key] = _PyrenderScene(size[0], size[1], antialias)
    return scene


def render_rgb(
    meshes: list[Mesh],
    T_cam_obj: np.ndarray,
    K: np.ndarray,
    width: int,
    height: int,
    *,
    light: LightSpec = LightSpec(),
    background: np.ndarray | None = None,
    ambient=DEFAULT_AMBIENT,
    untextured_rgb=DEFAULT_UNTEXTURED_RGB,
    antialias: bool = True,
) -> RGBRender:
    """Render ``meshes`` at ``T_cam_obj`` (N, 4, 4) object-to-camera (metres) with intrinsics ``K`` (3, 3).

    background: optional (height, width, 3) uint8 RGB image composited behind the objects (antialiased edges
    blend with it); otherwise the background is black. ambient: RGB in [0, 1]. untextured_rgb: uint8 RGB base
    colour of meshes without a texture (shown as is under ``ambient=(1, 1, 1)`` and no other light).
    antialias: pyrender's 4x MSAA on colour (True) or off (False: hard edges, ~3.5x faster on llvmpipe).
    Returns colour from pyrender, depth and inst from the G-buffer pass (see the module docstring).
    """
    T = np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4)
    if len(T) != len(meshes):
        raise ValueError(f"{len(meshes)} meshes but {len(T)} poses")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or abs(K[0, 1]) > 1e-9:
        raise ValueError(f"K must be a (3, 3) pinhole matrix without skew, got {K.tolist()}")
    size = (int(width), int(height))
    if background is not None:
        background = np.asarray(background)
        if background.shape != (size[1], size[0], 3) or background.dtype != np.uint8:
            raise ValueError(
                f"background must be ({size[1]}, {size[0]}, 3) uint8, got {background.shape} {background.dtype}"
            )
    rgba, _ = _scene(size, antialias).render(meshes, T, K, light, ambient, untextured_rgb)
    if background is None:
        color = np.ascontiguousarray(rgba[..., :3])
    else:  # MSAA resolve gives premultiplied colour: out = rgb + (1 - alpha) * background
        alpha = rgba[..., 3:4].astype(np.float32) / 255.0
        color = np.clip(rgba[..., :3] + (1.0 - alpha) * background + 0.5, 0, 255).astype(np.uint8)
    gbuffer = _GBUFFERS.get(size)
    if gbuffer is None:
        gbuffer = _GBUFFERS[size] = GBufferRenderer(*size)
    gbuf = gbuffer.render(meshes, T, K)
    return RGBRender(color=color, depth=gbuf.depth, inst=gbuf.inst)
