"""Float G-buffer pass (moderngl, float32 targets, no antialiasing): instance id, depth, object coordinates, features.

One draw per mesh into one framebuffer with several RGBA32F colour attachments and a 24-bit depth buffer:

- attachment 0: (x_obj, y_obj, z_obj, z_cam) — object-frame surface point and TRUE camera-frame z (metres);
- attachments 1..: (instance id, f_0, f_1, ...) packed 4 channels each — D features need ceil((1 + D) / 4)
  attachments (D = 0: one R32F; D = 3: one RGBA32F; D = 16: five; at most ``MAX_FEATURE_DIM`` = 16). The last
  packed attachment has only the components it needs (1, 2 or 4).

Everything is cleared to 0, so background pixels read inst 0, depth 0, xyz 0, features 0. Varyings are
perspective-correct interpolated floats: features are never quantised.

Camera: OpenCV pinhole ``K`` (x right, y down, z forward, pixel centres at integer coordinates). The
projection (:func:`opencv_projection`) maps image row v straight to GL window row v, so the first row that
``fbo.read`` returns is the image TOP: no flip copy is needed. Near/far clip planes ``NEAR_M`` = 0.01 m and
``FAR_M`` = 20 m; the depth buffer only orders fragments, the stored depth is the interpolated camera z.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import Any

import numpy as np

from .gl import moderngl_context
from .mesh import Mesh, welded_faces

NEAR_M = 0.01
FAR_M = 20.0
MAX_FEATURE_DIM = 16


@dataclass
class GBuffer:
    """Per-pixel render of a scene. H x W images, row 0 = image top.

    inst: (H, W) int32, 0 = background, i + 1 = meshes[i]; depth: (H, W) float32 camera-frame z in metres,
    0 on background; xyz_obj: (H, W, 3) float32 object-frame surface coordinates in metres (0 on background);
    feat: (H, W, D) float32 interpolated per-vertex features, or None when no mesh has features.
    """

    inst: np.ndarray
    depth: np.ndarray
    xyz_obj: np.ndarray
    feat: np.ndarray | None


def opencv_projection(K: np.ndarray, width: int, height: int, near: float = NEAR_M, far: float = FAR_M) -> np.ndarray:
    """(4, 4) float64 matrix taking OpenCV camera coordinates (x, y, z, 1) to GL clip coordinates.

    Pixel u = fx x/z + s y/z + cx lands at window x = u + 0.5 (GL pixel centres sit at +0.5), likewise v;
    window row 0 is image row 0. Clip w = z; z in [near, far] maps to NDC depth [-1, 1].
    """
    K = np.asarray(K, dtype=np.float64)
    fx, s, cx = K[0]
    fy, cy = K[1, 1], K[1, 2]
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * fx / width
    P[0, 1] = 2.0 * s / width
    P[0, 2] = (2.0 * cx + 1.0) / width - 1.0
    P[1, 1] = 2.0 * fy / height
    P[1, 2] = (2.0 * cy + 1.0) / height - 1.0
    P[2, 2] = (far + near) / (far - near)
    P[2, 3] = -2.0 * far * near / (far - near)
    P[3, 2] = 1.0
    return P


def _feature_groups(D: int) -> int:
    """Number of vec4 vertex attributes carrying D features."""
    return math.ceil(D / 4)


def packed_target_components(D: int) -> list[int]:
    """Components of each packed (instance id + D features) attachment: 4 each, the last 1, 2 or 4."""
    full, rest = divmod(1 + D, 4)
    return [4] * full + ([{1: 1, 2: 2, 3: 4}[rest]] if rest else [])


def _shader_sources(D: int) -> tuple[str, str]:
    """GLSL (vertex source, fragment source) writing xyz/z and the packed instance id + D feature channels."""
    groups = _feature_groups(D)
    channels = ["u_inst"] + [f"v_feat{k // 4}.{'xyzw'[k % 4]}" for k in range(D)]
    comps = packed_target_components(D)
    channels += ["0.0"] * (sum(comps) - len(channels))
    gl_type = {1: "float", 2: "vec2", 4: "vec4"}
    starts = np.cumsum([0] + comps)
    vs = [
        "#version 330",
        "uniform mat4 u_mvp;",
        "uniform vec4 u_zrow;",
        "in vec3 in_pos;",
        "out vec3 v_xyz;",
        "out float v_z;",
    ]
    vs += [f"in vec4 in_feat{g};\nout vec4 v_feat{g};" for g in range(groups)]
    vs += [
        "void main() {",
        "  vec4 p = vec4(in_pos, 1.0);",
        "  gl_Position = u_mvp * p;",
        "  v_xyz = in_pos;",
        "  v_z = dot(u_zrow, p);",
    ]
    vs += [f"  v_feat{g} = in_feat{g};" for g in range(groups)]
    vs += ["}"]
    fs = ["#version 330", "uniform float u_inst;", "in vec3 v_xyz;", "in float v_z;"]
    fs += [f"in vec4 v_feat{g};" for g in range(groups)]
    fs += ["layout(location = 0) out vec4 o_xyz_z;"]
    fs += [f"layout(location = {t + 1}) out {gl_type[c]} o_pack{t};" for t, c in enumerate(comps)]
    fs += ["void main() {", "  o_xyz_z = vec4(v_xyz, v_z);"]
    fs += [
        f"  o_pack{t} = {gl_type[c]}({', '.join(channels[starts[t] : starts[t + 1]])});" for t, c in enumerate(comps)
    ]
    fs += ["}"]
    return "\n".join(vs), "\n".join(fs)


_CLOSED: "weakref.WeakKeyDictionary[Mesh, bool]" = weakref.WeakKeyDictionary()


def closed_outward(mesh: Mesh) -> bool:
    """True when ``mesh``, its vertices welded (:func:`refiner.mesh.welded_faces`), is closed and consistently oriented
    (every directed edge's reverse is an edge of another face) with a positive signed volume (counter-clockwise
    faces seen from outside): then, seen from outside, the nearest surface is a front face, and back-face
    culling may be used for it. Cached per Mesh object."""
    known = _CLOSED.get(mesh)
    if known is not None:
        return known
    V = np.asarray(mesh.vertices, dtype=np.float64)
    ok = False
    if len(mesh.faces) and len(V):
        _, _, F = welded_faces(V, mesh.faces)  # seams collapse nothing else
        n = int(F.max()) + 1 if len(F) else 0
        edges = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
        closed = len(F) > 0 and bool(np.isin(edges[:, 1] * n + edges[:, 0], edges[:, 0] * n + edges[:, 1]).all())
        P = V[np.asarray(mesh.faces, dtype=np.int64)]
        volume = float(np.einsum("ij,ij->i", P[:, 0], np.cross(P[:, 1], P[:, 2])).sum()) / 6.0
        ok = closed and volume > 0
    _CLOSED[mesh] = ok
    return ok


class _GPUMeshCache:
    """Vertex/index buffers uploaded once per (Mesh object, feature dim D); released when the Mesh dies."""

    def __init__(self, ctx):
        self.ctx = ctx
        self._programs: dict[int, object] = {}
        self._entries: dict[tuple[int, int], tuple[weakref.ref, Any, list]] = {}  # (mesh, vertex array, buffers)
        self._dead: list[tuple[int, int]] = []

    def program(self, D: int):
        prog = self._programs.get(D)
        if prog is None:
            vs, fs = _shader_sources(D)
            prog = self._programs[D] = self.ctx.program(vertex_shader=vs, fragment_shader=fs)
        return prog

    def vao(self, mesh: Mesh, D: int):
        key = (id(mesh), D)
        entry = self._entries.get(key)
        if entry is not None and entry[0]() is mesh:
            return entry[1]
        ctx = self.ctx
        pos = ctx.buffer(mesh.vertices.tobytes())
        ibo = ctx.buffer(mesh.faces.astype(np.uint32).tobytes())
        content = [(pos, "3f", "in_pos")]
        buffers = [pos, ibo]
        groups = _feature_groups(D)
        if groups:
            feat = np.zeros((len(mesh.vertices), 4 * groups), dtype=np.float32)
            if mesh.features is not None:
                feat[:, :D] = mesh.features
            fbo = ctx.buffer(feat.tobytes())
            content.append((fbo, " ".join(["4f"] * groups), *[f"in_feat{g}" for g in range(groups)]))
            buffers.append(fbo)
        vao = ctx.vertex_array(self.program(D), content, index_buffer=ibo, index_element_size=4)

        def forget(_ref: weakref.ref, key: tuple[int, int] = key) -> None:
            self._dead.append(key)

        self._entries[key] = (weakref.ref(mesh, forget), vao, buffers)
        return vao

    def release_dead(self) -> None:
        """Release GL objects of garbage-collected meshes (call with the context current)."""
        while self._dead:
            entry = self._entries.pop(self._dead.pop(), None)
            if entry is not None:
                entry[1].release()
                for buf in entry[2]:
                    buf.release()


_MESH_CACHE: _GPUMeshCache | None = None


def _mesh_cache() -> _GPUMeshCache:
    global _MESH_CACHE
    if _MESH_CACHE is None:
        _MESH_CACHE = _GPUMeshCache(moderngl_context())
    return _MESH_CACHE


class GBufferRenderer:
    """Renders :class:`GBuffer` images of ``width`` x ``height`` pixels with the process-wide moderngl context.

    Meshes are uploaded on first use (cached per Mesh object across renderers); each render only changes
    the pose uniforms. ``render(..., region=...)`` renders a pixel rectangle only (``supports_region``).
    """

    supports_region = True

    def __init__(self, width: int, height: int):
        self.width, self.height = int(width), int(height)
        if self.width <= 0 or self.height <= 0:
            raise ValueError(f"image size must be positive, got {width} x {height}")
        self._ctx = moderngl_context()
        self._cache = _mesh_cache()
        self._fbos: dict[int, tuple[object, list]] = {}

    def _framebuffer(self, D: int):
        entry = self._fbos.get(D)
        if entry is None:
            size = (self.width, self.height)
            colors = [self._ctx.renderbuffer(size, c, dtype="f4") for c in [4] + packed_target_components(D)]
            depth = self._ctx.depth_renderbuffer(size)
            entry = self._fbos[D] = (self._ctx.framebuffer(colors, depth), colors)
        return entry[0]

    def _checked_region(self, region: tuple[int, int, int, int] | None) -> tuple[int, int, int, int]:
        """``region`` (default: the whole image) as ints; ValueError unless it is a non-empty rectangle inside."""
        if region is None:
            region = (0, 0, self.width, self.height)
        x0, y0, W, H = (int(v) for v in region)
        if not (0 <= x0 and 0 <= y0 and W > 0 and H > 0 and x0 + W <= self.width and y0 + H <= self.height):
            raise ValueError(
                f"region {tuple(region)} is not a non-empty rectangle inside the {self.width} x {self.height} image"
            )
        return x0, y0, W, H

    def render(
        self,
        meshes: list[Mesh],
        T_cam_obj: np.ndarray,
        K: np.ndarray,
        region: tuple[int, int, int, int] | None = None,
        cull_back_faces: bool = False,
    ) -> GBuffer:
        """Render ``meshes`` at poses ``T_cam_obj`` (N, 4, 4) object-to-camera (metres) with intrinsics ``K`` (3, 3).

        ``region``: optional ``(x0, y0, w, h)`` pixel rectangle inside the ``width`` x ``height`` image; only
        it is rasterised (GL scissor on the full-image viewport and projection, so every pixel is bit for bit
        the full render's) and read back, and the G-buffer is (h, w): image pixels ``[y0:y0+h, x0:x0+w]``.
        ``cull_back_faces``: skip the triangles facing away from the camera (counter-clockwise faces seen
        from outside are front faces, the OBJ convention) for the meshes that are closed and outward-oriented
        (:func:`closed_outward`; the others are drawn whole). Seen from outside, such a mesh's nearest surface
        is a front face, so the image is the same up to depth-buffer ties near silhouettes (a back face
        within the 24-bit depth precision can win there) at about half the rasterisation.
        """
        T = np.asarray(T_cam_obj, dtype=np.float64).reshape(-1, 4, 4)
        if len(T) != len(meshes):
            raise ValueError(f"{len(meshes)} meshes but {len(T)} poses")
        D = _feature_dim(meshes)
        comps = [4] + packed_target_components(D)
        P = opencv_projection(K, self.width, self.height)
        box = self._checked_region(region)  # GL window row v = image row v (see opencv_projection): no flip
        full = box == (0, 0, self.width, self.height)
        W, H = box[2], box[3]
        with self._ctx as ctx:
            self._cache.release_dead()
            fbo = self._framebuffer(D)
            fbo.use()
            ctx.disable(ctx.CULL_FACE | ctx.BLEND)
            ctx.enable(ctx.DEPTH_TEST)
            if cull_back_faces:
                # image row v is GL window row v (a mirrored y axis): CCW object faces arrive clockwise
                ctx.front_face = "cw"
                ctx.cull_face = "back"
            fbo.scissor = None if full else box
            fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0, viewport=None if full else box)
            prog = self._cache.program(D)
            for i, (mesh, T_i) in enumerate(zip(meshes, T)):
                vao = self._cache.vao(mesh, D)
                if cull_back_faces:
                    (ctx.enable if closed_outward(mesh) else ctx.disable)(ctx.CULL_FACE)
                prog["u_mvp"].write((P @ T_i).astype(np.float32).T.tobytes())
                prog["u_zrow"].write(T_i[2].astype(np.float32).tobytes())
                prog["u_inst"].value = float(i + 1)
                vao.render()
            reads = [
                np.frombuffer(fbo.read(viewport=box, components=c, attachment=a, dtype="f4"), np.float32).reshape(
                    H, W, c
                )
                for a, c in enumerate(comps)
            ]
            fbo.scissor = None
            if cull_back_faces:
                ctx.disable(ctx.CULL_FACE)
                ctx.front_face = "ccw"
        xyz_z = reads[0]
        packed = reads[1] if len(reads) == 2 else np.concatenate(reads[1:], axis=2)
        inst = np.rint(packed[..., 0]).astype(np.int32)
        feat = np.ascontiguousarray(packed[..., 1 : 1 + D]) if D else None
        return GBuffer(
            inst=inst,
            depth=np.ascontiguousarray(xyz_z[..., 3]),
            xyz_obj=np.ascontiguousarray(xyz_z[..., :3]),
            feat=feat,
        )


def _feature_dim(meshes: list[Mesh]) -> int:
    """The feature dimension D shared by ``meshes`` (0: none has features); ValueError when they differ or D
    exceeds :data:`MAX_FEATURE_DIM`."""
    dims = {m.feature_dim for m in meshes if m.feature_dim}
    if len(dims) > 1:
        raise ValueError(f"meshes have different feature dimensions {sorted(dims)}")
    D = dims.pop() if dims else 0
    if D > MAX_FEATURE_DIM:
        raise ValueError(f"feature dimension {D} exceeds MAX_FEATURE_DIM = {MAX_FEATURE_DIM}")
    return D
