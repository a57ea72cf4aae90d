"""A copy of the first frames of real video 0000 (``../shared/ycbv_real``) in the YCB-Video layout, linked."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

SHARED = Path(__file__).resolve().parents[2] / "shared"
REAL = SHARED / "ycbv_real"
MODELS = SHARED / "ycbv" / "models"


def real_frames_copy(root: Path, frames: int, labels: bool) -> Path:
    """``root`` holding the first ``frames`` frames of video 0000: colour, depth and meta linked, the label images
    only if ``labels``; models linked, the class list copied."""
    (root / "data" / "0000").mkdir(parents=True)
    (root / "image_sets").mkdir()
    os.symlink(MODELS, root / "models")
    shutil.copy(REAL / "image_sets" / "classes.txt", root / "image_sets")
    keys = [f"0000/{n:06d}" for n in range(1, frames + 1)]
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(keys) + "\n")
    suffixes = ("-color.png", "-depth.png", "-meta.mat") + (("-label.png",) if labels else ())
    for k in keys:
        for suffix in suffixes:
            os.symlink(REAL / "data" / f"{k}{suffix}", root / "data" / f"{k}{suffix}")
    return root
