"""The synthetic YCB-Video benchmark generator: scenes -> rendered frames -> files in the real dataset layout.

Output under ``out``::

    data/SSSS/FFFFFF-color.png   RGB, camera noise applied      -depth.png  uint16, metres x 10000, 0 = none
    data/SSSS/FFFFFF-label.png   uint8 class id (0 = background/table)
    data/SSSS/FFFFFF-meta.mat    cls_indexes (N,1) uint8, poses (3,4,N), intrinsic_matrix, factor_depth, center
    image_sets/keyframe.txt, image_sets/classes.txt
    models/<name>/texture_map.png  generated textures of the untextured models (geometry stays in models_root)
    results_PoseCNN_RSS2018/NNNNNN.mat  PoseCNN-like inits (rois, poses, poses_icp), see bench.synth.inits
    arc6d_synth.json             written last: synthetic flag, models_root, version, seed, parameters, sha256s

Every random draw comes from a generator seeded by ``(seed, scene draw number[, frame id], stream)``, so the
same seed gives byte-identical files and any frame can be reproduced alone. Scene folders are numbered
``SYNTH_SCENE_ID_OFFSET`` + draw number (test 9048.., train 9001..), ids no real YCB-Video scene uses.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from bench.errors import InputError
from data_manifests import camera_for_video, class_names
from refiner.geometry import rot_to_quat

from . import inits, layout, noise, realistic, textures, writer

GENERATOR_VERSION = 3
"""3: scene ids 9000 + the draw number (were the draw number, colliding with real YCB-Video scenes); same pixels."""
YCBV_CLASSES: tuple[str, ...] = tuple(class_names())
"""The 21 YCB-Video class names, class id = position + 1 (``data_manifests/classes.txt``)."""
YCBV_K, FACTOR_DEPTH = camera_for_video(0)
"""Intrinsics of the first YCB-Video camera (pixels, for 640x480) and the depth PNG units per metre
(``data_manifests/ycbv_test.json``)."""
SPLIT_FIRST_SCENE = {"train": 1, "test": 48}
"""First scene *draw number* of a split (seeds the scene's random draws; the real dataset's first scene of it)."""
SYNTH_SCENE_ID_OFFSET = 9000
"""Scene folder id = offset + draw number (test 9048.., train 9001..): no real YCB-Video scene (0000-0091) uses
these, so a synthetic key or BOP ``scene_id`` never matches real data."""
TABLE_HALF_SIZE_M = (0.8, 0.6)
OBJECTS_PER_SCENE = (3, 6)
STREAM_SCENE, STREAM_FRAME, STREAM_NOISE, STREAM_INIT = 1, 2, 3, 4


@dataclass(frozen=True)
class SynthParams:
    """What a dataset is generated from (recorded in ``arc6d_synth.json``)."""

    scenes: int
    frames_per_scene: int
    seed: int
    split: str = "test"
    width: int = 640
    height: int = 480
    appearance: str = "procedural"

    def check(self) -> None:
        """Raise InputError (naming the CLI option) on an impossible parameter."""
        for name in ("scenes", "frames_per_scene", "width", "height"):
            if getattr(self, name) < 1:
                raise InputError(None, f"must be >= 1, got {getattr(self, name)}", f"--{name.replace('_', '-')}")
        if self.appearance not in realistic.APPEARANCES:
            raise InputError(
                None, f"must be one of {list(realistic.APPEARANCES)}, got {self.appearance!r}", "--appearance"
            )
        if self.split not in SPLIT_FIRST_SCENE:
            raise InputError(None, f"must be one of {sorted(SPLIT_FIRST_SCENE)}, got {self.split!r}", "--split")
        if not 0 <= self.seed < 2**63:  # numpy's seed sequences take non-negative integers
            raise InputError(None, f"must be an integer >= 0, got {self.seed}", "--seed")
        if self.frames_per_scene > 999999 or scene_id(self.split, self.scenes - 1) > 9999:
            raise InputError(None, "too many scenes/frames for the SSSS/FFFFFF layout", "--scenes")


def scene_id(split: str, s: int) -> int:
    """Folder id (the ``SSSS`` of keys) of the ``s``-th (0-based) scene of ``split``."""
    return SYNTH_SCENE_ID_OFFSET + SPLIT_FIRST_SCENE[split] + s


def default_models_root() -> Path:
    """The YCB-Video models, :func:`bench.paths.models_dir` (``$ARC6D_MODELS``, else ``<shared>/ycbv/models``)."""
    from bench.paths import models_dir

    return models_dir()


def check_models_root(models_root: Path) -> Path:
    """Absolute ``models_root`` after checking every class has ``textured.obj``; InputError otherwise."""
    models_root = Path(models_root).expanduser().resolve()
    if not models_root.is_dir():
        raise InputError(models_root, "YCB-Video models folder not found (set ARC6D_MODELS or pass models_root)")
    for name in YCBV_CLASSES:
        if not (models_root / name / "textured.obj").is_file():
            raise InputError(models_root / name / "textured.obj", "model mesh missing", "models_root")
    return models_root


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([seed, *keys])


@lru_cache(maxsize=None)
def _object_texture(name: str) -> np.ndarray:
    tex = textures.object_texture(name)
    tex.flags.writeable = False
    return tex


_MESHES: dict[tuple[Path, str], object] = {}
"""Process-wide cache of render meshes per (models_root, class name): loading + texturing costs ~0.1-2 s each."""


class _Models:
    """Render meshes (with the texture used for rendering) and stable poses per 1-based class id; textures the
    models folder lacks (generated ones, or with the ``realistic`` appearance the real maps of
    ``textures_root``) are written to ``out/models/<name>/texture_map.png`` as they are first used (not when
    ``out`` is None)."""

    def __init__(
        self,
        models_root: Path,
        out: Path | None,
        hashes: dict[str, str],
        appearance: str = "procedural",
        textures_root: Path | None = None,
    ):
        self.models_root, self.out, self.hashes = models_root, out, hashes
        self.appearance = appearance
        self.textures_root = realistic.default_textures_root() if textures_root is None else Path(textures_root)

    def mesh(self, class_id: int):
        from refiner.mesh import load_mesh

        name = YCBV_CLASSES[class_id - 1]
        obj = self.models_root / name / "textured.obj"
        real_texture = (self.models_root / name / "texture_map.png").is_file()
        rel = f"models/{name}/texture_map.png"
        if self.appearance == "realistic":
            mesh = realistic.real_textured_mesh(self.models_root, self.textures_root, name)
            if self.out is not None and not real_texture and rel not in self.hashes:
                self.hashes[rel] = writer.write_png(self.out / rel, mesh.texture)
            return mesh
        if self.out is not None and not real_texture and rel not in self.hashes:
            self.hashes[rel] = writer.write_png(self.out / rel, _object_texture(name))
        key = (self.models_root, name)
        if key not in _MESHES:
            _MESHES[key] = load_mesh(obj) if real_texture else load_mesh(obj).with_texture(_object_texture(name))
        return _MESHES[key]

    def stable(self, class_id: int) -> layout.StablePoses:
        return layout.cached_stable_poses(YCBV_CLASSES[class_id - 1], self.mesh(class_id).vertices.astype(np.float64))


def table_mesh(texture: np.ndarray):
    """A textured quad (the table top, z = 0 in the table frame) of half size ``TABLE_HALF_SIZE_M``."""
    from refiner.mesh import Mesh

    hx, hy = TABLE_HALF_SIZE_M
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float32)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], np.float32)
    return Mesh("table", v, np.array([[0, 1, 2], [0, 2, 3]], np.int32), uv=uv, texture=texture)


@dataclass
class Scene:
    """One sampled arrangement: objects on a table, a background and a camera path.

    ``layout``: class ids + table-frame poses; ``cams``: (M, 4, 4) ``T_cam_table``; ``meshes``: render meshes of
    ``layout.class_ids``; ``K`` (3, 3) for ``width`` x ``height`` px.
    """

    layout: layout.Layout
    table: object
    background: np.ndarray
    cams: np.ndarray
    meshes: list
    K: np.ndarray
    width: int
    height: int

    def render(self, f: int, frame_rng: np.random.Generator, noise_rng: np.random.Generator, antialias: bool = True):
        """Frame ``f`` of the path: ``(T_cam_obj (N, 4, 4), colour (H, W, 3) uint8 with camera noise, depth_m (H, W),
        inst (H, W) int32: i + 1 = object i, 0 = table/background)``; light from ``frame_rng``; ``antialias``: 4x
        MSAA on the colour (the generator's datasets always have it)."""
        from refiner.render import render_rgb

        T_cam_obj = self.cams[f] @ self.layout.T_table_obj
        light = noise.sample_light(frame_rng, self.cams[f])
        out = render_rgb(
            list(self.meshes) + [self.table],
            np.concatenate([T_cam_obj, self.cams[f][None]], axis=0),
            self.K,
            self.width,
            self.height,
            light=noise.light_spec(light),
            background=self.background,
            ambient=(light.ambient,) * 3,
            antialias=antialias,
        )
        inst = np.where(out.inst == len(self.meshes) + 1, 0, out.inst).astype(np.int32)  # the table is background
        return T_cam_obj, noise.camera_noise(out.color, noise_rng), out.depth, inst


def sample_scene(
    rng: np.random.Generator,
    models,
    K: np.ndarray,
    width: int,
    height: int,
    n_frames: int,
    include_class: int | None = None,
) -> Scene:
    """Draw a :class:`Scene` of 3-6 distinct classes (``models``: a :class:`_Models`); ``include_class`` (1-based)
    replaces the first drawn class unless already drawn (the draws stay the same, so ``None`` is the generator's
    scene). With ``models.appearance == "realistic"`` the scene is :func:`bench.synth.realistic.sample_scene`'s."""
    if getattr(models, "appearance", "procedural") == "realistic":
        return realistic.sample_scene(rng, models, K, width, height, n_frames, include_class)
    candidates = layout.draw_classes(rng, OBJECTS_PER_SCENE, len(YCBV_CLASSES), include_class)
    lay = layout.sample_layout(rng, {int(c): models.stable(int(c)) for c in candidates}, len(candidates))
    table = table_mesh(textures.table_texture(rng))
    background = textures.background_image(rng, width, height)
    target = np.append(lay.T_table_obj[:, :2, 3].mean(axis=0), 0.05)
    cams = layout.visible_camera_path(rng, n_frames, target, lay.T_table_obj, K, width, height)
    return Scene(lay, table, background, cams, [models.mesh(int(c)) for c in lay.class_ids], K, width, height)


def _bbox(mask: np.ndarray, fallback_uv: np.ndarray) -> list[float]:
    ys, xs = np.nonzero(mask)
    if len(xs) == 0:
        u, v = fallback_uv
        return [u - 10, v - 10, u + 10, v + 10]
    return [float(xs.min()), float(ys.min()), float(xs.max()), float(ys.max())]


def _project(K: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Pixel coordinates (N, 2) of camera-frame points (N, 3)."""
    p = t @ K.T
    return p[:, :2] / p[:, 2:3]


def generate(
    out: str | Path,
    *,
    scenes: int,
    frames_per_scene: int,
    seed: int,
    split: str = "test",
    width: int = 640,
    height: int = 480,
    models_root: str | Path | None = None,
    preview: bool = False,
    progress: bool = True,
    overwrite: bool = False,
    appearance: str = "procedural",
    textures_root: str | Path | None = None,
) -> Path:
    """Render a synthetic YCB-Video-layout dataset into ``out`` (see the module docstring); returns ``out``.

    ``scenes`` arrangements of 3-6 objects, ``frames_per_scene`` camera poses each, ``width`` x ``height`` px
    (the YCB-Video intrinsics are scaled for sizes other than 640x480). ``preview`` also writes
    ``out/preview.png``. ``appearance``: ``procedural`` (the embedded synth-mini's) or ``realistic``
    (:mod:`bench.synth.realistic`: real textures from ``textures_root``, YCB-Video-like context, camera and depth
    sensor models). A non-empty ``out`` is refused (InputError naming ``--out``) unless ``overwrite``,
    which clears it first, so no stale file of an earlier dataset survives. The manifest ``arc6d_synth.json``
    is written last.
    """
    params = SynthParams(scenes, frames_per_scene, seed, split, width, height, appearance)
    params.check()
    models_root = check_models_root(default_models_root() if models_root is None else Path(models_root))
    out = Path(out).expanduser().resolve()
    _prepare_out(out, overwrite)
    (out / "arc6d_synth.json").unlink(missing_ok=True)
    K = YCBV_K.copy()
    K[0] *= width / 640.0
    K[1] *= height / 480.0
    hashes: dict[str, str] = {}
    models = _Models(models_root, out, hashes, appearance, textures_root)
    keys: list[str] = []
    sheet_frames = []
    first = SPLIT_FIRST_SCENE[split]
    from tqdm import tqdm

    bar = tqdm(total=scenes * frames_per_scene, desc="bench synth", unit="frame", disable=not progress)
    for s in range(scenes):
        draw = first + s  # seeds every draw of the scene (unchanged by the folder id)
        sid = scene_id(split, s)
        scene = sample_scene(_rng(seed, draw, STREAM_SCENE), models, K, width, height, frames_per_scene)
        names = [YCBV_CLASSES[int(c) - 1] for c in scene.layout.class_ids]
        for f in range(frames_per_scene):
            key = f"{sid:04d}/{f + 1:06d}"
            colour, label, depth_u16 = _write_frame(_Output(out, hashes), key, len(keys), scene, f, names, seed, draw)
            keys.append(key)
            if preview and len(sheet_frames) < 4 and (f == 0 or f == frames_per_scene // 2):
                sheet_frames.append((key, colour, label, depth_u16.astype(np.float32) / FACTOR_DEPTH))
            bar.update(1)
    bar.close()
    hashes["image_sets/keyframe.txt"] = writer.write_text(out / "image_sets/keyframe.txt", keys)
    hashes["image_sets/classes.txt"] = writer.write_text(out / "image_sets/classes.txt", list(YCBV_CLASSES))
    if preview:
        from .preview import contact_sheet

        title = (
            f"SYNTHETIC data: arc6d bench synth v{GENERATOR_VERSION}, seed {seed}, {split} split, "
            f"{scenes} scenes x {frames_per_scene} frames"
        )
        hashes["preview.png"] = writer.write_png(
            out / "preview.png", contact_sheet(sheet_frames, list(YCBV_CLASSES), title), text={"Description": title}
        )
    _write_manifest(out, params, models_root, K, first, hashes)
    return out


@dataclass(frozen=True)
class _Output:
    """Where :func:`generate` writes: the dataset folder and the SHA-256 of every file written, by relative path."""

    root: Path
    hashes: dict[str, str]


def _write_frame(dest: _Output, key: str, position: int, scene: Scene, f: int, names: list[str], seed: int, draw: int):
    """Render frame ``f`` of ``scene`` and write its colour/depth/label PNGs, meta.mat and PoseCNN-like result
    file (the ``position``-th keyframe) into ``dest``, recording each file's SHA-256 there.

    Returns:
        ``(colour (H, W, 3) uint8, label (H, W) uint8 class ids, depth (H, W) uint16 in 1/FACTOR_DEPTH m)``.
    """
    from bench.datasets.ycbv_write import write_meta_mat

    out, hashes = dest.root, dest.hashes
    lay, K, frame_id = scene.layout, scene.K, f + 1
    T_cam_obj, colour, depth, inst = scene.render(
        f, _rng(seed, draw, frame_id, STREAM_FRAME), _rng(seed, draw, frame_id, STREAM_NOISE)
    )
    label = np.concatenate([[0], lay.class_ids]).astype(np.uint8)[inst]
    depth_u16 = np.clip(np.rint(depth.astype(np.float64) * FACTOR_DEPTH), 0, 65535).astype(np.uint16)
    base = f"data/{key}"
    hashes[f"{base}-color.png"] = writer.write_png(out / f"{base}-color.png", colour)
    hashes[f"{base}-depth.png"] = writer.write_png(out / f"{base}-depth.png", depth_u16)
    hashes[f"{base}-label.png"] = writer.write_png(out / f"{base}-label.png", label)
    centers = _project(K, T_cam_obj[:, :3, 3])
    hashes[f"{base}-meta.mat"] = write_meta_mat(
        out / f"{base}-meta.mat", lay.class_ids, T_cam_obj, K, FACTOR_DEPTH, writer=writer.write_mat, center=centers
    )
    detected, T_rgb, T_icp = inits.posecnn_like_inits(T_cam_obj, names, _rng(seed, draw, frame_id, STREAM_INIT))
    rows = np.nonzero(detected)[0]
    rois = np.array([[0, lay.class_ids[i], *_bbox(inst == i + 1, centers[i])] for i in rows], np.float64).reshape(-1, 6)
    rel = f"results_PoseCNN_RSS2018/{position:06d}.mat"
    hashes[rel] = writer.write_mat(
        out / rel,
        {
            "rois": rois,
            "poses": _pose7(T_rgb[rows]),
            "poses_icp": _pose7(T_icp[rows]),
        },
    )
    return colour, label, depth_u16


def _write_manifest(
    out: Path, params: SynthParams, models_root: Path, K: np.ndarray, first: int, hashes: dict[str, str]
) -> None:
    """Write ``out/arc6d_synth.json``: the generator, its parameters, the init error model and every file's hash."""
    writer.write_json(
        out / "arc6d_synth.json",
        {
            "synthetic": True,
            "generator": "arc6d bench synth",
            "generator_version": GENERATOR_VERSION,
            **({"appearance": params.appearance} if params.appearance != "procedural" else {}),
            "models_root": str(models_root),
            "seed": params.seed,
            "parameters": {
                "scenes": params.scenes,
                "frames_per_scene": params.frames_per_scene,
                "split": params.split,
                "width": params.width,
                "height": params.height,
                "first_scene_id": scene_id(params.split, 0),
                "first_scene_draw": first,
                "objects_per_scene": list(OBJECTS_PER_SCENE),
                **_camera_ranges(params.appearance),
                "intrinsic_matrix": K.tolist(),
                "factor_depth": FACTOR_DEPTH,
            },
            "init_error_model": {"poses": inits.POSECNN_RGB.describe(), "poses_icp": inits.POSECNN_ICP.describe()},
            "sha256": dict(sorted(hashes.items())),
        },
    )


def _camera_ranges(appearance: str) -> dict:
    if appearance == "realistic":
        return {
            "camera_distance_m": list(realistic.CAMERA_DISTANCE_M),
            "camera_elevation_deg": list(realistic.CAMERA_ELEVATION_DEG),
        }
    return {"camera_distance_m": [0.6, 1.1], "camera_elevation_deg": [30.0, 75.0]}


def _prepare_out(out: Path, overwrite: bool) -> None:
    """Create ``out`` empty: refuse a non-empty folder unless ``overwrite``, which removes its contents."""
    if out.exists() and not out.is_dir():
        raise InputError(out, "exists and is not a folder", "--out")
    if out.is_dir() and any(out.iterdir()):
        if not overwrite:
            raise InputError(out, "folder is not empty; pass --overwrite to clear it first", "--out")
        for entry in out.iterdir():
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry)
            else:
                entry.unlink()
    from bench.tables_io import ensure_out_dir

    ensure_out_dir(out, "--out")  # creatable and writable, or one line naming it


def _pose7(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) poses -> (N, 7) qw qx qy qz tx ty tz (metres)."""
    if len(T) == 0:
        return np.zeros((0, 7))
    return np.concatenate([rot_to_quat(T[:, :3, :3]), T[:, :3, 3]], axis=1)
