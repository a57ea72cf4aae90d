"""An unbounded, seeded stream of synthetic training frames (no fixed cap, no frame twice, every class).

Frame ``index`` belongs to scene ``index // frames_per_scene`` of the stream; each scene is drawn with
:func:`bench.synth.dataset.sample_scene` (the generator's own scene sampling and rendering) from
``(seed, scene, STREAM_SCENE)`` and always contains class ``scene % 21 + 1``, so 21 consecutive scenes show every
class. Frames are a pure function of ``(seed, index)``: resuming a training at any index replays the same data.
Nothing is written to disk. Use seeds >= 1000 for training streams (lower seeds name ``bench synth`` sets).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .dataset import (
    STREAM_FRAME,
    STREAM_NOISE,
    STREAM_SCENE,
    YCBV_CLASSES,
    YCBV_K,
    _Models,
    _rng,
    check_models_root,
    default_models_root,
    sample_scene,
)

STREAM_ANTIALIAS = 6  # rng stream of the per-frame MSAA draw (bench.synth uses 1-4, augmentation 5)
STREAM_SCENE_OFFSET = 1_000_000
"""Stream scenes use ids from here on in their seeds, apart from any ``bench synth`` scene id (<= 9999)."""


@dataclass
class StreamFrame:
    """One frame: ``rgb`` (H, W, 3) uint8, ``inst`` (H, W) int32 (i + 1 = object i, 0 = background/table),
    ``class_ids`` (N,) 1-based, ``T_cam_obj`` (N, 4, 4) metres, ``K`` (3, 3), ``meshes`` (render meshes, N)."""

    rgb: np.ndarray
    inst: np.ndarray
    class_ids: np.ndarray
    T_cam_obj: np.ndarray
    K: np.ndarray
    meshes: list

    @property
    def label(self) -> np.ndarray:
        """(H, W) int64 class ids, 0 = background."""
        return np.concatenate([[0], self.class_ids]).astype(np.int64)[self.inst]


class SceneStream:
    """``stream(index) -> StreamFrame`` at ``width`` x ``height`` (YCB-Video intrinsics scaled); a frame's colour
    gets 4x MSAA with probability ``antialias_prob`` (without: ~2x faster on llvmpipe, hard edges);
    ``appearance``: the generator's (``procedural`` or ``realistic``, :mod:`bench.synth.realistic`)."""

    def __init__(
        self,
        seed: int,
        width: int = 320,
        height: int = 240,
        frames_per_scene: int = 4,
        models_root: str | Path | None = None,
        antialias_prob: float = 1.0,
        appearance: str = "procedural",
        textures_root: str | Path | None = None,
    ):
        if frames_per_scene < 1:
            raise ValueError(f"frames_per_scene must be >= 1, got {frames_per_scene}")
        self.seed, self.width, self.height, self.frames_per_scene = (
            int(seed),
            int(width),
            int(height),
            int(frames_per_scene),
        )
        self.antialias_prob = float(antialias_prob)
        self.models_root = check_models_root(default_models_root() if models_root is None else Path(models_root))
        self.K = YCBV_K.copy()
        self.K[0] *= width / 640.0
        self.K[1] *= height / 480.0
        self.appearance = appearance
        self._models = _Models(self.models_root, None, {}, appearance, textures_root)
        self._scene_key, self._scene = None, None

    def scene(self, scene_index: int):
        if scene_index != self._scene_key:
            sid = STREAM_SCENE_OFFSET + scene_index
            self._scene = sample_scene(
                _rng(self.seed, sid, STREAM_SCENE),
                self._models,
                self.K,
                self.width,
                self.height,
                self.frames_per_scene,
                include_class=scene_index % len(YCBV_CLASSES) + 1,
            )
            self._scene_key = scene_index
        return self._scene

    def __call__(self, index: int) -> StreamFrame:
        if index < 0:
            raise ValueError(f"stream index must be >= 0, got {index}")
        s, f = divmod(int(index), self.frames_per_scene)
        scene = self.scene(s)
        sid = STREAM_SCENE_OFFSET + s
        antialias = bool(_rng(self.seed, sid, f + 1, STREAM_ANTIALIAS).uniform() < self.antialias_prob)
        T, rgb, _depth, inst = scene.render(
            f, _rng(self.seed, sid, f + 1, STREAM_FRAME), _rng(self.seed, sid, f + 1, STREAM_NOISE), antialias
        )
        return StreamFrame(rgb, inst, np.asarray(scene.layout.class_ids, np.int64), T, self.K, list(scene.meshes))
