"""Mesh container shared by the renderers: vertices (metres, object frame), faces, UV texture, per-vertex features.

``Mesh`` has identity semantics (``eq=False``): the renderers cache GPU buffers per Mesh object, so derive a new
mesh with :meth:`Mesh.with_features` / :meth:`Mesh.with_texture` instead of mutating arrays in place.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np


@dataclass(eq=False)
class Mesh:
    """A triangle mesh in the object (model) frame.

    vertices: (V, 3) float32 metres; faces: (F, 3) int32 vertex indices; uv: (V, 2) float32 in [0, 1], OBJ
    convention (v up) or None; texture: (Ht, Wt, 3) uint8 RGB or None; features: (V, D) float32 per-vertex
    descriptors or None.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None
    features: np.ndarray | None = None

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int32)
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3:
            raise ValueError(f"mesh {self.name!r}: vertices must be (V, 3), got {self.vertices.shape}")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3:
            raise ValueError(f"mesh {self.name!r}: faces must be (F, 3), got {self.faces.shape}")
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise ValueError(f"mesh {self.name!r}: face index out of range [0, {len(self.vertices)})")
        if self.uv is not None:
            self.uv = np.ascontiguousarray(self.uv, dtype=np.float32)
            if self.uv.shape != (len(self.vertices), 2):
                raise ValueError(
                    f"mesh {self.name!r}: uv must be (V, 2) = ({len(self.vertices)}, 2), got {self.uv.shape}"
                )
        if self.texture is not None:
            self.texture = _as_texture(self.texture, self.name)
        if self.features is not None:
            self.features = np.ascontiguousarray(self.features, dtype=np.float32)
            if self.features.ndim != 2 or self.features.shape[0] != len(self.vertices):
                raise ValueError(
                    f"mesh {self.name!r}: features must be (V, D) with V = {len(self.vertices)}, "
                    f"got {self.features.shape}"
                )

    @property
    def feature_dim(self) -> int:
        """D, the number of feature channels (0 without features)."""
        return 0 if self.features is None else int(self.features.shape[1])

    def with_features(self, features: np.ndarray) -> "Mesh":
        """A new Mesh sharing geometry, with per-vertex ``features`` (V, D) float32."""
        return replace(self, features=features)

    def with_texture(self, texture) -> "Mesh":
        """A new Mesh sharing geometry, with ``texture`` ((Ht, Wt, 3) uint8 RGB array or image path).

        The mesh must have UV coordinates.
        """
        if self.uv is None:
            raise ValueError(f"mesh {self.name!r} has no UV coordinates; cannot apply a texture")
        return replace(self, texture=_as_texture(texture, self.name))


def _as_texture(texture, name: str) -> np.ndarray:
    if isinstance(texture, (str, Path)):
        texture = _read_image(Path(texture))
    tex = np.asarray(texture)
    if tex.ndim == 3 and tex.shape[2] == 4:
        tex = tex[..., :3]
    if tex.ndim != 3 or tex.shape[2] != 3 or tex.dtype != np.uint8:
        raise ValueError(f"mesh {name!r}: texture must be (H, W, 3) uint8 RGB, got {tex.shape} {tex.dtype}")
    return np.ascontiguousarray(tex)


def _read_image(path: Path) -> np.ndarray:
    from PIL import Image

    try:
        with Image.open(path) as img:
            return np.asarray(img.convert("RGB"))
    except (OSError, ValueError) as err:
        raise MeshFileError(path, f"cannot read texture image: {err}", "texture") from err


class MeshFileError(ValueError):
    """A mesh or texture file is missing or unreadable; ``str()`` reads ``path: field 'f': message``.

    (``refiner`` never imports ``bench``, so this mirrors ``bench.errors.InputError``'s fields: path, field, message.)
    """

    def __init__(self, path, message: str, field: str | None = None):
        self.path, self.field, self.message = str(path), field, message
        super().__init__(": ".join([self.path] + ([f"field '{field}'"] if field else []) + [message]))


WELD_M = 1e-6
"""Vertices closer than this (metres, per coordinate grid) are one point for :func:`weld_index` (textured OBJs
repeat a vertex at every UV seam)."""


def weld_index(vertices: np.ndarray, grid_m: float = WELD_M) -> tuple[np.ndarray, int]:
    """``(index (V,) int64, n)``: vertex i is welded point ``index[i]`` of ``n``, vertices equal on a ``grid_m``
    grid (metres) sharing one."""
    V = np.asarray(vertices, dtype=np.float64)
    _, index = np.unique(np.round(V / grid_m).astype(np.int64), axis=0, return_inverse=True)
    index = index.reshape(-1)
    return index, int(index.max()) + 1 if len(index) else 0


def welded_faces(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, int, np.ndarray]:
    """``(index (V,), n, F (F', 3) int64)``: :func:`weld_index` of ``vertices`` and ``faces`` (F, 3) on the ``n``
    welded points, without the faces the weld collapsed (two corners on one point)."""
    index, n = weld_index(vertices)
    F = index[np.asarray(faces, dtype=np.int64)]
    return index, n, F[(F[:, 0] != F[:, 1]) & (F[:, 1] != F[:, 2]) & (F[:, 0] != F[:, 2])]


_CACHE: dict[tuple[Path, int | None], Mesh] = {}
_CACHE_LOCK = threading.Lock()


def load_mesh(path, texture=None) -> Mesh:
    """Load a triangle mesh (OBJ, PLY, ...) with trimesh, keeping vertex order and per-vertex UV.

    ``texture``: None (use the OBJ's material image if present), an (H, W, 3) uint8 array or an image path.
    Vertices are in the file's units, which for YCB-Video models are metres. Loaded meshes are cached by
    path (and the texture object) so the renderers' GPU caches hit on repeated loads.
    """
    path = Path(path)
    key = (path.resolve(), None if texture is None else id(texture))
    with _CACHE_LOCK:
        cached = _CACHE.get(key)
    if cached is not None:
        return cached
    mesh = parse_mesh(path, texture)
    with _CACHE_LOCK:
        _CACHE[key] = mesh
    return mesh


def parse_mesh(path, texture=None) -> Mesh:
    """:func:`load_mesh` without its cache: the file parsed now (e.g. after it changed)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise MeshFileError(path, "mesh file not found")
    try:
        tm = trimesh.load(path, force="mesh", process=False)
    except Exception as err:  # trimesh raises many types for corrupt files
        raise MeshFileError(path, f"cannot load mesh: {type(err).__name__}: {err}") from err
    if not isinstance(tm, trimesh.Trimesh) or len(tm.faces) == 0:
        raise MeshFileError(path, "file holds no triangle mesh", "faces")
    uv = getattr(tm.visual, "uv", None)
    if uv is not None and len(uv) != len(tm.vertices):
        uv = None
    tex = None
    if texture is not None:
        tex = _as_texture(texture, path.stem)
    elif uv is not None and _declares_texture(path):
        material = getattr(tm.visual, "material", None)
        image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
        if image is not None:
            tex = np.asarray(image.convert("RGB"))
    name = path.parent.name if path.stem == "textured" else path.stem
    return Mesh(name=name, vertices=tm.vertices, faces=tm.faces, uv=uv, texture=tex)


def _declares_texture(path: Path) -> bool:
    """Whether the file names a texture image. For OBJ: a ``map_Kd`` in one of its ``mtllib`` files.

    (trimesh invents a 2x2 placeholder image for OBJ files that have UVs but no material; that is not a texture.)
    """
    if path.suffix.lower() != ".obj":
        return True
    for lib in material_libraries(path):
        mtl = path.parent / lib
        if mtl.is_file() and any(
            line.strip().startswith("map_Kd") for line in mtl.read_text(errors="replace").splitlines()
        ):
            return True
    return False


def material_libraries(obj_path) -> list[str]:
    """The ``mtllib`` names of an OBJ file, in order (relative to its folder)."""
    with open(obj_path, "r", errors="replace") as f:
        return [line.split(None, 1)[1].strip() for line in f if line.startswith("mtllib") and " " in line]
