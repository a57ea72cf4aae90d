"""Reader for the YCB-Video dataset in its own folder layout (the real download, ``../shared/ycbv`` or an arc6d
synthetic dataset).

Layout under ``root``::

    image_sets/keyframe.txt   test keyframes "00SS/FFFFFF" (one per line)
    image_sets/classes.txt    class names; class id = 1-based line number
    data/00SS/FFFFFF-meta.mat cls_indexes (N,1), poses (3,4,N) or (3,4) if N == 1, intrinsic_matrix, factor_depth
    data/00SS/FFFFFF-{color,depth,label}.png   optional (absent in evaluation-only copies)
    models/<name>/points.xyz, models/<name>/textured.obj
    arc6d_synth.json          only in arc6d synthetic datasets; may hold "models_root" (relative to root)

Frames are read lazily (one meta.mat per :meth:`YCBVideo.frame` call); model points are cached.
Every problem with the files raises :class:`bench.errors.InputError` naming the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from bench.datasets.matfile import load_mat, mat_field
from bench.datasets.textfile import read_text
from bench.errors import InputError
from refiner.geometry import is_rotation, make_T, orthonormalize

ROTATION_TOLERANCE = 1e-3
"""Max |R Rᵀ − I| entry accepted in a meta pose; smaller errors (the real metas are ~1e-6 off) are
re-orthonormalised."""

SYNTH_MARKER = "arc6d_synth.json"
META_FIELDS = ["cls_indexes", "poses", "intrinsic_matrix", "factor_depth"]


@dataclass(frozen=True)
class GTObject:
    """One annotated object: 1-based class id and pose ``T_cam_obj`` (4, 4) float64, metres."""

    class_id: int
    T_cam_obj: np.ndarray


def _read_png(path: Path, what: str) -> np.ndarray:
    if not path.is_file():
        raise InputError(path, f"{what} image not found (this dataset copy may be evaluation-only, without PNGs)")
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, f"{what} image is corrupt or not a PNG")
    return img


LINK_FILE_MAX_BYTES = 4096


def _models_folder(path: Path) -> Path:
    """``root/models``, or where it points when it is a symbolic link stored as a small text file holding a
    relative path (what git and some copy tools leave of a link, e.g. ``../ycbv/models``)."""
    if path.is_file() and path.stat().st_size <= LINK_FILE_MAX_BYTES:
        try:
            target = path.read_text(encoding="utf-8").strip()
        except (OSError, UnicodeDecodeError):
            return path
        if target and "\n" not in target and (path.parent / target).is_dir():
            return (path.parent / target).resolve()
    return path


@dataclass
class Frame:
    """One keyframe: intrinsics, GT objects (meta ``cls_indexes`` order) and paths of its optional images."""

    key: str
    index: int
    K: np.ndarray
    factor_depth: float
    objects: list[GTObject]
    meta_path: Path
    """``data/<key>-meta.mat``; the image paths below sit beside it (computed on use: a full evaluation builds
    2949 frames and reads no image)."""

    @property
    def color_path(self) -> Path:
        return self._beside_meta("-color.png")

    @property
    def depth_path(self) -> Path:
        return self._beside_meta("-depth.png")

    @property
    def label_path(self) -> Path:
        return self._beside_meta("-label.png")

    def _beside_meta(self, suffix: str) -> Path:
        name = self.meta_path.name
        return self.meta_path.with_name(
            name[: -len("-meta.mat")] + suffix if name.endswith("-meta.mat") else name + suffix
        )

    @property
    def video(self) -> int:
        """Video (scene) number, e.g. 48 for key "0048/000001"."""
        return int(self.key.split("/")[0])

    def has_images(self) -> bool:
        """True when colour, depth and label PNGs all exist."""
        return self.color_path.is_file() and self.depth_path.is_file() and self.label_path.is_file()

    def has_color(self) -> bool:
        """True when the colour PNG exists (all that refinement with a learned abstraction reads: an own
        capture or a dataset copy without ``-label.png`` refines; the depth term reads ``-depth.png``)."""
        return self.color_path.is_file()

    def color_size(self) -> tuple[int, int]:
        """(width, height) in pixels of the colour image, read from its header (no decoding)."""
        if not self.color_path.is_file():
            raise InputError(
                self.color_path, "colour image not found (this dataset copy may be evaluation-only, without PNGs)"
            )
        from PIL import Image, UnidentifiedImageError

        try:
            with Image.open(self.color_path) as im:
                return im.size
        except (UnidentifiedImageError, OSError) as exc:
            raise InputError(self.color_path, f"colour image is corrupt or not a PNG ({exc})") from None

    def color(self) -> np.ndarray:
        """(H, W, 3) uint8 RGB."""
        img = _read_png(self.color_path, "colour")
        if img.ndim == 2:
            img = np.repeat(img[:, :, None], 3, axis=2)
        if img.ndim != 3 or img.shape[2] not in (3, 4) or img.dtype != np.uint8:
            raise InputError(self.color_path, f"expected an 8-bit RGB image, got shape {img.shape} {img.dtype}")
        return np.ascontiguousarray(img[:, :, 2::-1])  # BGR(A) -> RGB

    def depth_m(self) -> np.ndarray:
        """(H, W) float32 depth in metres (0 = no reading)."""
        img = _read_png(self.depth_path, "depth")
        if img.ndim != 2:
            raise InputError(self.depth_path, f"expected a single-channel depth image, got shape {img.shape}")
        return img.astype(np.float32) / np.float32(self.factor_depth)

    def label(self) -> np.ndarray:
        """(H, W) uint8 class ids (0 = background)."""
        img = _read_png(self.label_path, "label")
        if img.ndim == 3:  # some tools save labels as 3 equal channels
            img = img[:, :, 0]
        if img.dtype != np.uint8:
            raise InputError(self.label_path, f"expected an 8-bit label image, got {img.dtype}")
        return img


TEXTURE_MAP = "texture_map.png"


def is_synthetic_root(root: str | Path) -> bool:
    """Whether ``root`` is an arc6d synthetic dataset (it holds :data:`SYNTH_MARKER`)."""
    return (Path(root) / SYNTH_MARKER).is_file()


def texture_map_path(models_root: Path, textures_root: Path, class_name: str) -> Path:
    """The real texture map of ``class_name`` (e.g. ``002_master_chef_can``): ``models_root/<name>/texture_map.png``
    if present, else ``textures_root/<name without the NNN_ prefix>/texture_map.png`` (the YCB object scans' layout,
    :func:`bench.paths.textures_dir`); InputError if neither is."""
    from bench.paths import TEXTURES_ENV

    own = Path(models_root) / class_name / TEXTURE_MAP
    if own.is_file():
        return own
    other = Path(textures_root) / class_name.split("_", 1)[-1] / TEXTURE_MAP
    if other.is_file():
        return other
    raise InputError(
        other, f"no texture map for {class_name} (set {TEXTURES_ENV} to the YCB textures folder)", "textures_root"
    )


def _read_lines(path: Path, what: str) -> list[str]:
    lines = [ln.strip() for ln in read_text(path, what).splitlines()]
    lines = [ln for ln in lines if ln]
    if not lines:
        raise InputError(path, f"{what} is empty")
    return lines


def _read_keys(path: Path) -> list[str]:
    """The keys of a keyframe list file; a key listed twice is an :class:`InputError` (it would shift the
    numbering of result files, or score a frame twice)."""
    first_line: dict[str, int] = {}
    keys = []
    for n, raw in enumerate(read_text(path, "keyframe list").splitlines(), start=1):
        if not raw.strip():
            continue
        key = _parse_key(raw, path, n)
        if key in first_line:
            raise InputError(path, f"line {n}: keyframe {key!r} repeats line {first_line[key]}")
        first_line[key] = n
        keys.append(key)
    if not keys:
        raise InputError(path, "keyframe list is empty")
    return keys


def _parse_key(key: str, path: Path, line_no: int) -> str:
    key = key.strip().removeprefix("data/")
    parts = key.split("/")
    if len(parts) != 2 or not (parts[0].isdigit() and parts[1].isdigit()):
        raise InputError(path, f"line {line_no}: keyframe {key!r} is not of the form SSSS/FFFFFF")
    return key


class YCBVideo:
    """A YCB-Video root. ``keyframes`` is a list file (default ``image_sets/keyframe.txt``).

    ``Frame.index`` is the frame's position in the dataset's own ``image_sets/keyframe.txt`` (the NNNN of result
    files), also when a subset list is given; a subset key absent from that list, or a key listed twice, is an
    :class:`InputError`. Without ``image_sets/keyframe.txt`` the given list numbers the frames.
    """

    def __init__(self, root: str | Path, keyframes: str | Path | None = None):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(self.root, "dataset root is not a directory")
        marker = self.root / SYNTH_MARKER
        self.synthetic = is_synthetic_root(self.root)
        self.models_root = _models_folder(self.root / "models")
        if self.synthetic:
            try:
                info = json.loads(marker.read_text(encoding="utf-8"))
            except (OSError, ValueError) as exc:
                raise InputError(marker, f"not valid JSON ({exc})") from None
            if not isinstance(info, dict):
                raise InputError(marker, "expected a JSON object")
            if info.get("models_root"):
                self.models_root = (self.root / info["models_root"]).resolve()
        self.class_names: list[str] = _read_lines(self.root / "image_sets" / "classes.txt", "class list")
        default_list = self.root / "image_sets" / "keyframe.txt"
        list_path = default_list if keyframes is None else Path(keyframes)
        self.keyframes_path = list_path
        self.keys: list[str] = _read_keys(list_path)
        self._position = {k: i for i, k in enumerate(self.keys)}
        if list_path != default_list and default_list.is_file():
            canonical_pos = {k: i for i, k in enumerate(_read_keys(default_list))}
            absent = [k for k in self.keys if k not in canonical_pos]
            if absent:
                raise InputError(
                    list_path,
                    f"keyframe {absent[0]!r} ({len(absent)} of {len(self.keys)} listed) is "
                    f"not in {default_list}, whose line numbers number the result files",
                )
            self._index = {k: canonical_pos[k] for k in self.keys}
        else:
            self._index = dict(self._position)
        self._points: dict[int, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self.keys)

    def __iter__(self):
        for i in range(len(self.keys)):
            yield self.frame(i)

    def __repr__(self) -> str:
        return f"YCBVideo({str(self.root)!r}, {len(self)} keyframes{', synthetic' if self.synthetic else ''})"

    # ---- classes and models -------------------------------------------------------------------------------
    def class_name(self, class_id: int) -> str:
        """Name of a 1-based class id."""
        if not 1 <= int(class_id) <= len(self.class_names):
            raise InputError(self.root / "image_sets" / "classes.txt", f"unknown class id {class_id}")
        return self.class_names[int(class_id) - 1]

    def model_dir(self, class_id: int) -> Path:
        return self.models_root / self.class_name(class_id)

    def model_points(self, class_id: int) -> np.ndarray:
        """(P, 3) float64 model points in metres from ``points.xyz`` (cached; the array is read-only)."""
        class_id = int(class_id)
        pts = self._points.get(class_id)
        if pts is None:
            path = self.model_dir(class_id) / "points.xyz"
            if not path.is_file():
                raise InputError(path, "model points not found")
            try:
                pts = np.loadtxt(path, dtype=np.float64, ndmin=2)
            except ValueError as exc:
                raise InputError(path, f"not an 'x y z' text file ({exc})") from None
            if pts.ndim != 2 or pts.shape[1] < 3 or len(pts) == 0 or not np.isfinite(pts[:, :3]).all():
                raise InputError(path, f"expected P x 3 finite points, got shape {pts.shape}")
            pts = np.ascontiguousarray(pts[:, :3])
            pts.setflags(write=False)
            self._points[class_id] = pts
        return pts

    def texture_path(self, class_id: int) -> Path:
        """The texture map the frames show ``class_id`` with: a synthetic dataset's own
        ``models/<name>/texture_map.png`` (the generator writes the maps it renders with), else
        :func:`texture_map_path` of the models folder and :func:`bench.paths.textures_dir`; InputError if none."""
        from bench.paths import textures_dir

        name = self.class_name(class_id)
        own = self.root / "models" / name / TEXTURE_MAP
        return own if own.is_file() else texture_map_path(self.models_root, textures_dir(), name)

    def mesh_path(self, class_id: int) -> Path:
        """``models/<name>/textured.obj`` (existence is checked by the mesh loader)."""
        return self.model_dir(class_id) / "textured.obj"

    # ---- frames -------------------------------------------------------------------------------------------
    def meta_path(self, key: str) -> Path:
        return Path(f"{self.root}/data/{key}-meta.mat")  # one Path from a string: cheaper than '/' (x 2949)

    def video_of(self, key: str) -> int:
        """The video (scene) number of a key, e.g. 48 for "0048/000001" (its camera when a meta has none)."""
        return int(key.split("/")[0])

    def result_index(self, key: str) -> int:
        """``Frame.index`` of a key without reading its frame (the NNNN of result files)."""
        return self._index[key]

    def frame(self, i_or_key: int | str) -> Frame:
        """The frame at list position ``i`` (int) or with key ``"SSSS/FFFFFF"`` (str); reads its meta.mat."""
        if isinstance(i_or_key, (int, np.integer)):
            i = int(i_or_key)
            if not -len(self.keys) <= i < len(self.keys):
                raise IndexError(f"keyframe position {i} out of range (0..{len(self.keys) - 1})")
            key = self.keys[i]
        else:
            key = str(i_or_key).removeprefix("data/")
            if key not in self._position:
                raise InputError(self.keyframes_path, f"keyframe {key!r} is not in the keyframe list")
        return self._read_frame(key)

    def _read_frame(self, key: str) -> Frame:
        path = self.meta_path(key)
        meta = load_mat(
            path, what=f"meta file of keyframe {key} (listed in {self.keyframes_path})", variables=META_FIELDS
        )
        class_ids = _meta_class_ids(meta, path, len(self.class_names))
        T_all = _meta_poses(meta, path, class_ids)
        objects = [GTObject(int(c), T_all[n]) for n, c in enumerate(class_ids)]
        K, factor_depth = _meta_camera(meta, path, self.video_of(key))
        return self.make_frame(key, K, factor_depth, objects)

    def frame_index(self, key: str) -> int:
        """``Frame.index`` of ``key``: its position in ``image_sets/keyframe.txt`` (-1 if unknown)."""
        return self._index.get(key, -1)

    def make_frame(self, key: str, K: np.ndarray, factor_depth: float, objects: list[GTObject]) -> Frame:
        """A :class:`Frame` of this dataset from already-read meta values (paths follow the layout)."""
        return Frame(
            key=key,
            index=self.frame_index(key),
            K=K,
            factor_depth=factor_depth,
            objects=objects,
            meta_path=self.meta_path(key),
        )

    def validate(self, models: bool = True) -> None:
        """Check that every listed keyframe has its meta.mat (and, if ``models``, every class its points.xyz).

        Raises :class:`InputError` naming the first missing file and how many are missing.
        """
        missing = [k for k in self.keys if not self.meta_path(k).is_file()]
        if missing:
            raise InputError(
                self.meta_path(missing[0]),
                f"meta file missing ({len(missing)} of {len(self.keys)} keyframes listed in "
                f"{self.keyframes_path} lack one)",
            )
        if models:
            for c in range(1, len(self.class_names) + 1):
                path = self.model_dir(c) / "points.xyz"
                if not path.is_file():
                    raise InputError(path, "model points not found")


def _meta_class_ids(meta: dict, path: Path, num_classes: int) -> np.ndarray:
    """``cls_indexes`` of a meta file as int64 class ids in 1..num_classes; InputError naming the field otherwise."""
    class_ids = mat_field(meta, path, "cls_indexes")
    try:
        class_ids = np.asarray(class_ids, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(path, "not numeric", field="cls_indexes") from None
    if not np.isfinite(class_ids).all() or (class_ids != np.round(class_ids)).any():
        raise InputError(path, "class ids must be integers", field="cls_indexes")
    class_ids = class_ids.astype(np.int64)
    bad = [int(c) for c in class_ids if not 1 <= c <= num_classes]
    if bad:
        raise InputError(path, f"unknown class id {bad[0]} (valid: 1..{num_classes})", field="cls_indexes")
    return class_ids


def _meta_poses(meta: dict, path: Path, class_ids: np.ndarray) -> np.ndarray:
    """``poses`` (3, 4, N) of a meta file as read-only (N, 4, 4) object-to-camera poses, metres, their rotations
    orthonormalised; InputError naming the field when the shape, the numbers or a rotation is wrong."""
    poses = np.asarray(mat_field(meta, path, "poses"))
    if poses.ndim == 2:
        poses = poses[:, :, None]
    if poses.ndim != 3 or poses.shape[:2] != (3, 4) or poses.shape[2] != len(class_ids):
        raise InputError(
            path,
            f"expected shape (3, 4, {len(class_ids)}) for {len(class_ids)} objects, got {poses.shape}",
            field="poses",
        )
    try:
        poses = poses.astype(np.float64)
    except (TypeError, ValueError):
        raise InputError(path, "not numeric", field="poses") from None
    poses = np.moveaxis(poses, 2, 0)  # (N, 3, 4)
    finite = np.isfinite(poses).all(axis=(1, 2))
    if not finite.all():
        n = int(np.flatnonzero(~finite)[0])
        raise InputError(path, f"object {n} (class {class_ids[n]}): NaN or inf in the pose", field="poses")
    rotation_ok = is_rotation(poses[:, :, :3], tol=ROTATION_TOLERANCE)
    if not rotation_ok.all():
        n = int(np.flatnonzero(~rotation_ok)[0])
        raise InputError(
            path,
            f"object {n} (class {class_ids[n]}): rotation is not orthonormal with det +1 "
            f"(tolerance {ROTATION_TOLERANCE})",
            field="poses",
        )
    T_all = make_T(orthonormalize(poses[:, :, :3]), poses[:, :, 3]) if len(poses) else np.zeros((0, 4, 4))
    T_all.setflags(write=False)
    return T_all


def _meta_camera(meta: dict, path: Path, video: int) -> tuple[np.ndarray, float]:
    """``(K, factor_depth)`` of a meta file; where it has none, the video's camera's (data_manifests)."""
    if "intrinsic_matrix" in meta:
        K = np.asarray(meta["intrinsic_matrix"], dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all():
            raise InputError(path, f"expected a finite 3x3 matrix, got shape {K.shape}", field="intrinsic_matrix")
        default_factor = None
    else:
        from data_manifests import camera_for_video

        K, default_factor = camera_for_video(video)
    if "factor_depth" in meta:
        factor = np.asarray(meta["factor_depth"], dtype=np.float64).reshape(-1)
        if factor.size != 1 or not np.isfinite(factor[0]) or factor[0] <= 0:
            raise InputError(path, "expected one positive number", field="factor_depth")
        return K, float(factor[0])
    if default_factor is None:
        from data_manifests import camera_for_video

        _, default_factor = camera_for_video(video)
    return K, default_factor
