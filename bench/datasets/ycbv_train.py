"""The training frames of a YCB-Video copy in the dataset's own layout (``bench train-descriptors --data-root
YCB_Video_Dataset``): the real frames of ``image_sets/train.txt`` under ``data/`` plus the synthetic frames of
``data_syn/``, which name their files without a video folder::

    image_sets/train.txt          real training frames "00VV/FFFFFF" (one per line)
    image_sets/classes.txt        class names; class id = 1-based line number
    data/00VV/FFFFFF-{color,depth,label}.png, -meta.mat
    data_syn/NNNNNN-{color,depth,label}.png, -meta.mat     (optional; about 80k in the full download)
    models/<name>/textured.obj, points.xyz

Frames (keys): a real frame is ``00VV/FFFFFF``, a synthetic one ``data_syn/NNNNNN``. Without a frame list
(``--keyframes``) the reader takes ``image_sets/train.txt`` (or, where a copy has none, ``image_sets/keyframe.txt``,
said on stderr) and every ``data_syn/*-meta.mat``; a given list takes exactly its lines, which may name
``data_syn/NNNNNN`` frames too. Every problem with the files raises :class:`bench.errors.InputError` naming the
file, as :class:`bench.datasets.YCBVideo` does (whose frame reading this reuses).
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

from bench.datasets.textfile import read_text
from bench.datasets.ycbv import YCBVideo, _models_folder, _parse_key, _read_lines, is_synthetic_root
from bench.errors import InputError

log = logging.getLogger(__name__)

DATA_SYN = "data_syn"
SYN_PREFIX = DATA_SYN + "/"
TRAIN_LIST = "train.txt"
FALLBACK_LIST = "keyframe.txt"
SYN_CAMERA_VIDEO = 0
"""The video whose camera a ``data_syn`` meta without ``intrinsic_matrix`` gets (YCB-Video rendered its synthetic
frames with the camera of videos 0000-0059)."""


def _syn_key(raw: str, path: Path, line_no: int) -> str:
    number = raw.strip().removeprefix(SYN_PREFIX)
    if not number.isdigit():
        raise InputError(path, f"line {line_no}: frame {raw.strip()!r} is not of the form {SYN_PREFIX}NNNNNN")
    return SYN_PREFIX + number


def read_frame_list(path: Path) -> list[str]:
    """Keys of a frame list: ``00VV/FFFFFF`` (or ``data/00VV/FFFFFF``) and ``data_syn/NNNNNN`` lines; blank lines
    skipped; a key listed twice or a malformed line is an :class:`InputError` naming the line."""
    keys, first = [], {}
    for n, raw in enumerate(read_text(path, "frame list").splitlines(), start=1):
        if not raw.strip():
            continue
        key = _syn_key(raw, path, n) if raw.strip().startswith(SYN_PREFIX) else _parse_key(raw, path, n)
        if key in first:
            raise InputError(path, f"line {n}: frame {key!r} repeats line {first[key]}")
        first[key] = n
        keys.append(key)
    if not keys:
        raise InputError(path, "frame list is empty")
    return keys


def synthetic_keys(root: Path) -> list[str]:
    """``data_syn/NNNNNN`` of every ``data_syn/NNNNNN-meta.mat`` under ``root``, sorted (none without the folder)."""
    folder = Path(root) / DATA_SYN
    if not folder.is_dir():
        return []
    names = (e.name for e in os.scandir(folder) if e.name.endswith("-meta.mat"))
    numbers = sorted(n[: -len("-meta.mat")] for n in names if n[: -len("-meta.mat")].isdigit())
    return [SYN_PREFIX + n for n in numbers]


class YCBVideoTraining(YCBVideo):
    """The training frames of a YCB-Video-layout root (see the module docstring); a :class:`YCBVideo` whose
    ``Frame.index`` is the position in this reader's own frame order (real frames first, then ``data_syn``).

    Args:
        root: the dataset root.
        frames: a frame list file (default: ``image_sets/train.txt``, else ``keyframe.txt``, plus all of
            ``data_syn``).
        data_syn: with no ``frames`` list, also take the ``data_syn`` frames (default True).
    """

    def __init__(self, root: str | Path, frames: str | Path | None = None, data_syn: bool = True):
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(self.root, "dataset root is not a directory", "--data-root")
        self.synthetic = False
        self.models_root = _models_folder(self.root / "models")  # a link, or a file holding its path
        self.class_names = _read_lines(self.root / "image_sets" / "classes.txt", "class list")
        sets = self.root / "image_sets"
        if frames is not None:
            self.keyframes_path = Path(frames)
            keys = read_frame_list(self.keyframes_path)
        else:
            self.keyframes_path = sets / TRAIN_LIST
            if not self.keyframes_path.is_file() and (sets / FALLBACK_LIST).is_file():
                log.warning(f"bench: {self.keyframes_path} not found; training on the frames of {sets / FALLBACK_LIST}")
                self.keyframes_path = sets / FALLBACK_LIST
            keys = read_frame_list(self.keyframes_path) if (self.keyframes_path.is_file() or not data_syn) else []
            syn = synthetic_keys(self.root) if data_syn else []
            if not keys and not syn:
                raise InputError(
                    self.keyframes_path, f"no frame list and no {DATA_SYN}/ frames: nothing to train on", "--data-root"
                )
            keys = keys + [k for k in syn if k not in set(keys)]
        self.keys = keys
        self._position = {k: i for i, k in enumerate(self.keys)}
        self._index = dict(self._position)
        self._points = {}

    def __repr__(self) -> str:
        syn = sum(k.startswith(SYN_PREFIX) for k in self.keys)
        return f"YCBVideoTraining({str(self.root)!r}, {len(self) - syn} real + {syn} {DATA_SYN} frames)"

    def meta_path(self, key: str) -> Path:
        if key.startswith(SYN_PREFIX):
            return Path(f"{self.root}/{DATA_SYN}/{key[len(SYN_PREFIX) :]}-meta.mat")
        return super().meta_path(key)

    def video_of(self, key: str) -> int:
        return SYN_CAMERA_VIDEO if key.startswith(SYN_PREFIX) else super().video_of(key)


def open_training_set(root: str | Path, frames: str | Path | None = None):
    """The training frames of ``root``: an arc6d synthetic dataset (``arc6d_synth.json``) as
    :class:`YCBVideo` reads it (its keyframe list), any other YCB-Video-layout root as :class:`YCBVideoTraining`."""
    if is_synthetic_root(root):
        return YCBVideo(root, frames)
    return YCBVideoTraining(root, frames)
